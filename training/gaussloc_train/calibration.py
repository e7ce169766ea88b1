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
CENTRE_FIELDS = {"form", "scale", "scale_truncated", "floor_px", "fitted_on"}


def _parse(text: str, fields: set, form: str, numbers: tuple) -> dict:
    """The JSON object with exactly ``fields`` (``fitted_on`` optional), of ``form``, whose
    ``numbers`` are finite; or ValueError naming what is wrong."""
    try:
        c = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON: {e}") from None
    if not isinstance(c, dict):
        raise ValueError("not a JSON object")
    unknown = set(c) - fields
    if unknown:
        raise ValueError(f"unknown field(s) {sorted(unknown)}")
    if c.get("form") != form:
        raise ValueError(f"form {c.get('form')!r}; the consumer reads {form!r}")
    for k in numbers:
        v = c.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{k} must be a finite number, got {v!r}")
    return c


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
    if any(c[k] < 0 for k in numbers):
        raise ValueError("needs scale, scale_truncated, floor_px >= 0 ("
                         + ", ".join(f"{k} = {c[k]}" for k in numbers) + ")")
    if c["floor_px"] == 0 and (c["scale"] == 0 or c["scale_truncated"] == 0):
        raise ValueError("floor_px 0 and a scale 0 is no covariance")
    return c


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
