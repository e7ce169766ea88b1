"""What the pipeline's flip averaging (`flip_average`) does to the network's estimate. Runs an
exported model through onnxruntime on each image and on its mirror image (output mirrored back),
and prints, for the plain output, the mirrored one alone, the mean of the two softmaxes and the
softmax of the mean of the two logits (the pipeline's choice): the mean IoU at the network grid
(plain E-DSNT, as the training loop's validation metric) and the mean signed centre error in
source pixels with its standard error.

    .venv/bin/python training/tools/flip_average_check.py --data data/sim6k \
        --model models/gaussloc.onnx --count 200
    .venv/bin/python training/tools/flip_average_check.py --recording recordings/tumbling.mcap \
        --model models/gaussloc.onnx

(docs/ACCURACY.md, "Test-time flip averaging".) `--data` takes the first N validation images
through the data set's validation transform (`GaussDataset`, no augmentation); `--recording` the
frames of a simulated recording (`/camera/image_raw`, truth `/gaussloc/ground_truth`) through the
same transform. The mirrored image of an object that is not mirror-symmetric is the image of
another object (its mirror twin); where the network places that twin's ellipsoid centre off by
a bias that depends on the attitude, the bias averages out over a data set's uniform attitudes
but not over a recording's narrow range of them: the signed centre error shows which.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Iterator

import numpy as np
import onnxruntime as ort
import torch
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gaussloc_train.data import GaussDataset, content_pixels, network_input  # noqa: E402
from gaussloc_train.edsnt import edsnt, flat_softmax, normalized_to_pixels  # noqa: E402
from gaussloc_train.train import raster_iou  # noqa: E402
from gaussloc_train.transform import NetTransform  # noqa: E402

VARIANTS = ("plain", "mirrored only", "mean of probabilities", "mean of logits")


def dataset_samples(data: Path, count: int, w: int, h: int, resize: str) -> Iterator[tuple]:
    """(network input [1, 1, h, w], true mean and covariance at the network grid, source px per
    network px) of the first `count` validation images."""
    ds = GaussDataset(data, "validation", (w, h), resize=resize, max_items=count)
    for i in range(len(ds)):
        item = ds[i]
        yield item["image"][None].numpy(), item["mu"].numpy(), item["sigma"].numpy(), 1 / ds.transform.scale[0]


def recording_samples(path: Path, w: int, h: int, resize: str) -> Iterator[tuple]:
    """The same for each frame of a simulated recording that has a ground-truth ellipse."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    images, truth = {}, {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            topics = ["/camera/image_raw", "/gaussloc/ground_truth"]
            for _, channel, _, msg in reader.iter_decoded_messages(topics=topics):
                stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
                if channel.topic == "/camera/image_raw":
                    if msg.encoding != "mono8" or msg.step != msg.width:
                        raise SystemExit(f"{path}: image at stamp {stamp}: expected packed mono8, got {msg.encoding}")
                    images[stamp] = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width)
                else:
                    truth[stamp] = (np.array(msg.mean), np.array(msg.covariance).reshape(2, 2))
    except (OSError, McapError) as e:
        raise SystemExit(f"{path}: not a readable MCAP recording ({type(e).__name__}: {e})") from e
    stamps = sorted(set(images) & set(truth))
    if not stamps:
        raise SystemExit(f"{path}: no frame with both /camera/image_raw and /gaussloc/ground_truth")
    for stamp in stamps:
        img = images[stamp]
        t = NetTransform(img.shape[1], img.shape[0], w, h, mode=resize)
        x = network_input(t, content_pixels(t, Image.fromarray(img)))[None, None]
        yield (x, *t.gaussian_to_net(*truth[stamp]), 1 / t.scale[0])


def main(argv=None) -> dict[str, dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = ap.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", type=Path, help="SPEED+-layout data set: its validation split")
    source.add_argument("--recording", type=Path, help="a simulated MCAP recording")
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--count", type=int, default=200, help="validation images (with --data)")
    args = ap.parse_args(argv)

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(str(args.model), opts, providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    w, h = int(meta["gaussloc.input_width"]), int(meta["gaussloc.input_height"])
    name = session.get_inputs()[0].name
    samples = (recording_samples(args.recording, w, h, meta["gaussloc.resize"]) if args.recording
               else dataset_samples(args.data, args.count, w, h, meta["gaussloc.resize"]))
    ious: dict[str, list[float]] = {k: [] for k in VARIANTS}
    errors: dict[str, list[np.ndarray]] = {k: [] for k in VARIANTS}
    for x, mu_true, sigma_true, src_per_net in samples:
        a = torch.from_numpy(session.run(None, {name: x})[0]).double()
        b = torch.from_numpy(session.run(None, {name: x[..., ::-1].copy()})[0][..., ::-1].copy()).double()
        heatmaps = {
            "plain": flat_softmax(a),
            "mirrored only": flat_softmax(b),
            "mean of probabilities": (flat_softmax(a) + flat_softmax(b)) / 2,
            "mean of logits": flat_softmax((a + b) / 2),
        }
        for key, p in heatmaps.items():
            mu, sigma = normalized_to_pixels(*edsnt(p), w, h)
            ious[key].append(raster_iou(mu[0].numpy(), sigma[0].numpy(), mu_true, sigma_true, w, h))
            errors[key].append((mu[0].numpy() - mu_true) * src_per_net)
    summary = {}
    for key in VARIANTS:
        e = np.array(errors[key])
        mean = e.mean(0)
        se = e.std(0, ddof=1) / np.sqrt(len(e)) if len(e) > 1 else np.full(2, np.nan)
        summary[key] = {"images": len(e), "iou": float(np.mean(ious[key])), "centre_error": mean.tolist(), "standard_error": se.tolist()}
        print(f"{key}: mean IoU {np.mean(ious[key]):.3f} over {len(e)} images; mean signed centre error "
              f"({mean[0]:+.2f}, {mean[1]:+.2f}) px, standard error ({se[0]:.2f}, {se[1]:.2f}) px")
    return summary


if __name__ == "__main__":
    main()
