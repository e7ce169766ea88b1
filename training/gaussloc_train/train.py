"""Train MA-Net + E-DSNT on a SPEED+-layout data set (paper §III).

    python -m gaussloc_train.train --data ROOT --out RUN_DIR [--encoder resnet18]
        [--net-size 256x160] [--epochs 30] [--batch-size 8] [--lr 1e-3]
        [--loss w+js|w|js] [--lambda-js 1.0] [--seed 0] [--threads 2]
        [--max-train N] [--resume] [--init OTHER_RUN/best.pt] [--extra-train ROOT2 ...]
        [--ema-decay 0.999]

Writes RUN_DIR/metrics.jsonl (one line per epoch), RUN_DIR/last.pt after every
epoch and RUN_DIR/best.pt (lowest validation loss).  ``--resume`` continues
from last.pt exactly (model, optimiser, scheduler, RNG states; the data order
and augmentation are functions of (seed, epoch, index)).  ``--init`` starts a
new run from another run's weights (fine-tuning a longer schedule on top of a
shorter one); the architecture arguments must match.  ``--extra-train`` adds
the train split of further data sets (e.g. one rendered with another seed):
more distinct images rather than more epochs over the same ones, against
over-fitting; validation stays on ``--data``.  ``--ema-decay`` keeps an exponential
moving average of the weights and BatchNorm statistics (Polyak averaging): validation,
best.pt and the checkpoints' ``model`` are then the average's, the weights being trained
are kept as ``train_model`` (for --resume) and scored in the log as ``raw_val_*``.  The
test split is never read.
"""

import argparse
import json
import math
import os
import random
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .augment import AUGMENTATIONS
from .data import GaussDataset
from .edsnt import edsnt, flat_softmax, normalized_to_pixels
from .labels import ellipse_mask
from .losses import LOSS_MODES, W_TARGETS, GaussLoss
from .model import DEFAULT_ENCODER, build_model, check_size
from .transform import MODES

# Arguments that may differ when resuming (paths and machine resources).
RESUME_OVERRIDABLE = ("data", "out", "threads", "workers", "device", "resume", "quiet", "heatmaps", "stop_after",
                      "last_epoch")


def parse_size(text: str) -> tuple[int, int]:
    w, h = (int(v) for v in text.lower().split("x"))
    return w, h


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="SPEED+-layout data set root")
    ap.add_argument("--out", required=True, help="run directory")
    ap.add_argument("--encoder", default=DEFAULT_ENCODER)
    ap.add_argument("--decoder-channels", default="256,128,64,32,16",
                    help="MA-Net decoder channels (5 comma-separated ints)")
    ap.add_argument("--net-size", default="256x160", help="network input WIDTHxHEIGHT (multiples of 32)")
    ap.add_argument("--resize", default="letterbox", choices=MODES)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-3, help="peak learning rate")
    ap.add_argument("--weight-decay", type=float, default=1e-4)
    ap.add_argument("--schedule", default="onecycle", choices=("onecycle", "cosine"))
    ap.add_argument("--loss", default="w+js", choices=LOSS_MODES)
    ap.add_argument("--lambda-js", type=float, default=1.0)
    ap.add_argument("--w-target", default="analytic", choices=W_TARGETS)
    ap.add_argument("--augment", default="full", choices=tuple(AUGMENTATIONS),
                    help="training augmentation: photometric and geometric (full), photometric only "
                         "(photometric; photometric-mild: half its ranges), or none")
    ap.add_argument("--no-augment", action="store_true", help="the same as --augment none")
    ap.add_argument("--extra-train", action="append", default=[], metavar="ROOT",
                    help="also train on the train split of this SPEED+-layout data set (repeatable); "
                         "validation is always --data's")
    ap.add_argument("--heatmaps", default=None, help="directory of precomputed <stem>.npy label heatmaps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    ap.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    ap.add_argument("--max-train", type=int, default=None)
    ap.add_argument("--max-val", type=int, default=None)
    ap.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    ap.add_argument("--init", default=None,
                    help="warm start: model weights from this checkpoint (.pt), fresh optimiser and schedule; "
                         "the architecture must match")
    ap.add_argument("--stop-after", type=int, default=None,
                    help="leave after this many epochs in this invocation (time-sliced jobs; --resume to go on)")
    ap.add_argument("--last-epoch", type=int, default=None, metavar="N",
                    help="leave once epoch N of the schedule is done, however often the run is resumed "
                         "(a stage cut short by design: rerun, it trains nothing more)"),
    ap.add_argument("--ema-decay", type=float, default=None, metavar="DECAY",
                    help="also keep an exponential moving average of the weights, updated after every "
                         "step with this decay (e.g. 0.999: a horizon of ~1000 steps); it is what "
                         "validation scores and the checkpoints hold")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def ema_decay(args: argparse.Namespace):
    """The run's EMA decay, or None; checkpoints from before ``--ema-decay`` existed have none."""
    decay = getattr(args, "ema_decay", None)
    if decay is not None and not 0.0 < decay < 1.0:
        raise SystemExit(f"--ema-decay {decay}: must lie strictly between 0 and 1")
    return decay


def weight_average(model: torch.nn.Module, decay: float) -> torch.optim.swa_utils.AveragedModel:
    """torch's exponential moving average of ``model``: after each step e ← d·e + (1 − d)·w, for
    the parameters and, with ``use_buffers``, the BatchNorm running statistics too, so that the
    averaged network is evaluated with statistics that follow its own weights (the first update
    copies the weights)."""
    return torch.optim.swa_utils.AveragedModel(
        model, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(decay), use_buffers=True)


def augmentation(args: argparse.Namespace) -> str:
    """The run's augmentation; checkpoints from before ``--augment`` existed resume as ``full``."""
    return "none" if args.no_augment else getattr(args, "augment", "full")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state() -> dict:
    # The CUDA generators too: drop-connect (efficientnet) and dropout draw from them on a GPU,
    # and a resumed run must continue their streams, not restart them from the seed.
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "cuda": cuda}


