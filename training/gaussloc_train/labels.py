"""Label heatmaps: the 2-D Gaussian N(mu, Sigma) (network pixels) point-sampled
at the network pixel centres and normalised to sum 1 (paper §III-A).

Same formula as the Rust renderer: G_ij = exp(-1/2 d^T Sigma^-1 d) with
d = (j - mu_x, i - mu_y) for the 0-based column j and row i, then G / sum(G).
Computed in float64.  The exponent is shifted by its minimum before exp(),
which leaves the normalised result unchanged but keeps a Gaussian centred far
outside the image from underflowing to an all-zero map.
"""

import numpy as np


def mahalanobis_sq(mu, sigma, width: int, height: int) -> np.ndarray:
    """d^T Sigma^-1 d at every pixel centre, float64 [height, width]."""
    mu = np.asarray(mu, dtype=np.float64)
    prec = np.linalg.inv(np.asarray(sigma, dtype=np.float64))
    dx = np.arange(width, dtype=np.float64)[None, :] - mu[0]
    dy = np.arange(height, dtype=np.float64)[:, None] - mu[1]
    return prec[0, 0] * dx * dx + 2.0 * prec[0, 1] * dx * dy + prec[1, 1] * dy * dy


def render_heatmap(mu, sigma, width: int, height: int) -> np.ndarray:
    """Normalised heatmap [height, width] (float64) of N(mu, sigma) in pixels."""
    q = mahalanobis_sq(mu, sigma, width, height)
    g = np.exp(-0.5 * (q - q.min()))
    return g / g.sum()


def ellipse_mask(mu, sigma, width: int, height: int) -> np.ndarray:
    """Pixel centres inside the 1-sigma ellipse (d^T Sigma^-1 d <= 1), bool [H, W]."""
    return mahalanobis_sq(mu, sigma, width, height) <= 1.0


def ellipse_params(mu, sigma) -> dict:
    """Ellipse of the 1-sigma contour: centre, semi-axes sqrt(eig Sigma), angle
    (radians in (-pi/2, pi/2], of the major axis from +x towards +y) and the
    axis-aligned bounding box."""
    mu = np.asarray(mu, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)
    evals, evecs = np.linalg.eigh(sigma)  # ascending
    major = evecs[:, 1]
    angle = np.arctan2(major[1], major[0])
    if angle > np.pi / 2:
        angle -= np.pi
    elif angle <= -np.pi / 2:
        angle += np.pi
    hx, hy = np.sqrt(sigma[0, 0]), np.sqrt(sigma[1, 1])
    return {
        "center": [float(mu[0]), float(mu[1])],
        "semi_major": float(np.sqrt(evals[1])),
        "semi_minor": float(np.sqrt(evals[0])),
        "angle": float(angle),
        "bbox": [float(mu[0] - hx), float(mu[1] - hy), float(mu[0] + hx), float(mu[1] + hy)],
    }
