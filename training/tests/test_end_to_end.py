"""Tiny end-to-end run: synthetic data -> 2 epochs -> ONNX -> onnxruntime."""

import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from gaussloc_train import train
from gaussloc_train.augment import PHOTOMETRIC_ONLY, AugmentConfig
from gaussloc_train.edsnt import edsnt, flat_softmax
from gaussloc_train.tiny import TINY_DECODER_CHANNELS, TINY_ENCODER, make_tiny_model

METADATA_KEYS = {
    "gaussloc.format_version", "gaussloc.input_name", "gaussloc.output_name",
    "gaussloc.input_width", "gaussloc.input_height", "gaussloc.input_channels",
    "gaussloc.color", "gaussloc.layout", "gaussloc.pixel_scale", "gaussloc.mean",
    "gaussloc.std", "gaussloc.resize", "gaussloc.output", "gaussloc.encoder",
    "gaussloc.loss", "gaussloc.train_images", "gaussloc.seed", "gaussloc.decoder_channels",
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    return out, make_tiny_model(out)


def test_tiny_export_runs_in_onnxruntime(tiny):
    out, path = tiny
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto)
    assert proto.ir_version <= 10
    assert {op.domain: op.version for op in proto.opset_import}.get("", None) == 17
    meta = {p.key: p.value for p in proto.metadata_props}
    assert set(meta) == METADATA_KEYS
    assert meta["gaussloc.input_width"] == "96" and meta["gaussloc.input_height"] == "64"
    assert meta["gaussloc.input_channels"] == "1" and meta["gaussloc.color"] == "gray"
    assert meta["gaussloc.resize"] == "letterbox" and meta["gaussloc.output"] == "logits"
    assert float(meta["gaussloc.pixel_scale"]) == pytest.approx(1 / 255)
    assert meta["gaussloc.train_images"] == "8"

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (inp,), (outp,) = sess.get_inputs(), sess.get_outputs()
    assert inp.name == "image" and inp.shape == [1, 1, 64, 96]
    assert outp.name == "logits"
    x = np.random.default_rng(0).normal(size=(1, 1, 64, 96)).astype(np.float32)
    logits = sess.run(["logits"], {"image": x})[0]
    assert logits.shape == (1, 1, 64, 96) and np.isfinite(logits).all()
    mu, cov = edsnt(flat_softmax(torch.from_numpy(logits)))
    assert torch.isfinite(mu).all() and (torch.linalg.eigvalsh(cov) > 0).all()

    lines = [json.loads(l) for l in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [1, 2]
    assert {"train_loss", "train_w", "train_js", "val_loss", "val_iou", "time_s"} <= set(lines[0])


def test_resume_continues_exactly(tiny, tmp_path):
    """Two epochs in one go == one epoch, kill, resume for the second; and the
    test split is never read."""
    out, _ = tiny
    data = tmp_path / "data"
    shutil.copytree(out / "data", data)
    (data / "test.json").unlink()
    (data / "labels" / "test.json").unlink()
    args = ["--data", str(data), "--out", str(tmp_path / "run"), "--encoder", TINY_ENCODER,
            "--decoder-channels", TINY_DECODER_CHANNELS, "--net-size", "96x64", "--epochs", "2",
            "--batch-size", "4", "--lr", "3e-3", "--threads", "1", "--quiet"]
    train.main(args + ["--stop-after", "1"])
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 1
    train.main(args + ["--resume"])
    resumed = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    straight = torch.load(out / "run" / "last.pt", weights_only=False)
    assert resumed["epoch"] == straight["epoch"] == 2
    for key, value in straight["model"].items():
        torch.testing.assert_close(resumed["model"][key], value, rtol=0, atol=0, msg=key)
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(l)["epoch"] for l in lines] == [1, 2]


