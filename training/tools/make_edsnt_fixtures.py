"""Write the E-DSNT fixtures shared with the Rust tests.

    python training/tools/make_edsnt_fixtures.py [--out tests/fixtures/edsnt]

Each fixture is a float32 .npy array [H, W]; expected.json lists, per file,
{"file", "kind", "width", "height", "mean", "covariance"} in DSNT normalised
coordinates (plus "mean_px" / "covariance_px" in pixels, origin at the centre
of the top-left pixel), computed by the torch E-DSNT in float64 from the
float32 array as stored (not renormalised: its sum is 1 to float32
rounding).  kind "probabilities": the array is a normalised
heatmap; kind "logits": apply the flat softmax (in float64) first.  Fixtures
rendered by labels.render_heatmap also give "rendered_from" (the pixel
Gaussian), to cross-check the Rust label renderer.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from gaussloc_train.edsnt import edsnt, flat_softmax, normalized_to_pixels
from gaussloc_train.labels import render_heatmap

REPO = Path(__file__).resolve().parents[2]


def rotated_cov(sx: float, sy: float, angle_deg: float) -> np.ndarray:
    t = np.deg2rad(angle_deg)
    r = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return r @ np.diag([sx * sx, sy * sy]) @ r.T


def fixtures():
    """(name, kind, array float32 [H, W], rendered_from or None)."""
    rng = np.random.default_rng(20231001)
    mu, cov = np.array([141.3, 72.6]), rotated_cov(21.0, 9.5, 33.0)
    yield "gauss_aniso_256x160.npy", "probabilities", render_heatmap(mu, cov, 256, 160), (mu, cov)
    mu, cov = np.array([118.0, 12.5]), rotated_cov(30.0, 14.0, -20.0)
    yield "gauss_truncated_128x80.npy", "probabilities", render_heatmap(mu, cov, 128, 80), (mu, cov)
    field = rng.uniform(0.0, 1.0, size=(24, 40)) ** 3
    yield "random_positive_40x24.npy", "probabilities", field / field.sum(), None
    logits = rng.normal(0.0, 2.0, size=(40, 64))
    logits[10:20, 30:50] += 4.0
    yield "logits_64x40.npy", "logits", logits, None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO / "tests" / "fixtures" / "edsnt"))
    out = Path(ap.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)
    expected = []
    for name, kind, array, rendered_from in fixtures():
        array = array.astype(np.float32)
        np.save(out / name, array)
        x = torch.from_numpy(array.astype(np.float64))
        z = flat_softmax(x) if kind == "logits" else x
        h, w = array.shape
        mu, cov = edsnt(z)
        mu_px, cov_px = normalized_to_pixels(mu, cov, w, h)
        entry = {
            "file": name,
            "kind": kind,
            "width": w,
            "height": h,
            "mean": mu[0].tolist(),
            "covariance": cov[0].tolist(),
            "mean_px": mu_px[0].tolist(),
            "covariance_px": cov_px[0].tolist(),
        }
        if rendered_from is not None:
            entry["rendered_from"] = {"mean_px": rendered_from[0].tolist(),
                                      "covariance_px": rendered_from[1].tolist()}
        expected.append(entry)
    (out / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    print(f"wrote {len(expected)} fixtures to {out}")


if __name__ == "__main__":
    main()
