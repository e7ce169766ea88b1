"""End-to-end smoke run producing a tiny exported model (for tests, also the
Rust "load the export and infer" test):

    python -m gaussloc_train.tiny --out DIR

writes DIR/data (a synthetic SPEED+-layout data set, 192x120 images), trains
2 epochs at 96x64 (letterbox) with a ~0.3 M-parameter MA-Net, and exports
DIR/tiny.onnx.  Takes well under a minute on 2 CPU cores.
"""

import argparse
from pathlib import Path

from . import export, synthetic, train

TINY_ENCODER = "tu-test_efficientnet"  # timm's 0.08 M-parameter test network
TINY_DECODER_CHANNELS = "32,16,16,8,8"
TINY_NET_SIZE = "96x64"


def make_tiny_model(out, epochs: int = 2, threads: int = 1, quiet: bool = True) -> Path:
    """Generate data, train and export; returns the path of the ONNX file."""
    out = Path(out)
    data = synthetic.make_synthetic_dataset(out / "data", width=192, height=120, counts=(8, 4, 4))
    run_dir = train.main([
        "--data", str(data), "--out", str(out / "run"),
        "--encoder", TINY_ENCODER, "--decoder-channels", TINY_DECODER_CHANNELS,
        "--net-size", TINY_NET_SIZE, "--epochs", str(epochs), "--batch-size", "4",
        "--lr", "3e-3", "--threads", str(threads),
    ] + (["--quiet"] if quiet else []))
    onnx_path = out / "tiny.onnx"
    export.export(run_dir / "best.pt", onnx_path)
    return onnx_path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="1 is fastest on a busy machine")
    args = ap.parse_args(argv)
    print(make_tiny_model(args.out, args.epochs, args.threads, quiet=False))


if __name__ == "__main__":
    main()
