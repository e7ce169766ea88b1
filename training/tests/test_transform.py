import numpy as np
import pytest
from PIL import Image

from gaussloc_train.labels import render_heatmap
from gaussloc_train.transform import NetTransform, round_half_away

CASES = [
    (1920, 1200, 256, 160, "letterbox"),
    (1920, 1200, 256, 256, "letterbox"),
    (1920, 1200, 512, 320, "stretch"),
    (1000, 700, 96, 64, "letterbox"),
    (640, 480, 256, 160, "stretch"),
    (321, 1003, 128, 64, "letterbox"),
]


def test_round_half_away_matches_rust():
    assert [round_half_away(v) for v in (0.5, 1.5, 2.5, 2.49)] == [1, 2, 3, 2]


def test_letterbox_geometry():
    t = NetTransform(1920, 1200, 256, 256, "letterbox")
    assert t.content_size == (256, 160) and t.offset == (0, 48)
    assert t.scale == (256 / 1920, 160 / 1200)
    t = NetTransform(1920, 1200, 256, 160, "stretch")
    assert t.offset == (0, 0) and t.content_size == (256, 160)


@pytest.mark.parametrize("case", CASES)
def test_gaussian_round_trip_and_pixel_centres(case):
    t = NetTransform(*case)
    rng = np.random.default_rng(1)
    a = rng.normal(size=(2, 2))
    mu, cov = rng.uniform(0, 300, size=2), a @ a.T + np.eye(2)
    mu_n, cov_n = t.gaussian_to_net(mu, cov)
    mu2, cov2 = t.gaussian_to_source(mu_n, cov_n)
    np.testing.assert_allclose(mu2, mu, rtol=1e-12)
    np.testing.assert_allclose(cov2, cov, rtol=1e-12)
    # The outer edges of the source image map to the outer edges of the content box.
    sw, sh = t.src_w, t.src_h
    cw, ch = t.content_size
    ox, oy = t.offset
    lo, _ = t.gaussian_to_net([-0.5, -0.5], np.eye(2))
    hi, _ = t.gaussian_to_net([sw - 0.5, sh - 0.5], np.eye(2))
    np.testing.assert_allclose(lo, [ox - 0.5, oy - 0.5], atol=1e-12)
    np.testing.assert_allclose(hi, [ox + cw - 0.5, oy + ch - 0.5], atol=1e-12)


@pytest.mark.parametrize("case", [(960, 600, 256, 256, "letterbox"), (640, 480, 256, 160, "stretch")])
def test_image_and_gaussian_transform_agree(case):
    """Moments of the resized image of a Gaussian blob = transformed Gaussian."""
    t = NetTransform(*case)
    mu = np.array([0.55 * t.src_w, 0.4 * t.src_h])
    cov = np.array([[60.0**2, 900.0], [900.0, 35.0**2]])
    blob = render_heatmap(mu, cov, t.src_w, t.src_h)
    img = Image.fromarray((blob / blob.max()).astype(np.float32), mode="F")
    out = np.asarray(t.apply_to_image(img), dtype=np.float64)
    assert out.shape == (t.net_h, t.net_w)
    ox, oy = t.offset
    cw, ch = t.content_size
    pad = np.ones_like(out, dtype=bool)
    pad[oy : oy + ch, ox : ox + cw] = False
    assert (out[pad] == 0).all()
    p = out / out.sum()
    ys, xs = np.mgrid[0 : t.net_h, 0 : t.net_w]
    m = np.array([(p * xs).sum(), (p * ys).sum()])
    dx, dy = xs - m[0], ys - m[1]
    c = np.array([[(p * dx * dx).sum(), (p * dx * dy).sum()], [(p * dx * dy).sum(), (p * dy * dy).sum()]])
    mu_n, cov_n = t.gaussian_to_net(mu, cov)
    np.testing.assert_allclose(m, mu_n, atol=0.02)
    # Bilinear (antialiased) resampling adds about 1/6 px^2 of blur variance.
    np.testing.assert_allclose(c, cov_n, rtol=0.02, atol=0.3)