def test_precomputed_heatmaps(tiny, tmp_path):
    """--heatmaps DIR trains on stored label heatmaps (no augmentation)."""
    from gaussloc_train.data import GaussDataset
    from gaussloc_train.labels import render_heatmap

    out, _ = tiny
    data = out / "data"
    heat_dir = tmp_path / "heatmaps"
    heat_dir.mkdir()
    for split in ("train", "validation"):
        ds = GaussDataset(data, split, (96, 64))
        for rec in ds.records:
            mu, cov = ds.transform.gaussian_to_net(rec["mean"], rec["covariance"])
            name = rec["filename"].rsplit(".", 1)[0] + ".npy"
            np.save(heat_dir / name, render_heatmap(mu, cov, 96, 64).astype(np.float32))
        stored = GaussDataset(data, split, (96, 64), heatmaps_dir=heat_dir)[0]
        torch.testing.assert_close(stored["heatmap"], ds[0]["heatmap"])
    with pytest.raises(ValueError):
        GaussDataset(data, "train", (96, 64), heatmaps_dir=heat_dir, augment_cfg=AugmentConfig())
    # Photometric augmentation leaves the label where it is, so stored heatmaps stay valid.
    photo = GaussDataset(data, "train", (96, 64), heatmaps_dir=heat_dir, augment_cfg=PHOTOMETRIC_ONLY)[0]
    torch.testing.assert_close(photo["heatmap"], GaussDataset(data, "train", (96, 64))[0]["heatmap"])
    train.main(["--data", str(data), "--out", str(tmp_path / "run"), "--encoder", TINY_ENCODER,
                "--decoder-channels", TINY_DECODER_CHANNELS, "--net-size", "96x64", "--epochs", "1",
                "--batch-size", "4", "--threads", "1", "--quiet", "--no-augment", "--heatmaps", str(heat_dir)])
    assert (tmp_path / "run" / "best.pt").exists()


def test_metadata_describes_training_preprocessing(tiny):
    """A consumer that only reads the metadata feeds the network exactly what
    training fed it (for an unaugmented sample)."""
    from PIL import Image

    from gaussloc_train.data import GaussDataset
    from gaussloc_train.transform import NetTransform

    out, path = tiny
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    ds = GaussDataset(out / "data", "validation", (96, 64))
    rec = ds.records[0]
    img = Image.open(out / "data" / "images" / rec["filename"]).convert("L")
    t = NetTransform(img.width, img.height, int(meta["gaussloc.input_width"]),
                     int(meta["gaussloc.input_height"]), meta["gaussloc.resize"])
    p = np.asarray(t.apply_to_image(img), dtype=np.float32)
    x = (p * float(meta["gaussloc.pixel_scale"]) - float(meta["gaussloc.mean"])) / float(meta["gaussloc.std"])
    np.testing.assert_allclose(x[None], ds[0]["image"].numpy(), atol=1e-5)


def test_export_at_another_input_size(tiny, tmp_path):
    """`export --net-size` writes the same weights for another input (fully convolutional
    network): the graph, the metadata and `gaussloc.trained_input` say so, the logits match
    torch at that size; a size MA-Net cannot take is refused by name."""
    from gaussloc_train import export

    out, _ = tiny
    path = tmp_path / "wide.onnx"
    export.main(["--checkpoint", str(out / "run" / "best.pt"), "--out", str(path),
                 "--net-size", "128x96", "--resize", "stretch"])
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert set(meta) == METADATA_KEYS | {"gaussloc.trained_input"}
    assert (meta["gaussloc.input_width"], meta["gaussloc.input_height"]) == ("128", "96")
    assert meta["gaussloc.resize"] == "stretch" and meta["gaussloc.trained_input"] == "96x64 letterbox"
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert sess.get_inputs()[0].shape == [1, 1, 96, 128]
    with pytest.raises(SystemExit, match="100x64 must be divisible by 32"):
        export.main(["--checkpoint", str(out / "run" / "best.pt"), "--out", str(tmp_path / "bad.onnx"),
                     "--net-size", "100x64"])


