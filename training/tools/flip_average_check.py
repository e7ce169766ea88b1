"""Which average the pipeline's flip averaging (`flip_average`) should take: logits or
probabilities. Runs an exported model through onnxruntime on the first N validation images, on
each image and on its mirror image (output mirrored back), and prints the mean IoU at the
network grid (plain E-DSNT, as the training loop's validation metric) of the plain output, of
the mean of the two softmaxes, and of the softmax of the mean of the two logits.

    .venv/bin/python training/tools/flip_average_check.py --data data/sim6k \
        --model models/gaussloc.onnx --count 200

(docs/ACCURACY.md, "Test-time flip averaging".) The network's input is the data set's
validation transform (`GaussDataset`, no augmentation).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gaussloc_train.data import GaussDataset  # noqa: E402
from gaussloc_train.edsnt import edsnt, flat_softmax, normalized_to_pixels  # noqa: E402
from gaussloc_train.train import raster_iou  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--count", type=int, default=200)
    args = ap.parse_args(argv)

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(str(args.model), opts, providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    w, h = int(meta["gaussloc.input_width"]), int(meta["gaussloc.input_height"])
    name = session.get_inputs()[0].name
    ds = GaussDataset(args.data, "validation", (w, h), resize=meta["gaussloc.resize"],
                      max_items=args.count)
    ious: dict[str, list[float]] = {"plain": [], "mean of probabilities": [], "mean of logits": []}
    for i in range(len(ds)):
        item = ds[i]
        x = item["image"][None].numpy()
        a = torch.from_numpy(session.run(None, {name: x})[0]).double()
        b = torch.from_numpy(session.run(None, {name: x[..., ::-1].copy()})[0][..., ::-1].copy()).double()
        heatmaps = {
            "plain": flat_softmax(a),
            "mean of probabilities": (flat_softmax(a) + flat_softmax(b)) / 2,
            "mean of logits": flat_softmax((a + b) / 2),
        }
        for key, p in heatmaps.items():
            mu, sigma = normalized_to_pixels(*edsnt(p), w, h)
            ious[key].append(raster_iou(mu[0].numpy(), sigma[0].numpy(), item["mu"].numpy(),
                                        item["sigma"].numpy(), w, h))
    for key, v in ious.items():
        print(f"{key}: mean IoU {np.mean(v):.3f} over {len(v)} images")


if __name__ == "__main__":
    main()
