"""Flat softmax and E-DSNT (paper §III-C, Eqs. (mu), (Sigma_xx), (Sigma_yy), (Sigma_xy)).

Coordinates are the DSNT normalised ones (Nibali et al. 2018; dsntnn
``normalized_linspace``): for an H x W heatmap, column j and row i (1-based)
sit at

    X_j = (2j - (W + 1)) / W,    Y_i = (2i - (H + 1)) / H,

so -1 and +1 are the outer edges of the image, not pixel centres.  Points are
(x, y) with x along the width.  The moments are computed in float64.
"""

import torch


def flat_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over all H*W positions of each channel of a [..., H, W] tensor."""
    shape = logits.shape
    flat = logits.reshape(*shape[:-2], shape[-2] * shape[-1])
    return torch.softmax(flat, dim=-1).reshape(shape)


def normalized_grid(size: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """DSNT coordinates (2k - (n + 1)) / n for k = 1..n."""
    k = torch.arange(1, size + 1, dtype=dtype, device=device)
    return (2.0 * k - (size + 1)) / size


def _as_bhw(heatmap: torch.Tensor) -> torch.Tensor:
    if heatmap.dim() == 4:
        if heatmap.shape[1] != 1:
            raise ValueError(f"expected one channel, got shape {tuple(heatmap.shape)}")
        return heatmap[:, 0]
    if heatmap.dim() == 3:
        return heatmap
    if heatmap.dim() == 2:
        return heatmap[None]
    raise ValueError(f"expected [B,1,H,W], [B,H,W] or [H,W], got {tuple(heatmap.shape)}")


def edsnt(heatmap: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean [B, 2] and covariance [B, 2, 2] (float64, normalised coordinates) of a
    normalised heatmap [B, 1, H, W] (or [B, H, W], or [H, W] giving B = 1).

    mu = <Z, X>_F, <Z, Y>_F  and  Sigma = E[(p - mu)(p - mu)^T], computed with
    centred coordinates (two-pass) for accuracy.
    """
    z = _as_bhw(heatmap).to(torch.float64)
    _, h, w = z.shape
    xs = normalized_grid(w, device=z.device)  # [W]
    ys = normalized_grid(h, device=z.device)  # [H]
    px = z.sum(dim=1)  # marginal over rows, [B, W]
    py = z.sum(dim=2)  # marginal over columns, [B, H]
    mu_x = (px * xs).sum(-1)
    mu_y = (py * ys).sum(-1)
    dx = xs[None, :] - mu_x[:, None]  # [B, W]
    dy = ys[None, :] - mu_y[:, None]  # [B, H]
    s_xx = (px * dx * dx).sum(-1)
    s_yy = (py * dy * dy).sum(-1)
    s_xy = torch.einsum("bhw,bh,bw->b", z, dy, dx)
    mu = torch.stack([mu_x, mu_y], dim=-1)
    sigma = torch.stack(
        [torch.stack([s_xx, s_xy], -1), torch.stack([s_xy, s_yy], -1)], dim=-2
    )
    return mu, sigma


def _scale(width: int, height: int, like: torch.Tensor) -> torch.Tensor:
    return torch.tensor([width / 2.0, height / 2.0], dtype=like.dtype, device=like.device)


def normalized_to_pixels(mu, sigma, width: int, height: int):
    """DSNT normalised -> pixel coordinates with the origin at the centre of the
    top-left pixel: x_px = ((mu_x + 1) W - 1) / 2, Sigma_px = D Sigma D with
    D = diag(W/2, H/2)."""
    d = _scale(width, height, mu)
    mu_px = (mu + 1.0) * d - 0.5
    sigma_px = sigma * d[..., :, None] * d[..., None, :]
    return mu_px, sigma_px


def pixels_to_normalized(mu_px, sigma_px, width: int, height: int):
    """Inverse of :func:`normalized_to_pixels`: mu = (2 x_px + 1) / W - 1."""
    d = _scale(width, height, mu_px)
    mu = (mu_px + 0.5) / d - 1.0
    sigma = sigma_px / (d[..., :, None] * d[..., None, :])
    return mu, sigma
