"""Measure MA-Net parameters and forward+backward time per image on this CPU.

    python training/tools/bench_encoders.py --net-size 256x160 --batch-size 4 --threads 2
"""

import argparse
import time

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


def bench(encoder: str, width: int, height: int, batch: int, steps: int) -> tuple[int, float]:
    torch.manual_seed(0)
    model = build_model(encoder, in_channels=1).train()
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
    times.sort()
    return count_parameters(model), times[len(times) // 2] / batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--net-size", default="256x160")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--encoders", nargs="*", default=CANDIDATES)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    w, h = (int(v) for v in args.net_size.lower().split("x"))
    print(f"| encoder | params | fwd+bwd+step ms/img ({w}x{h}, batch {args.batch_size}, {args.threads} threads) |")
    print("|---|---:|---:|")
    for enc in args.encoders:
        try:
            n, t = bench(enc, w, h, args.batch_size, args.steps)
        except Exception as e:  # an encoder missing from this smp/timm build
            print(f"| {enc} | - | unavailable: {type(e).__name__}: {e} |", flush=True)
            continue
        print(f"| {enc} | {n / 1e6:.2f} M | {t * 1e3:.0f} |", flush=True)


if __name__ == "__main__":
    main()