def test_import_onnx_recovers_a_trainable_checkpoint(tiny, tmp_path):
    """The exported file (BatchNorm folded into the convolutions) turns back into a checkpoint
    whose eval-mode output is the original's, whose BatchNorm statistics are those of the
    calibration images, and which `train --init` accepts."""
    from gaussloc_train import import_onnx
    from gaussloc_train.data import GaussDataset

    out, path = tiny
    ckpt_path = import_onnx.main(["--onnx", str(path), "--data", str(out / "data"),
                                  "--out", str(tmp_path / "imported.pt")])
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    assert ckpt["args"]["decoder_channels"] == TINY_DECODER_CHANNELS
    assert ckpt["import_check"]["max_abs_diff"] < 1e-3

    original = torch.load(out / "run" / "best.pt", map_location="cpu", weights_only=False)
    a, b = train.model_from_args(original["args"]), train.model_from_args(ckpt["args"])
    a.load_state_dict(original["model"])
    b.load_state_dict(ckpt["model"])
    a.eval(), b.eval()
    x = GaussDataset(out / "data", "validation", (96, 64))[0]["image"][None]
    with torch.no_grad():
        np.testing.assert_allclose(b(x).numpy(), a(x).numpy(), atol=1e-3, rtol=1e-4)

    # A BatchNorm's running statistics are its input's over the calibration images: in train
    # mode on those images the recovered network normalises as in eval mode.
    calib = torch.stack([s["image"] for s in GaussDataset(out / "data", "train", (96, 64))])
    # Eval first: a train-mode pass updates the running statistics.
    with torch.no_grad():
        eval_mode = b(calib).numpy()
    b.train()
    with torch.no_grad():
        train_mode = b(calib).numpy()
    np.testing.assert_allclose(train_mode, eval_mode, atol=1e-2 * max(1.0, float(np.abs(eval_mode).max())))

    train.main(["--data", str(out / "data"), "--out", str(tmp_path / "ft"), "--init", str(ckpt_path),
                "--encoder", TINY_ENCODER, "--decoder-channels", TINY_DECODER_CHANNELS,
                "--net-size", "96x64", "--epochs", "1", "--batch-size", "4", "--threads", "1", "--quiet"])
    assert (tmp_path / "ft" / "best.pt").exists()


def test_init_at_another_input_size(tiny, tmp_path, capsys):
    """`--init` takes a checkpoint trained at another input size (the network is fully
    convolutional: fine-tuning at a larger input), says so, and starts from its weights; another
    architecture is still refused by name."""
    out, _ = tiny
    source = out / "run" / "best.pt"
    common = ["--data", str(out / "data"), "--init", str(source), "--encoder", TINY_ENCODER,
              "--epochs", "1", "--batch-size", "4", "--threads", "1", "--quiet", "--no-augment"]
    # lr 0: the run's weights stay the checkpoint's, so "started from them" is checkable exactly.
    train.main(common + ["--out", str(tmp_path / "big"), "--decoder-channels", TINY_DECODER_CHANNELS,
                         "--net-size", "128x96", "--lr", "0"])
    assert "trained with net_size='96x64'; this run uses '128x96'" in capsys.readouterr().out
    got = torch.load(tmp_path / "big" / "last.pt", map_location="cpu", weights_only=False)
    want = torch.load(source, map_location="cpu", weights_only=False)["model"]
    assert got["args"]["net_size"] == "128x96"
    for k, v in want.items():
        if v.is_floating_point() and "running" not in k:  # train mode updates BatchNorm statistics
            assert torch.equal(got["model"][k], v), k
    with pytest.raises(SystemExit, match="checkpoint has decoder_channels="):
        train.main(common + ["--out", str(tmp_path / "other"), "--decoder-channels", "64,32,16,8,8",
                             "--net-size", "128x96"])


def test_import_onnx_refuses_a_contradicting_decoder(tiny, tmp_path):
    from gaussloc_train import import_onnx

    out, path = tiny
    with pytest.raises(SystemExit, match="decoder channels"):
        import_onnx.main(["--onnx", str(path), "--data", str(out / "data"), "--out", str(tmp_path / "x.pt"),
                          "--decoder-channels", "64,32,16,8,8"])


