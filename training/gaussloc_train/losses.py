"""Loss L = L_W + lambda * L_JS (paper §III-D).

L_W is the squared 2-Wasserstein distance between the Gaussian extracted from
the predicted heatmap by E-DSNT and the label Gaussian.

Units of L_W.  DSNT normalised units are anisotropic when W != H (one unit is
W/2 pixels along x but H/2 along y), so W2 computed there would weigh x and y
errors differently.  We compute W2 in *network pixels divided by one constant*
L = max(W, H) / 2: the metric is isotropic (a Euclidean distance in the image,
as W2 is meant to be), and for a square input it coincides with the DSNT
normalised units, so the magnitude of L_W relative to L_JS (and hence
lambda = 1, the paper's value) does not depend on the input resolution.

L_JS is the Jensen-Shannon divergence between the predicted heatmap and the
rendered label heatmap, as in dsntnn ``js_reg_losses``: KL with natural log
and 1e-24 inside the logs.
"""

import torch

from .edsnt import edsnt, flat_softmax, normalized_to_pixels

LOSS_MODES = ("w+js", "w", "js")
W_TARGETS = ("analytic", "moments")


def _sqrt(x: torch.Tensor, eps: float) -> torch.Tensor:
    return torch.sqrt(torch.clamp(x, min=eps))


def wasserstein2_sq(mu1, s1, mu2, s2, eps: float = 1e-12) -> torch.Tensor:
    """Squared W2 between 2-D Gaussians, [B] for mu [B, 2], Sigma [B, 2, 2].

    Uses tr((S2^1/2 S1 S2^1/2)^1/2) = sqrt(tr(S1 S2) + 2 sqrt(det S1) sqrt(det S2))
    (mmrotate ``gwd_loss``), so no matrix square root is needed.  Each sqrt
    argument (a determinant, in units^4, or tr(S1 S2) + ..., also units^4) is
    clamped at ``eps`` to keep gradients finite for singular covariances.  The
    determinants are clamped one by one: clamping their product (units^8) at
    ``eps`` would have cut off every target smaller than a few pixels at
    L = max(W, H)/2 (det S1 det S2 < 1e-12 already at a std of 3 px), where the
    clamp made W2 negative and the final clamp then zeroed value and gradient.
    """
    d_mu = ((mu1 - mu2) ** 2).sum(-1)
    tr1 = s1.diagonal(dim1=-2, dim2=-1).sum(-1)
    tr2 = s2.diagonal(dim1=-2, dim2=-1).sum(-1)
    tr12 = (s1 * s2.transpose(-1, -2)).sum((-2, -1))  # tr(S1 S2)
    root_dets = _sqrt(torch.linalg.det(s1), eps) * _sqrt(torch.linalg.det(s2), eps)
    cross = _sqrt(tr12 + 2.0 * root_dets, eps)
    return torch.clamp(d_mu + tr1 + tr2 - 2.0 * cross, min=0.0)


def kl(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """KL(p || q) summed over the last two (spatial) dimensions."""
    return (p * (torch.log(p + 1e-24) - torch.log(q + 1e-24))).sum((-2, -1))


def js(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Jensen-Shannon divergence, 1/2 KL(p || m) + 1/2 KL(q || m), m = (p + q)/2."""
    m = 0.5 * (p + q)
    return 0.5 * kl(p, m) + 0.5 * kl(q, m)


def pixel_loss_scale(width: int, height: int) -> float:
    """L in pixels: L_W is W2^2 of (mu, Sigma) in units of L = max(W, H)/2 px."""
    return max(width, height) / 2.0


class GaussLoss(torch.nn.Module):
    """L = L_W + lambda L_JS, or either term alone (``mode``).

    ``w_target`` selects the label Gaussian of L_W: ``analytic`` uses the label
    (mu, Sigma) itself; ``moments`` uses the E-DSNT moments of the rendered
    label heatmap, which differ from the analytic ones when the Gaussian is
    truncated by the image border (see reference notes §1.2).
    """

    def __init__(self, lambda_js: float = 1.0, mode: str = "w+js", w_target: str = "analytic"):
        super().__init__()
        if mode not in LOSS_MODES:
            raise ValueError(f"loss mode must be one of {LOSS_MODES}, got {mode!r}")
        if w_target not in W_TARGETS:
            raise ValueError(f"w_target must be one of {W_TARGETS}, got {w_target!r}")
        self.lambda_js = lambda_js
        self.mode = mode
        self.w_target = w_target

    def forward(self, logits, target_heatmap, mu_px, sigma_px):
        """logits, target_heatmap: [B, 1, H, W]; mu_px [B, 2], sigma_px [B, 2, 2]
        are the label Gaussian in network pixels.  Returns (loss, parts) with
        parts = {"w": ..., "js": ...} (detached batch means)."""
        h, w = logits.shape[-2:]
        heat = flat_softmax(logits.float())
        scale = pixel_loss_scale(w, h)

        mu_pd, s_pd = normalized_to_pixels(*edsnt(heat), w, h)
        if self.w_target == "moments":
            mu_gt, s_gt = normalized_to_pixels(*edsnt(target_heatmap), w, h)
        else:
            mu_gt, s_gt = mu_px.to(torch.float64), sigma_px.to(torch.float64)
        loss_w = wasserstein2_sq(mu_pd / scale, s_pd / scale**2, mu_gt / scale, s_gt / scale**2).mean()
        loss_js = js(heat, target_heatmap.to(heat.dtype)).mean()

        if self.mode == "w":
            loss = loss_w
        elif self.mode == "js":
            loss = loss_js
        else:
            loss = loss_w + self.lambda_js * loss_js
        parts = {"w": float(loss_w.detach()), "js": float(loss_js.detach())}
        return loss.float(), parts
