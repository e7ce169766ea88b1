"""Put an ellipse calibration into a model file's metadata.

    target/release/gaussloc calibrate --data data/sim6k --model M.onnx --out calibration.json
    python -m gaussloc_train.calibration --model M.onnx --calibration calibration.json [--out OUT.onnx]

``gaussloc calibrate`` (Rust) fits the correction of the network's shape bias on a validation
split (src/calibration.rs says what the four coefficients mean); this writes its JSON as the
``gaussloc.ellipse_calibration`` metadata value, replacing any earlier one, and leaves the
graph and every other key as they are.  The value is checked first, with the same rules as the
Rust reader, so a file the consumer would refuse is never written.
"""

import argparse
import json
import math
from pathlib import Path

import onnx

KEY = "gaussloc.ellipse_calibration"
FORM = "log_size_anisotropy"
FIELDS = {"form", "a0", "a1", "a2", "b", "fitted_on"}


def check(text: str) -> dict:
    """The parsed calibration, or ValueError naming what is wrong."""
    try:
        c = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON: {e}") from None
    if not isinstance(c, dict):
        raise ValueError("not a JSON object")
    unknown = set(c) - FIELDS
    if unknown:
        raise ValueError(f"unknown field(s) {sorted(unknown)}")
    if c.get("form") != FORM:
        raise ValueError(f"form {c.get('form')!r}; the consumer reads {FORM!r}")
    for k in ("a0", "a1", "a2", "b"):
        v = c.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{k} must be a finite number, got {v!r}")
    if c["a1"] <= 0 or c["b"] < 0:
        raise ValueError(f"needs a1 > 0 and b >= 0 (a1 = {c['a1']}, b = {c['b']})")
    return c


def embed(model, calibration, out=None) -> None:
    """Write ``model`` (to ``out``, default in place) with the calibration file's value."""
    text = Path(calibration).read_text().strip()
    check(text)
    proto = onnx.load(str(model))
    kept = [(p.key, p.value) for p in proto.metadata_props if p.key != KEY]
    del proto.metadata_props[:]
    for k, v in kept + [(KEY, text)]:
        proto.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out or model))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="the ONNX file")
    ap.add_argument("--calibration", required=True, help="gaussloc calibrate's --out file")
    ap.add_argument("--out", help="write here instead of in place")
    args = ap.parse_args(argv)
    try:
        embed(args.model, args.calibration, args.out)
    except ValueError as e:
        raise SystemExit(f"error: {args.calibration}: {e}")
    print(f"wrote {args.out or args.model} with {KEY}")


if __name__ == "__main__":
    main()
