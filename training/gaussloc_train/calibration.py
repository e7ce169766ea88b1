"""Put an ellipse calibration and a centre uncertainty into a model file's metadata.

    target/release/gaussloc calibrate --data data/sim6k --model M.onnx --out calibration.json \
        --centre-out centre.json
    python -m gaussloc_train.calibration --model M.onnx --calibration calibration.json \
        --centre-uncertainty centre.json [--out OUT.onnx]

``gaussloc calibrate`` (Rust) fits the correction of the network's shape bias on a validation
split (src/calibration.rs says what the four coefficients mean), and the covariance of the
centre's error ``C = k² Σ + f² I`` (its own ``k`` for truncated ellipses); this writes their JSON as the ``gaussloc.ellipse_calibration``
and ``gaussloc.centre_uncertainty`` metadata values (either or both), replacing any earlier ones,
and leaves the graph and every other key as they are.  Each value is checked first, with the
same rules as the Rust reader, so a file the consumer would refuse is never written.
"""

import argparse
import json
import math
from pathlib import Path

import onnx

KEY = "gaussloc.ellipse_calibration"
FORM = "log_size_anisotropy"
FIELDS = {"form", "a0", "a1", "a2", "b", "fitted_on"}
CENTRE_KEY = "gaussloc.centre_uncertainty"
CENTRE_FORM = "scaled_spread"
CENTRE_FIELDS = {"form", "scale", "scale_truncated", "floor_px", "ellipse_calibration", "fitted_on"}
COEFFICIENTS = ("a0", "a1", "a2", "b")
# The Rust reader's ranges (src/calibration.rs): the scales in [0, 100], the floor in
# [0, 1e4] px, each 0 or at least 1e-6.
MAX_SCALE, MAX_FLOOR, MIN_PARAMETER = 100.0, 1e4, 1e-6


def _parse(text: str, fields: set, form: str, numbers: tuple) -> dict:
    """The JSON object with exactly ``fields`` (``fitted_on`` optional), of ``form``, whose
    ``numbers`` are finite; or ValueError naming what is wrong."""
    def no_duplicates(pairs):
        keys = [k for k, _ in pairs]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:  # serde refuses them: so must this
            raise ValueError(f"duplicate field(s) {dup}")
        return dict(pairs)

    try:
        c = json.loads(text, object_pairs_hook=no_duplicates)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON: {e}") from None
    if not isinstance(c, dict):
        raise ValueError("not a JSON object")
    unknown = set(c) - fields
    if unknown:
        raise ValueError(f"unknown field(s) {sorted(unknown)}")
    if c.get("form") != form:
        raise ValueError(f"form {c.get('form')!r}; the consumer reads {form!r}")
    _finite(c, numbers)
    if "fitted_on" in c and not isinstance(c["fitted_on"], str):
        raise ValueError(f"fitted_on must be a string, got {c['fitted_on']!r}")
    return c


def _finite(c: dict, numbers) -> None:
    for k in numbers:
        v = c.get(k)
        try:
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
        except OverflowError:  # an integer beyond the doubles
            ok = False
        if not ok:
            raise ValueError(f"{k} must be a finite number, got {v!r}")


def check(text: str) -> dict:
    """The parsed calibration, or ValueError naming what is wrong."""
    c = _parse(text, FIELDS, FORM, ("a0", "a1", "a2", "b"))
    if c["a1"] <= 0 or c["b"] < 0:
        raise ValueError(f"needs a1 > 0 and b >= 0 (a1 = {c['a1']}, b = {c['b']})")
    return c


