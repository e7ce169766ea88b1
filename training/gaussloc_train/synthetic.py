"""A tiny synthetic SPEED+-layout data set for tests: bright filled 1-sigma
ellipses on noise, with labels in the ``gaussloc labels`` JSON format.

    python -m gaussloc_train.synthetic --out DIR [--size 192x120] [--train 8]
"""

import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image

from .labels import ellipse_mask, ellipse_params


def random_gaussian(rng: np.random.Generator, width: int, height: int):
    """A random label Gaussian well inside a width x height image."""
    a = rng.uniform(0.08, 0.2) * min(width, height)
    b = a * rng.uniform(0.4, 1.0)
    th = rng.uniform(-np.pi / 2, np.pi / 2)
    r = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    sigma = r @ np.diag([a * a, b * b]) @ r.T
    mu = np.array([rng.uniform(0.3, 0.7) * (width - 1), rng.uniform(0.3, 0.7) * (height - 1)])
    return mu, sigma


def label_record(filename: str, mu, sigma) -> dict:
    ell = ellipse_params(mu, sigma)
    return {
        "filename": filename,
        "mean": [float(v) for v in mu],
        "covariance": [[float(v) for v in row] for row in sigma],
        "ellipse": {k: ell[k] for k in ("center", "semi_major", "semi_minor", "angle")},
        "bbox": ell["bbox"],
    }


def make_synthetic_dataset(
    root, width: int = 192, height: int = 120, counts=(8, 4, 4), seed: int = 0
) -> Path:
    """Write ROOT/{images,labels}, the split files and camera.json; returns ROOT."""
    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    f = 2.0 * width
    camera = {
        "Nu": width,
        "Nv": height,
        "cameraMatrix": [[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]],
        "distCoeffs": [0.0, 0.0, 0.0, 0.0, 0.0],
    }
    (root / "camera.json").write_text(json.dumps(camera, indent=1))
    index = 0
    for split, count in zip(("train", "validation", "test"), counts):
        entries, labels = [], []
        for _ in range(count):
            index += 1
            name = f"img{index:06d}.png"
            mu, sigma = random_gaussian(rng, width, height)
            img = rng.normal(40.0, 15.0, size=(height, width))
            img[ellipse_mask(mu, sigma, width, height)] += 150.0
            Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(root / "images" / name)
            entries.append({
                "filename": name,
                "q_vbs2tango_true": [1.0, 0.0, 0.0, 0.0],
                "r_Vo2To_vbs_true": [0.0, 0.0, 10.0],
            })
            labels.append(label_record(name, mu, sigma))
        (root / f"{split}.json").write_text(json.dumps(entries, indent=1))
        (root / "labels" / f"{split}.json").write_text(json.dumps(labels, indent=1))
    return root


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--size", default="192x120", help="image WIDTHxHEIGHT")
    ap.add_argument("--train", type=int, default=8)
    ap.add_argument("--validation", type=int, default=4)
    ap.add_argument("--test", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.lower().split("x"))
    root = make_synthetic_dataset(args.out, w, h, (args.train, args.validation, args.test), args.seed)
    print(root)


if __name__ == "__main__":
    main()