def test_import_onnx_refuses_what_it_cannot_unfold():
    """A module called twice per forward pass, a BatchNorm not right after a convolution, and an
    unfolded BatchNormalization node in the graph are refused by name, not mis-paired."""
    import onnx.helper as oh

    from gaussloc_train import import_onnx

    class Twice(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.conv = torch.nn.Conv2d(1, 1, 1)

        def forward(self, x):
            return self.conv(self.conv(x))

    x = torch.zeros(1, 1, 4, 4)
    with pytest.raises(import_onnx.ImportError_, match="more than once"):
        import_onnx.execution_order(Twice(), x)

    bn_first = torch.nn.Sequential(torch.nn.BatchNorm2d(1), torch.nn.Conv2d(1, 1, 1)).eval()
    with pytest.raises(import_onnx.ImportError_, match="does not follow a convolution"):
        import_onnx.pair_convs_with_batchnorms(import_onnx.execution_order(bn_first, x))

    graph = oh.make_graph([oh.make_node("BatchNormalization", ["x", "s", "b", "m", "v"], ["y"], name="bn0")],
                          "g", [], [])
    with pytest.raises(import_onnx.ImportError_, match="bn0: BatchNormalization left unfolded"):
        import_onnx.onnx_convs(oh.make_model(graph))


def load_tool(name: str):
    """A script of training/tools as a module."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return tool


def test_augment_gap_tool_scores_the_three_sets(tiny, capsys):
    """training/tools/augment_gap.py (docs/ACCURACY.md, "Training without augmentation"): one
    row per image set, finite losses, and the augmented training images differ from the
    rendered ones while the rendered row is the training loop's own evaluation of them."""
    out, _ = tiny
    tool = load_tool("augment_gap")
    ckpt = out / "run" / "best.pt"
    tool.main(["--data", str(out / "data"), "--checkpoint", str(ckpt), "--count", "8", "--threads", "1"])
    rows = [l for l in capsys.readouterr().out.splitlines() if l.startswith("| ") and "---" not in l][1:]
    table = {r.split("|")[1].strip(): [float(x) for x in r.split("|")[2:6]] for r in rows}
    assert list(table) == ["train, as rendered", "train, augmented", "train, photometric only", "validation"]
    assert all(np.isfinite(v).all() and 0 <= v[3] <= 1 for v in table.values())
    assert table["train, as rendered"] != table["train, augmented"]

    model, _ = train.load_checkpoint_model(ckpt)
    from gaussloc_train.data import GaussDataset
    from gaussloc_train.losses import GaussLoss
    ds = GaussDataset(out / "data", "train", (96, 64), "letterbox", max_items=8)
    ref = train.evaluate(model, train.make_loader(ds, 8, 0), GaussLoss(1.0, "w+js"), 96, 64, torch.device("cpu"))
    assert table["train, as rendered"][0] == pytest.approx(ref["loss"], abs=1e-4)

    missing = out / "run" / "no-such.pt"
    with pytest.raises(SystemExit, match="no such checkpoint"):
        tool.main(["--data", str(out / "data"), "--checkpoint", str(missing)])


def mirror_equivariant_model(path: Path, w: int, h: int) -> Path:
    """An ONNX "network" whose logits are 20 x its input: it commutes with the mirror."""
    import onnx.helper as oh

    graph = oh.make_graph(
        [oh.make_node("Mul", ["image", "k"], ["logits"])], "scale",
        [oh.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, h, w])],
        [oh.make_tensor_value_info("logits", onnx.TensorProto.FLOAT, [1, 1, h, w])],
        [oh.make_tensor("k", onnx.TensorProto.FLOAT, [], [20.0])])
    model = oh.make_model(graph, opset_imports=[oh.make_opsetid("", 17)], ir_version=10)
    oh.set_model_props(model, {"gaussloc.input_width": str(w), "gaussloc.input_height": str(h),
                               "gaussloc.resize": "letterbox"})
    onnx.save(model, str(path))
    return path


def test_flip_average_tool(tiny, tmp_path):
    """training/tools/flip_average_check.py (docs/ACCURACY.md, "Test-time flip averaging"): a
    network that commutes with the mirror gives four equal rows, on a data set's validation split
    and on a recording's frames; a trained one does not; a file that is no MCAP, or an MCAP without
images and ground truth, is refused."""
    out, tiny_model = tiny
    tool = load_tool("flip_average_check")
    equivariant = mirror_equivariant_model(tmp_path / "scale.onnx", 96, 64)
    root = Path(__file__).resolve().parents[2]
    for source in (["--data", str(out / "data"), "--count", "4"],
                   ["--recording", str(root / "recordings" / "tumbling.mcap")]):
        rows = tool.main(source + ["--model", str(equivariant)])
        assert list(rows) == list(tool.VARIANTS)
        assert rows["plain"]["images"] == (4 if source[0] == "--data" else 90)
        for key in tool.VARIANTS[1:]:
            assert rows[key]["iou"] == pytest.approx(rows["plain"]["iou"], abs=1e-9), (source[0], key)
            np.testing.assert_allclose(rows[key]["centre_error"], rows["plain"]["centre_error"], atol=1e-6)
        assert 0 < rows["plain"]["iou"] <= 1 and np.isfinite(rows["plain"]["standard_error"]).all()
    trained = tool.main(["--data", str(out / "data"), "--count", "4", "--model", str(tiny_model)])
    assert trained["mirrored only"]["centre_error"] != trained["plain"]["centre_error"]
    bad = tmp_path / "bad.mcap"
    bad.write_text("not an mcap")
    with pytest.raises(SystemExit, match="bad.mcap: not a readable MCAP recording"):
        tool.main(["--recording", str(bad), "--model", str(equivariant)])
    from mcap.writer import Writer

    empty = tmp_path / "empty.mcap"
    with open(empty, "wb") as f:
        writer = Writer(f)
        writer.start()
        writer.finish()
    with pytest.raises(SystemExit, match="empty.mcap: no frame with both /camera/image_raw and /gaussloc/ground_truth"):
        tool.main(["--recording", str(empty), "--model", str(equivariant)])


