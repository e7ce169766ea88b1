"""Re-estimate a checkpoint's BatchNorm statistics over many training images ("precise BN").

    python -m gaussloc_train.precise_bn --checkpoint RUN/best.pt --data data/sim6k \
        --images 1600 --out RUN/best_pbn.pt

Why: during training each BatchNorm keeps an exponential moving average (momentum 0.1) of its
batch statistics, so at the end of a stage the running mean and variance the exported (eval)
network uses are mostly those of its last ~20 batches of 8 images, taken while the weights were
still moving.  Wu & Johnson ("Rethinking 'Batch' in BatchNorm", 2021) recommend replacing them
by the population statistics of the final weights: the average over many batches (of the
training batch size) of the batch means and variances, computed with the weights frozen.  This
changes no weight, only the running buffers, and costs forward passes only; the rest of the
network (stochastic depth included) runs as at inference meanwhile.

torch's ``momentum=None`` is exactly that average (a cumulative moving average over the batches
seen since ``reset_running_stats``), so the tool needs no arithmetic of its own.
"""

import argparse
from pathlib import Path

import torch

from .data import GaussDataset
from .train import load_checkpoint_model, make_loader, parse_size, save_atomic


def batchnorms(model: torch.nn.Module) -> list[torch.nn.modules.batchnorm._BatchNorm]:
    return [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]


def precise_bn(model: torch.nn.Module, loader) -> int:
    """Replaces every BatchNorm's running statistics by their average over ``loader``'s
    batches (weights untouched); returns the number of batches.  Leaves the model in eval
    mode with each BatchNorm's momentum as it was."""
    bns = batchnorms(model)
    if not bns:
        raise ValueError("the model has no BatchNorm layer")
    momenta = [bn.momentum for bn in bns]
    for bn in bns:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average over the batches below
    # Only the BatchNorms in training mode: the encoder's stochastic depth (drop-connect) and
    # any dropout stay as at inference, so the statistics are those the exported network sees.
    model.eval()
    for bn in bns:
        bn.train()
    batches = 0
    with torch.no_grad():
        for batch in loader:
            model(batch["image"])
            batches += 1
    for bn, m in zip(bns, momenta):
        bn.momentum = m
    model.eval()
    if batches == 0:
        raise ValueError("no training images to estimate the statistics on")
    return batches


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, type=Path)
    ap.add_argument("--data", required=True, type=Path, help="data set whose training split is used")
    ap.add_argument("--images", type=int, default=1600, help="training images (the first N, as rendered)")
    ap.add_argument("--batch-size", type=int, default=None, help="default: the checkpoint's training batch size")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args(argv)
    if not args.checkpoint.is_file():
        raise SystemExit(f"--checkpoint {args.checkpoint}: no such checkpoint")
    if args.images < 1:
        raise SystemExit("--images must be ≥ 1")
    torch.set_num_threads(args.threads)
    model, ckpt = load_checkpoint_model(args.checkpoint)
    cfg = ckpt["args"]
    batch_size = args.batch_size or int(cfg.get("batch_size", 8))
    ds = GaussDataset(args.data, "train", parse_size(cfg["net_size"]), cfg["resize"], max_items=args.images)
    # Only full batches: a last, smaller batch would weigh its statistics as much as a full one.
    order = list(range(len(ds) - len(ds) % batch_size)) or list(range(len(ds)))
    batches = precise_bn(model, make_loader(ds, batch_size, 0, order=order))
    out = dict(ckpt)
    out["model"] = model.state_dict()
    out["precise_bn"] = {"data": str(args.data), "images": len(order), "batches": batches,
                         "batch_size": batch_size, "from": str(args.checkpoint)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_atomic(out, args.out)
    print(f"wrote {args.out}: BatchNorm statistics over {batches} batches of {batch_size} training images")
    return args.out


if __name__ == "__main__":
    main()
