"""``train.py --ema-decay``: the exponential moving average of the weights (Polyak averaging)."""

import json

import pytest
import torch

from gaussloc_train import export, synthetic, train
from gaussloc_train.data import GaussDataset
from gaussloc_train.losses import GaussLoss
from gaussloc_train.tiny import TINY_DECODER_CHANNELS, TINY_ENCODER

DECAY = 0.75


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # 8 training images and a batch of 8: one optimiser step, so one average update, per epoch.
    root = tmp_path_factory.mktemp("ema") / "data"
    return synthetic.make_synthetic_dataset(root, width=192, height=120, counts=(8, 4, 4))


def args(data, run, *extra):
    return ["--data", str(data), "--out", str(run), "--encoder", TINY_ENCODER,
            "--decoder-channels", TINY_DECODER_CHANNELS, "--net-size", "96x64", "--epochs", "2",
            "--batch-size", "8", "--lr", "3e-3", "--threads", "1", "--quiet", "--no-augment", *extra]


def load(path):
    return torch.load(path, map_location="cpu", weights_only=False)


def test_the_average_is_scored_checkpointed_and_resumed(data, tmp_path):
    """Epoch 1's average is the trained weights (the first update copies them), epoch 2's is
    d·w₁ + (1 − d)·w₂, BatchNorm statistics included; the checkpoint's ``model`` is the
    average (what validation scored, what best.pt and the export hold), ``train_model`` the
    trained weights; a run stopped and resumed equals a straight one to the bit."""
    run = tmp_path / "run"
    train.main(args(data, run, "--ema-decay", str(DECAY), "--stop-after", "1"))
    first = load(run / "last.pt")
    assert first["ema_updates"] == 1
    for key, w1 in first["train_model"].items():
        torch.testing.assert_close(first["model"][key], w1, rtol=0, atol=0, msg=key)

    train.main(args(data, run, "--ema-decay", str(DECAY), "--resume"))
    second = load(run / "last.pt")
    assert second["ema_updates"] == 2
    moved = 0
    for key, w2 in second["train_model"].items():
        if not w2.is_floating_point():
            continue
        expected = DECAY * first["train_model"][key] + (1 - DECAY) * w2
        torch.testing.assert_close(second["model"][key], expected, msg=key)
        moved += int(not torch.equal(second["model"][key], w2))
    assert moved > 0, "the average equals the trained weights: no averaging happened"
    assert any("running_mean" in k for k in second["model"]), "no BatchNorm statistics were averaged"

    train.main(args(data, tmp_path / "straight", "--ema-decay", str(DECAY)))
    straight = load(tmp_path / "straight" / "last.pt")
    for part in ("model", "train_model"):
        for key, value in straight[part].items():
            torch.testing.assert_close(second[part][key], value, rtol=0, atol=0, msg=f"{part}.{key}")

    # The log scores both; val_* is the checkpointed average's.
    lines = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [1, 2]
    assert lines[0]["val_loss"] == pytest.approx(lines[0]["raw_val_loss"], rel=1e-6)  # a copy
    assert lines[1]["val_loss"] != lines[1]["raw_val_loss"]
    model, _ = train.load_checkpoint_model(run / "last.pt")
    val = GaussDataset(data, "validation", (96, 64), "letterbox", seed=0)
    scored = train.evaluate(model, train.make_loader(val, 8, 0), GaussLoss(1.0, "w+js", "analytic"), 96, 64, "cpu")
    assert scored["loss"] == pytest.approx(lines[1]["val_loss"], rel=1e-5)

    # The export is the average's (export checks the file against the checkpoint's ``model``).
    assert export.export(run / "last.pt", tmp_path / "ema.onnx") < 1e-3

    # A checkpoint whose arguments name an average but which holds none cannot resume it.
    ckpt = load(run / "last.pt")
    del ckpt["train_model"]
    torch.save(ckpt, run / "last.pt")
    with pytest.raises(SystemExit, match="kept no weight average"):
        train.main(args(data, run, "--ema-decay", str(DECAY), "--resume"))


def test_without_ema_nothing_changes(data, tmp_path):
    """No ``--ema-decay``: the checkpoint holds the trained weights only, the log no raw_val_*."""
    train.main(args(data, tmp_path / "run", "--epochs", "1"))
    ckpt = load(tmp_path / "run" / "last.pt")
    assert "train_model" not in ckpt and "ema_updates" not in ckpt
    (line,) = [json.loads(l) for l in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert not any(k.startswith("raw_val") for k in line)


def test_bad_decay_and_resuming_a_run_without_average(data, tmp_path, capsys):
    for bad in ("0", "1", "1.5", "-0.1"):
        with pytest.raises(SystemExit, match="--ema-decay"):
            train.main(args(data, tmp_path / f"bad{bad}", "--ema-decay", bad))
    # A run started without an average resumes without one (the saved arguments win), and says so.
    run = tmp_path / "plain"
    train.main(args(data, run, "--stop-after", "1"))
    capsys.readouterr()
    train.main(args(data, run, "--resume", "--ema-decay", str(DECAY)))
    assert "keeping saved ema_decay=None" in capsys.readouterr().out
    assert "train_model" not in load(run / "last.pt")
    # A checkpoint from before the option (no ``ema_decay`` in its arguments) says so too.
    old = tmp_path / "old"
    train.main(args(data, old, "--stop-after", "1"))
    ckpt = load(old / "last.pt")
    del ckpt["args"]["ema_decay"]
    torch.save(ckpt, old / "last.pt")
    capsys.readouterr()
    train.main(args(data, old, "--resume", "--ema-decay", str(DECAY)))
    assert "the saved run predates --ema-decay; ignoring 0.75" in capsys.readouterr().out
    assert "train_model" not in load(old / "last.pt")
