"""How much harder the training augmentation makes the task: evaluates a checkpoint (eval mode,
the training loop's own `evaluate`) on the first N training images as rendered, on the same
images through the training augmentation (`train.py --augment full`, the draws of epoch 0) and
through its photometric part alone (`--augment photometric`), and on the first N validation
images, and prints L_W + L_JS, L_JS, L_W and the network-grid IoU of each.

    .venv/bin/python training/tools/augment_gap.py --data data/sim6k \
        --checkpoint runs/bundled-ft10/best.pt --count 600

(docs/ACCURACY.md, "Training without augmentation".) A model whose loss on augmented training
images stays far above its validation loss while the un-augmented training loss matches it is
under-fitting the rendered distribution, not over-fitting it: the augmentation, not the data
set's size, is what limits it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gaussloc_train.augment import AUGMENTATIONS  # noqa: E402
from gaussloc_train.data import GaussDataset  # noqa: E402
from gaussloc_train.losses import GaussLoss  # noqa: E402
from gaussloc_train.train import evaluate, load_checkpoint_model, make_loader, parse_size  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--count", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0, help="seed of the augmentation draws")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)

    if not args.checkpoint.is_file():
        raise SystemExit(f"--checkpoint {args.checkpoint}: no such checkpoint")
    torch.set_num_threads(args.threads)
    model, ckpt = load_checkpoint_model(args.checkpoint)
    cfg = ckpt["args"]
    w, h = parse_size(cfg["net_size"])
    criterion = GaussLoss(1.0, "w+js")
    sets = {
        "train, as rendered": GaussDataset(args.data, "train", (w, h), cfg["resize"], max_items=args.count),
        "train, augmented": GaussDataset(args.data, "train", (w, h), cfg["resize"],
                                         augment_cfg=AUGMENTATIONS["full"], seed=args.seed, max_items=args.count),
        "train, photometric only": GaussDataset(args.data, "train", (w, h), cfg["resize"],
                                                augment_cfg=AUGMENTATIONS["photometric"], seed=args.seed,
                                                max_items=args.count),
        "validation": GaussDataset(args.data, "validation", (w, h), cfg["resize"], max_items=args.count),
    }
    print(f"{args.checkpoint}, first {args.count} images of each split")
    print("| images | L_W + L_JS | L_JS | L_W | IoU (network grid) |")
    print("|---|---|---|---|---|")
    for name, ds in sets.items():
        m = evaluate(model, make_loader(ds, 8, 0), criterion, w, h, torch.device("cpu"))
        print(f"| {name} | {m['loss']:.4f} | {m['js']:.4f} | {m['w']:.4f} | {m['iou']:.3f} |")


if __name__ == "__main__":
    main()