def check_centre(text: str) -> dict:
    """The parsed centre uncertainty, or ValueError naming what is wrong."""
    numbers = ("scale", "scale_truncated", "floor_px")
    c = _parse(text, CENTRE_FIELDS, CENTRE_FORM, numbers)
    top = {"scale": MAX_SCALE, "scale_truncated": MAX_SCALE, "floor_px": MAX_FLOOR}
    if not all(c[k] == 0 or MIN_PARAMETER <= c[k] <= top[k] for k in numbers):
        raise ValueError(f"needs scale, scale_truncated in [0, {MAX_SCALE}] and floor_px in "
                         f"[0, {MAX_FLOOR}], each 0 or at least {MIN_PARAMETER} ("
                         + ", ".join(f"{k} = {c[k]}" for k in numbers) + ")")
    if c["floor_px"] == 0 and (c["scale"] == 0 or c["scale_truncated"] == 0):
        raise ValueError("floor_px 0 and a scale 0 is no covariance")
    if "ellipse_calibration" not in c:
        raise ValueError("missing field 'ellipse_calibration' (null: fitted on uncalibrated ellipses)")
    cal = c["ellipse_calibration"]
    if cal is not None:
        if not isinstance(cal, dict) or set(cal) != set(COEFFICIENTS):
            raise ValueError(f"ellipse_calibration must be null or have exactly {list(COEFFICIENTS)}")
        _finite(cal, COEFFICIENTS)
        # The coefficients are a calibration's, under its rules (Rust: EllipseCalibration::new).
        if cal["a1"] <= 0 or cal["b"] < 0:
            raise ValueError(f"ellipse_calibration needs a1 > 0 and b >= 0 (a1 = {cal['a1']}, b = {cal['b']})")
    return c


def _coefficients(calibration_text):
    """The coefficients a centre uncertainty records for a calibration value (None: none)."""
    if calibration_text is None:
        return None
    c = json.loads(calibration_text)
    return {k: c[k] for k in COEFFICIENTS}


def embed(model, calibration=None, out=None, centre=None) -> None:
    """Write ``model`` (to ``out``, default in place) with the calibration file's value and
    the centre uncertainty file's (each where given).  Both are checked before anything is
    written."""
    values = {}
    if calibration is not None:
        values[KEY] = Path(calibration).read_text().strip()
        check(values[KEY])
    if centre is not None:
        values[CENTRE_KEY] = Path(centre).read_text().strip()
        check_centre(values[CENTRE_KEY])
    if not values:
        raise ValueError("nothing to write: give a calibration, a centre uncertainty or both")
    proto = onnx.load(str(model))
    existing = {p.key: p.value for p in proto.metadata_props}
    centre_text = values.get(CENTRE_KEY, existing.get(CENTRE_KEY))
    if centre_text is not None:
        # C scales the published Σ: it must have been fitted on this calibration's ellipses —
        # also when only a new calibration is written beside a centre uncertainty already there.
        calibration_text = values.get(KEY, existing.get(KEY))
        fitted_with = json.loads(centre_text)["ellipse_calibration"]
        if fitted_with != _coefficients(calibration_text):
            raise ValueError(f"the centre uncertainty was fitted with the ellipse calibration "
                             f"{fitted_with}, the model would carry {_coefficients(calibration_text)}: "
                             f"write the calibration fitted with it")
    kept = [(p.key, p.value) for p in proto.metadata_props if p.key not in values]
    del proto.metadata_props[:]
    for k, v in kept + sorted(values.items()):
        proto.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out or model))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="the ONNX file")
    ap.add_argument("--calibration", help="gaussloc calibrate's --out file")
    ap.add_argument("--centre-uncertainty", help="gaussloc calibrate's --centre-out file")
    ap.add_argument("--out", help="write here instead of in place")
    args = ap.parse_args(argv)
    if args.calibration is None and args.centre_uncertainty is None:
        ap.error("give --calibration, --centre-uncertainty or both")
    for path, checker in ((args.calibration, check), (args.centre_uncertainty, check_centre)):
        if path is not None:
            try:
                checker(Path(path).read_text().strip())
            except (ValueError, OSError) as e:
                raise SystemExit(f"error: {path}: {e}")
    embed(args.model, args.calibration, args.out, args.centre_uncertainty)
    keys = [k for k, p in ((KEY, args.calibration), (CENTRE_KEY, args.centre_uncertainty)) if p]
    print(f"wrote {args.out or args.model} with {' and '.join(keys)}")


if __name__ == "__main__":
    main()
