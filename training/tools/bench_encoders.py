"""Measure MA-Net parameters and training time per image on this CPU, and
optionally the ONNX export size and onnxruntime inference time.

    PYTHONPATH=training python training/tools/bench_encoders.py --net-size 256x160 \
        --batch-size 4 --threads 2 [--onnx]
"""

import argparse
import io
import time
import warnings

import numpy as np
import torch

from gaussloc_train.model import build_model, count_parameters

CANDIDATES = [
    "resnet34",
    "resnet18",
    "mobilenet_v2",
    "mobileone_s0",
    "efficientnet-b0",
    "tu-mobilenetv3_small_100",
]


def median(values):
    return sorted(values)[len(values) // 2]


def bench_train(model, width: int, height: int, batch: int, steps: int) -> float:
    """Median seconds per image of forward + backward + AdamW step."""
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    x = torch.randn(batch, 1, height, width)
    times = []
    for step in range(steps + 1):  # the first step is a warm-up
        t0 = time.perf_counter()
        opt.zero_grad()
        model(x).float().square().mean().backward()
        opt.step()
        if step:
            times.append(time.perf_counter() - t0)
    return median(times) / batch


def bench_onnx(model, width: int, height: int, threads: int) -> tuple[float, float]:
    """(ONNX size in MB, median onnxruntime inference seconds for one image)."""
    import onnxruntime as ort

    model.eval()
    x = torch.randn(1, 1, height, width)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (x,), buf, opset_version=17, input_names=["image"],
                          output_names=["logits"], dynamo=False)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    sess = ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])
    feed = {"image": x.numpy().astype(np.float32)}
    times = []
    for i in range(4):
        t0 = time.perf_counter()
        sess.run(None, feed)
        if i:
            times.append(time.perf_counter() - t0)
    return len(buf.getvalue()) / 1e6, median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--net-size", default="256x160")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--onnx", action="store_true", help="also export and time onnxruntime inference")
    ap.add_argument("--encoders", nargs="*", default=CANDIDATES)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    w, h = (int(v) for v in args.net_size.lower().split("x"))
    head = f"| encoder | params | train ms/img ({w}x{h}, batch {args.batch_size}, {args.threads} threads) |"
    rule = "|---|---:|---:|"
    if args.onnx:
        head += " ONNX MB | onnxruntime ms/img |"
        rule += "---:|---:|"
    print(head + "\n" + rule, flush=True)
    for enc in args.encoders:
        torch.manual_seed(0)
        try:
            model = build_model(enc, in_channels=1)
        except Exception as e:  # an encoder missing from this smp/timm build
            print(f"| {enc} | unavailable: {type(e).__name__}: {e} | |", flush=True)
            continue
        t = bench_train(model, w, h, args.batch_size, args.steps)
        row = f"| {enc} | {count_parameters(model) / 1e6:.2f} M | {t * 1e3:.0f} |"
        if args.onnx:
            size, t_ort = bench_onnx(model, w, h, args.threads)
            row += f" {size:.0f} | {t_ort * 1e3:.0f} |"
        print(row, flush=True)


if __name__ == "__main__":
    main()
