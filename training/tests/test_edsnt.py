import json
from pathlib import Path

import numpy as np
import pytest
import torch

from gaussloc_train.edsnt import edsnt, flat_softmax, normalized_grid, normalized_to_pixels, pixels_to_normalized
from gaussloc_train.labels import render_heatmap

FIXTURES = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "edsnt"


def rotated_cov(sx, sy, deg):
    t = np.deg2rad(deg)
    r = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return r @ np.diag([sx * sx, sy * sy]) @ r.T


def test_grid_is_dsnt():
    assert torch.allclose(normalized_grid(4), torch.tensor([-0.75, -0.25, 0.25, 0.75], dtype=torch.float64))


def test_flat_softmax_sums_to_one_per_channel():
    x = torch.randn(3, 2, 5, 7)
    z = flat_softmax(x)
    assert torch.allclose(z.sum((-2, -1)), torch.ones(3, 2))
    assert torch.allclose(z[1, 0], torch.softmax(x[1, 0].flatten(), 0).reshape(5, 7))


@pytest.mark.parametrize("w,h,mu,cov", [
    (256, 160, (120.3, 77.9), rotated_cov(14.0, 6.0, 25.0)),
    (128, 128, (60.0, 70.5), rotated_cov(3.0, 1.5, -70.0)),
    (96, 64, (47.5, 31.5), rotated_cov(5.0, 5.0, 0.0)),
])
def test_edsnt_recovers_untruncated_gaussian(w, h, mu, cov):
    heat = torch.from_numpy(render_heatmap(mu, cov, w, h))
    mu_n, cov_n = edsnt(heat[None, None])
    mu_px, cov_px = normalized_to_pixels(mu_n, cov_n, w, h)
    np.testing.assert_allclose(mu_px[0].numpy(), mu, rtol=1e-6)
    np.testing.assert_allclose(cov_px[0].numpy(), cov, rtol=1e-6, atol=1e-6 * np.abs(cov).max())


def test_edsnt_shapes_and_batch():
    heat = flat_softmax(torch.randn(4, 1, 32, 64))
    mu, cov = edsnt(heat)
    assert mu.shape == (4, 2) and cov.shape == (4, 2, 2)
    assert torch.allclose(cov, cov.transpose(1, 2))
    assert (torch.linalg.eigvalsh(cov) > 0).all()
    mu3, _ = edsnt(heat[:, 0])
    assert torch.equal(mu, mu3)


def test_edsnt_x_is_width():
    heat = torch.zeros(1, 1, 10, 20, dtype=torch.float64)
    heat[0, 0, 2, 15] = 1.0  # row 2, column 15
    mu_px, cov_px = normalized_to_pixels(*edsnt(heat), 20, 10)
    assert mu_px[0].tolist() == pytest.approx([15.0, 2.0])
    assert cov_px.abs().max() < 1e-12


def test_pixel_conversion_round_trip():
    g = torch.Generator().manual_seed(0)
    mu = torch.rand(5, 2, generator=g, dtype=torch.float64) * 2 - 1
    a = torch.randn(5, 2, 2, generator=g, dtype=torch.float64)
    cov = a @ a.transpose(1, 2)
    mu_px, cov_px = normalized_to_pixels(mu, cov, 256, 160)
    mu2, cov2 = pixels_to_normalized(mu_px, cov_px, 256, 160)
    assert torch.allclose(mu2, mu) and torch.allclose(cov2, cov)
    # dsntnn: normalized_to_pixel_coordinates(c, size) = 0.5 ((c + 1) size - 1)
    assert torch.allclose(mu_px[:, 0], 0.5 * ((mu[:, 0] + 1) * 256 - 1))
    assert torch.allclose(cov_px[:, 0, 1], cov[:, 0, 1] * 128 * 80)


def test_shared_fixtures_reproduce():
    expected = json.loads((FIXTURES / "expected.json").read_text())
    assert {e["kind"] for e in expected} == {"probabilities", "logits"}
    total = sum(p.stat().st_size for p in FIXTURES.iterdir())
    assert total < 1_000_000
    for e in expected:
        arr = np.load(FIXTURES / e["file"])
        assert arr.dtype == np.float32 and arr.shape == (e["height"], e["width"])
        x = torch.from_numpy(arr.astype(np.float64))
        z = flat_softmax(x) if e["kind"] == "logits" else x
        mu, cov = edsnt(z)
        np.testing.assert_allclose(mu[0].numpy(), e["mean"], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(cov[0].numpy(), e["covariance"], rtol=1e-12, atol=1e-14)
        if "rendered_from" in e:
            r = e["rendered_from"]
            heat = render_heatmap(r["mean_px"], r["covariance_px"], e["width"], e["height"])
            np.testing.assert_allclose(heat.astype(np.float32), arr, rtol=1e-6, atol=1e-12)