def test_augment_option_and_old_checkpoints():
    """``--augment`` picks the training augmentation, ``--no-augment`` is ``--augment none``,
    and a checkpoint's args from before the option (no ``augment`` key) resume as ``full``."""
    import argparse

    base = ["--data", "d", "--out", "o"]
    parse = train.build_parser().parse_args
    assert train.augmentation(parse(base)) == "full"
    assert train.augmentation(parse(base + ["--augment", "photometric"])) == "photometric"
    assert train.augmentation(parse(base + ["--no-augment"])) == "none"
    old = vars(parse(base))
    del old["augment"]
    assert train.augmentation(argparse.Namespace(**old)) == "full"
    with pytest.raises(SystemExit):
        parse(base + ["--augment", "geometric"])


def test_targetless_frames_tool(tmp_path, capsys):
    """training/tools/targetless_frames.py (docs/NODE.md, "No target in view"): the recording's
    first image, then the four target-less ones, of its size, encoding and frame, a second
    apart; a recording without images is refused."""
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    tool = load_tool("targetless_frames")
    root = Path(__file__).resolve().parents[2]
    like = root / "recordings" / "tumbling.mcap"
    out = tmp_path / "targetless.mcap"
    tool.main(["--like", str(like), "--out", str(out)])
    assert capsys.readouterr().out.splitlines() == [
        "frame 0: real", "frame 1: black", "frame 2: noise", "frame 3: gradient", "frame 4: half_lit"]
    store = get_typestore(Stores.ROS2_JAZZY)
    with like.open("rb") as f:
        _, _, first = next(make_reader(f).iter_messages(topics=["/camera/image_raw"]))
    real = store.deserialize_cdr(first.data, "sensor_msgs/msg/Image")
    with out.open("rb") as f:
        images = [store.deserialize_cdr(m.data, "sensor_msgs/msg/Image")
                  for _, _, m in make_reader(f).iter_messages(topics=["/camera/image_raw"])]
    assert len(images) == 5
    assert bytes(images[0].data) == bytes(real.data)
    for i, img in enumerate(images):
        assert (img.width, img.height, img.encoding, img.step) == (real.width, real.height, real.encoding, real.step)
        assert img.header.frame_id == real.header.frame_id
        assert img.header.stamp.sec == real.header.stamp.sec + i
    assert not np.asarray(images[1].data).any()
    half = np.asarray(images[4].data).reshape(real.height, real.step)
    assert half[:, : real.step // 2].min() == 180 and half[:, real.step // 2 :].max() == 0
    empty = tmp_path / "empty.mcap"
    from mcap.writer import Writer
    with empty.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.finish()
    with pytest.raises(SystemExit, match="empty.mcap: no sensor_msgs/msg/Image on /camera/image_raw"):
        tool.main(["--like", str(empty), "--out", str(tmp_path / "x.mcap")])


def test_last_epoch_holds_across_resumes(tiny, tmp_path):
    """--last-epoch N leaves once epoch N of the schedule is done, and a rerun with it trains
    nothing more (where --stop-after, counted per invocation, would go on: the recipe's stage
    cut short by design must not change when its job is rerun)."""
    out, _ = tiny
    args = ["--data", str(out / "data"), "--out", str(tmp_path / "run"), "--encoder", TINY_ENCODER,
            "--decoder-channels", TINY_DECODER_CHANNELS, "--net-size", "96x64", "--epochs", "3",
            "--batch-size", "4", "--lr", "3e-3", "--threads", "1", "--quiet", "--resume", "--last-epoch", "1"]
    train.main(args)
    first = (tmp_path / "run" / "last.pt").read_bytes()
    train.main(args)
    assert (tmp_path / "run" / "last.pt").read_bytes() == first
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(l)["epoch"] for l in lines] == [1]
    # --stop-after counts in this invocation: resumed with it, the run goes on to epoch 2.
    train.main(args[:-2] + ["--stop-after", "1"])
    lines = (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(l)["epoch"] for l in lines] == [1, 2]
