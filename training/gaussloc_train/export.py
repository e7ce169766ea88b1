"""Export a checkpoint to ONNX for the Rust ``gaussloc`` consumer.

    python -m gaussloc_train.export --checkpoint RUN_DIR/best.pt --out models/NAME.onnx
    python -m gaussloc_train.export --checkpoint RUN_DIR/best.pt --out X.onnx --net-size 288x192

The network is fully convolutional, so ``--net-size`` / ``--resize`` export the same weights for
an input other than the one they were trained at (sides multiples of 32): a zero-shot check of
an input size before fine-tuning at it.  Such a file also carries ``gaussloc.trained_input``.

Opset 17, IR version <= 10 (what the Rust ort crate's onnxruntime accepts),
legacy TorchScript exporter, fixed input [1, 1, H, W] named ``image`` and
output [1, 1, H, W] named ``logits``.  The flat softmax and E-DSNT are left to
the consumer.  ``metadata_props`` describe the preprocessing; the export is
checked against PyTorch with onnxruntime before the command returns.
"""

import argparse
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from .data import GRAY_MEAN, GRAY_STD, PIXEL_SCALE
from .model import check_size
from .transform import MODES
from .train import load_checkpoint_model, parse_size

OPSET = 17
MAX_IR_VERSION = 10
INPUT_NAME = "image"
OUTPUT_NAME = "logits"


def _floats(values) -> str:
    return ",".join(repr(float(v)) for v in values)


def metadata(ckpt: dict, net_size: str | None = None, resize: str | None = None) -> dict[str, str]:
    args = ckpt["args"]
    net_size = net_size or args["net_size"]
    resize = resize or args["resize"]
    w, h = parse_size(net_size)
    meta = {
        "gaussloc.format_version": "1",
        "gaussloc.input_name": INPUT_NAME,
        "gaussloc.output_name": OUTPUT_NAME,
        "gaussloc.input_width": str(w),
        "gaussloc.input_height": str(h),
        "gaussloc.input_channels": "1",
        "gaussloc.color": "gray",
        "gaussloc.layout": "NCHW",
        "gaussloc.pixel_scale": repr(PIXEL_SCALE),
        "gaussloc.mean": _floats(GRAY_MEAN),
        "gaussloc.std": _floats(GRAY_STD),
        "gaussloc.resize": resize,
        "gaussloc.output": "logits",
        "gaussloc.encoder": args["encoder"],
        # Not read by the Rust side: lets import_onnx rebuild the network from the file alone.
        "gaussloc.decoder_channels": str(args["decoder_channels"]),
        "gaussloc.loss": args["loss"],
        "gaussloc.train_images": str(ckpt["train_images"]),
        "gaussloc.seed": str(args["seed"]),
    }
    trained = f"{args['net_size']} {args['resize']}"
    if trained != f"{net_size} {resize}":
        meta["gaussloc.trained_input"] = trained
    return meta


def export(checkpoint, out, atol: float = 1e-3, net_size: str | None = None,
           resize: str | None = None) -> float:
    """Write the ONNX file; returns the max |logits_onnx - logits_torch|.  ``net_size``
    ("WxH") and ``resize`` override the checkpoint's input (see the module text)."""
    model, ckpt = load_checkpoint_model(checkpoint)
    w, h = parse_size(net_size or ckpt["args"]["net_size"])
    check_size(w, h)  # otherwise torch fails deep inside the decoder with a shape mismatch
    x = torch.randn(1, 1, h, w, generator=torch.Generator().manual_seed(0))

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(
        model, (x,), str(out), opset_version=OPSET, input_names=[INPUT_NAME],
        output_names=[OUTPUT_NAME], dynamo=False,
    )
    proto = onnx.load(str(out))
    proto.ir_version = min(proto.ir_version, MAX_IR_VERSION)
    del proto.metadata_props[:]
    for key, value in metadata(ckpt, net_size and f"{w}x{h}", resize).items():
        proto.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out))

    with torch.no_grad():
        ref = model(x).numpy()
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got = sess.run([OUTPUT_NAME], {INPUT_NAME: x.numpy()})[0]
    if got.shape != (1, 1, h, w):
        raise RuntimeError(f"ONNX output shape {got.shape} != {(1, 1, h, w)}")
    diff = float(np.abs(got - ref).max())
    scale = float(np.abs(ref).max())
    if diff > atol * max(1.0, scale):
        raise RuntimeError(f"onnxruntime differs from torch: max |diff| = {diff:g} (max |logit| {scale:g})")
    return diff


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--net-size", help="input WIDTHxHEIGHT to export at (default: the checkpoint's)")
    ap.add_argument("--resize", choices=MODES,
                    help="how the image is fitted to the input (default: the checkpoint's)")
    args = ap.parse_args(argv)
    try:
        diff = export(args.checkpoint, args.out, net_size=args.net_size, resize=args.resize)
    except ValueError as e:
        raise SystemExit(f"error: {e}")
    print(f"wrote {args.out}; onnxruntime vs torch max |diff| on logits = {diff:.3g}")


if __name__ == "__main__":
    main()