def set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    # (Checkpoints from before the CUDA state was saved, or made on a CPU, have none.)
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def model_from_args(args: dict) -> torch.nn.Module:
    channels = tuple(int(c) for c in str(args["decoder_channels"]).split(","))
    return build_model(args["encoder"], in_channels=1, decoder_channels=channels)


def load_checkpoint_model(path) -> tuple[torch.nn.Module, dict]:
    """A checkpoint's network, with its weights, in eval mode, and the checkpoint itself (its
    ``args`` describe the network and its input)."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = model_from_args(ckpt["args"])
    model.load_state_dict(ckpt["model"])
    model.eval()
    return model, ckpt


def raster_iou(mu_a, s_a, mu_b, s_b, width: int, height: int) -> float:
    """IoU of two 1-sigma ellipses rasterised at the network pixel centres."""
    a = ellipse_mask(mu_a, s_a, width, height)
    b = ellipse_mask(mu_b, s_b, width, height)
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


ARCHITECTURE_ARGS = ("encoder", "decoder_channels")
# The network is fully convolutional: its weights do not depend on the input size or on how the
# image is fitted to it, so --init may start a run at another input (fine-tuning at a larger one,
# "progressive resizing"); the run says so.  --resume keeps its own saved arguments.
INPUT_ARGS = ("net_size", "resize")


def train_dataset(args: argparse.Namespace, net_size: tuple[int, int]) -> torch.utils.data.Dataset:
    """The train split of --data, followed by those of the --extra-train sets.

    Each extra set k gets its own augmentation seed (seed + k * 2**32), so that
    sample i of every set does not draw the same augmentation as sample i of
    the first.  --max-train applies to each set."""
    extra = getattr(args, "extra_train", None) or []  # absent from checkpoints of older runs
    if extra and args.heatmaps:
        raise ValueError("--heatmaps (one directory of precomputed heatmaps) cannot serve --extra-train sets")
    sets = [
        GaussDataset(root, "train", net_size, args.resize, augment_cfg=AUGMENTATIONS[augmentation(args)],
                     seed=args.seed + k * 2**32, max_items=args.max_train, heatmaps_dir=args.heatmaps)
        for k, root in enumerate([args.data, *extra])
    ]
    return sets[0] if len(sets) == 1 else EpochConcat(sets)


class EpochConcat(torch.utils.data.ConcatDataset):
    """ConcatDataset that passes the training loop's ``epoch`` on to its parts
    (their augmentation draws are functions of the epoch)."""

    @property
    def epoch(self) -> int:
        return self.datasets[0].epoch

    @epoch.setter
    def epoch(self, value: int) -> None:
        for ds in self.datasets:
            ds.epoch = value


def load_init_weights(model: torch.nn.Module, path: Path, cfg: dict) -> None:
    """Load only the model weights of another run's checkpoint (``--init``).

    Refuses, naming the argument, a checkpoint whose architecture differs from this run's: a
    silently partial load would train a different network than the one the args describe."""
    if not path.is_file():
        raise SystemExit(f"--init {path}: no such checkpoint")
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    saved = ckpt.get("args", {})
    for key in ARCHITECTURE_ARGS:
        if key in saved and str(saved[key]) != str(cfg[key]):
            raise SystemExit(f"--init {path}: checkpoint has {key}={saved[key]!r}, this run {cfg[key]!r}")
    for key in INPUT_ARGS:
        if key in saved and str(saved[key]) != str(cfg[key]):
            print(f"--init {path}: the checkpoint was trained with {key}={saved[key]!r}; this run uses {cfg[key]!r}")
    model.load_state_dict(ckpt["model"])


def save_atomic(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def make_loader(ds, batch_size: int, workers: int, order=None):
    return torch.utils.data.DataLoader(
        ds, batch_size=batch_size, sampler=order, num_workers=workers, drop_last=False
    )


def to_device(batch: dict, device) -> dict:
    return {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}


def evaluate(model, loader, criterion, width: int, height: int, device) -> dict:
    model.eval()
    totals = {"loss": 0.0, "w": 0.0, "js": 0.0, "iou": 0.0}
    n = 0
    with torch.no_grad():
        for batch in loader:
            batch = to_device(batch, device)
            logits = model(batch["image"])
            loss, parts = criterion(logits, batch["heatmap"], batch["mu"], batch["sigma"])
            k = logits.shape[0]
            mu_pd, s_pd = normalized_to_pixels(*edsnt(flat_softmax(logits)), width, height)
            for i in range(k):
                totals["iou"] += raster_iou(mu_pd[i].cpu().numpy(), s_pd[i].cpu().numpy(),
                                            batch["mu"][i].cpu().numpy(), batch["sigma"][i].cpu().numpy(),
                                            width, height)
            totals["loss"] += float(loss) * k
            totals["w"] += parts["w"] * k
            totals["js"] += parts["js"] * k
            n += k
    return {key: v / n for key, v in totals.items()}


def run(args: argparse.Namespace) -> Path:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    last_path, best_path, log_path = out / "last.pt", out / "best.pt", out / "metrics.jsonl"
    ckpt = None
    if args.resume and last_path.exists():
        ckpt = torch.load(last_path, map_location="cpu", weights_only=False)
        saved = ckpt["args"]
        for key, value in saved.items():
            if key not in RESUME_OVERRIDABLE and getattr(args, key, value) != value:
                print(f"resume: keeping saved {key}={value!r} (command line said {getattr(args, key)!r})")
        defaults = build_parser()
        for key, value in vars(args).items():
            if key not in saved and key not in RESUME_OVERRIDABLE and value != defaults.get_default(key):
                print(f"resume: the saved run predates --{key.replace('_', '-')}; ignoring {value!r}")
        args = argparse.Namespace(**{**saved, **{k: getattr(args, k) for k in RESUME_OVERRIDABLE}})
    cfg = vars(args)

    torch.set_num_threads(args.threads)
    seed_everything(args.seed)
    net_w, net_h = parse_size(args.net_size)
    check_size(net_w, net_h)

    train_ds = train_dataset(args, (net_w, net_h))
    val_ds = GaussDataset(args.data, "validation", (net_w, net_h), args.resize,
                          seed=args.seed, max_items=args.max_val, heatmaps_dir=args.heatmaps)
    val_loader = make_loader(val_ds, args.batch_size, args.workers)

    device = torch.device(args.device)
    model = model_from_args(cfg).to(device)
    criterion = GaussLoss(args.lambda_js, args.loss, args.w_target)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    steps_per_epoch = math.ceil(len(train_ds) / args.batch_size)
    total_steps = args.epochs * steps_per_epoch
    if args.schedule == "onecycle":
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=total_steps, pct_start=0.1)
    else:
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total_steps)

    decay = ema_decay(args)
    start_epoch, best_val = 0, math.inf
    if ckpt is not None:
        model.load_state_dict(ckpt.get("train_model", ckpt["model"]))
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        set_rng_state(ckpt["rng"])
        start_epoch, best_val = ckpt["epoch"], ckpt["best_val"]
        print(f"resumed from {last_path} after epoch {start_epoch}")
    else:
        if args.init:
            load_init_weights(model, Path(args.init), cfg)
            print(f"initialised weights from {args.init}")
        (out / "args.json").write_text(json.dumps(cfg, indent=1))
    ema = None
    if decay is not None:
        ema = weight_average(model, decay)
        if ckpt is not None:
            if "train_model" not in ckpt:
                raise SystemExit(f"--resume {last_path}: the run kept no weight average to continue")
            ema.module.load_state_dict(ckpt["model"])
            ema.n_averaged.fill_(ckpt["ema_updates"])
    # Drop log lines of epochs that will be (re)computed.
    if log_path.exists():
        kept = [l for l in log_path.read_text().splitlines() if l and json.loads(l)["epoch"] <= start_epoch]
        log_path.write_text("".join(l + "\n" for l in kept))

    end_epoch = args.epochs if args.stop_after is None else min(args.epochs, start_epoch + args.stop_after)
    if args.last_epoch is not None:
        end_epoch = min(end_epoch, args.last_epoch)
    for epoch in range(start_epoch, end_epoch):
        t0 = time.time()
        train_ds.epoch = epoch
        order = np.random.default_rng([args.seed, epoch]).permutation(len(train_ds)).tolist()
        loader = make_loader(train_ds, args.batch_size, args.workers, order)
        model.train()
        sums, n = {"loss": 0.0, "w": 0.0, "js": 0.0}, 0
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{args.epochs}", disable=args.quiet, leave=False)
        for batch in bar:
            batch = to_device(batch, device)
            loss, parts = criterion(model(batch["image"]), batch["heatmap"], batch["mu"], batch["sigma"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            if ema is not None:
                ema.update_parameters(model)
            k = batch["image"].shape[0]
            sums["loss"] += float(loss.detach()) * k
            sums["w"] += parts["w"] * k
            sums["js"] += parts["js"] * k
            n += k
            bar.set_postfix(loss=f"{sums['loss'] / n:.4f}", w=f"{parts['w']:.4f}", js=f"{parts['js']:.4f}")
        # The weights checkpointed (and shipped): the average's when there is one.
        scored = model if ema is None else ema.module
        val = evaluate(scored, val_loader, criterion, net_w, net_h, device)
        record = {
            "epoch": epoch + 1,
            "train_loss": sums["loss"] / n,
            "train_w": sums["w"] / n,
            "train_js": sums["js"] / n,
            "val_loss": val["loss"],
            "val_w": val["w"],
            "val_js": val["js"],
            "val_iou": val["iou"],
            "lr": sched.get_last_lr()[0],
        }
        if ema is not None:
            raw = evaluate(model, val_loader, criterion, net_w, net_h, device)
            record.update({f"raw_val_{k}": raw[k] for k in ("loss", "w", "js", "iou")})
        record["time_s"] = time.time() - t0
        improved = val["loss"] < best_val
        best_val = min(best_val, val["loss"])
        state = {
            "model": {k: v.cpu() for k, v in scored.state_dict().items()},
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "epoch": epoch + 1,
            "best_val": best_val,
            "rng": rng_state(),
            "args": cfg,
            "train_images": len(train_ds),
        }
        if ema is not None:
            state["train_model"] = {k: v.cpu() for k, v in model.state_dict().items()}
            state["ema_updates"] = int(ema.n_averaged)
        with open(log_path, "a") as f:
            f.write(json.dumps(record) + "\n")
        # best.pt first: killed between the two, the resumed run repeats this epoch (last.pt is
        # still the previous one) and rewrites best.pt, where the other order would leave a
        # stale best.pt behind a last.pt whose best_val says it is current.
        if improved:
            save_atomic(state, best_path)
        save_atomic(state, last_path)
        print(json.dumps(record), flush=True)
    return out


def main(argv=None) -> Path:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    main()
