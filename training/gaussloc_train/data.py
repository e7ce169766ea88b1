"""SPEED+-layout data set with Gaussian labels from ``gaussloc labels``.

Layout::

    ROOT/images/<filename>
    ROOT/{train,validation,test}.json   [{"filename", "q_vbs2tango_true", "r_Vo2To_vbs_true"}]
    ROOT/camera.json                    {"Nu", "Nv", "cameraMatrix", "distCoeffs"}
    ROOT/labels/<split>.json            [{"filename", "mean", "covariance", "ellipse", "bbox"}]

Labels are in source-image pixels (origin at the centre of the top-left pixel).
A sample is produced as: load (grayscale) -> resize to the letterbox/stretch
content box -> augment in content pixels (affine A, b applied to the image and
exactly to the label: mu' = A mu + b, Sigma' = A Sigma A^T) -> paste into the
network canvas -> normalise -> render the label heatmap from the transformed
(mu, Sigma).  Each sample draws from its own generator seeded with
``seed + epoch * len(dataset) + index`` so runs are reproducible.
"""

import json
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from .augment import AugmentConfig, augment
from .labels import render_heatmap
from .transform import NetTransform

SPLITS = ("train", "validation", "test")

# Input normalisation, exported as ONNX metadata: x = (p * PIXEL_SCALE - MEAN) / STD.
PIXEL_SCALE = 1.0 / 255.0
GRAY_MEAN = (0.5,)
GRAY_STD = (0.25,)


def content_pixels(t: NetTransform, img: Image.Image) -> np.ndarray:
    """A grayscale source image resized to the transform's content box, in [0, 1] (float32)."""
    return np.asarray(t.resize_content(img), dtype=np.float32) * np.float32(PIXEL_SCALE)


def network_input(t: NetTransform, content: np.ndarray) -> np.ndarray:
    """Content pixels pasted into the network canvas and normalised: the network's input [H, W]."""
    return ((t.paste(content) - GRAY_MEAN[0]) / GRAY_STD[0]).astype(np.float32)


def read_camera(root: Path) -> dict:
    with open(Path(root) / "camera.json") as f:
        return json.load(f)


def read_split(root: Path, split: str) -> list[dict]:
    """Label records of a split, in the order of ROOT/<split>.json; images
    without a label (e.g. target out of view) are dropped."""
    root = Path(root)
    with open(root / f"{split}.json") as f:
        entries = json.load(f)
    with open(root / "labels" / f"{split}.json") as f:
        labels = {rec["filename"]: rec for rec in json.load(f)}
    return [labels[e["filename"]] for e in entries if e["filename"] in labels]


class GaussDataset(torch.utils.data.Dataset):
    def __init__(
        self,
        root,
        split: str,
        net_size: tuple[int, int],
        resize: str = "letterbox",
        augment_cfg: AugmentConfig | None = None,
        seed: int = 0,
        max_items: int | None = None,
        heatmaps_dir=None,
    ):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}")
        self.root = Path(root)
        self.records = read_split(self.root, split)
        if max_items is not None:
            self.records = self.records[:max_items]
        if not self.records:
            raise ValueError(f"no labelled images in {self.root} split {split!r}")
        cam = read_camera(self.root)
        self.transform = NetTransform(int(cam["Nu"]), int(cam["Nv"]), *net_size, mode=resize)
        self.augment_cfg = augment_cfg
        self.heatmaps_dir = Path(heatmaps_dir) if heatmaps_dir else None
        if self.heatmaps_dir and augment_cfg is not None and augment_cfg.moves_geometry():
            raise ValueError("precomputed heatmaps cannot follow geometric augmentation")
        self.seed = seed
        self.epoch = 0  # set by the training loop before each epoch

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index: int) -> dict:
        rec = self.records[index]
        t = self.transform
        img = Image.open(self.root / "images" / rec["filename"]).convert("L")
        content = content_pixels(t, img)

        a, b = t.content_affine()
        mu = a @ np.asarray(rec["mean"], dtype=np.float64) + b
        sigma = a @ np.asarray(rec["covariance"], dtype=np.float64) @ a.T
        if self.augment_cfg is not None:
            rng = np.random.default_rng(self.seed + self.epoch * len(self) + index)
            content, mu, sigma = augment(content, mu, sigma, rng, self.augment_cfg)
        mu = mu + np.array(t.offset, dtype=np.float64)

        x = network_input(t, content)
        if self.heatmaps_dir is not None:
            heat = np.load(self.heatmaps_dir / (Path(rec["filename"]).stem + ".npy"))
            if heat.shape != (t.net_h, t.net_w):
                raise ValueError(f"heatmap {heat.shape} != network size {(t.net_h, t.net_w)}")
        else:
            heat = render_heatmap(mu, sigma, t.net_w, t.net_h)
        return {
            "image": torch.from_numpy(x)[None],
            "heatmap": torch.from_numpy(heat.astype(np.float32))[None],
            "mu": torch.from_numpy(mu),
            "sigma": torch.from_numpy(sigma),
            "index": index,
        }
