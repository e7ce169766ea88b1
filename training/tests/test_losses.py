import math

import pytest
import torch

from gaussloc_train.labels import render_heatmap
from gaussloc_train.losses import GaussLoss, js, kl, pixel_loss_scale, wasserstein2_sq


def sqrtm_spd(a):
    evals, evecs = torch.linalg.eigh(a)
    return evecs @ torch.diag_embed(evals.clamp(min=0).sqrt()) @ evecs.transpose(-1, -2)


def w2_eigen(mu1, s1, mu2, s2):
    """||mu1 - mu2||^2 + tr(S1 + S2 - 2 (S2^1/2 S1 S2^1/2)^1/2) (paper's L_W)."""
    r = sqrtm_spd(s2)
    cross = sqrtm_spd(r @ s1 @ r)
    tr = lambda m: m.diagonal(dim1=-2, dim2=-1).sum(-1)
    return ((mu1 - mu2) ** 2).sum(-1) + tr(s1 + s2 - 2 * cross)


def random_spd(n, g):
    a = torch.randn(n, 2, 2, generator=g, dtype=torch.float64)
    return a @ a.transpose(1, 2) + 0.05 * torch.eye(2, dtype=torch.float64)


def test_w2_matches_eigen_route_and_is_nonnegative():
    g = torch.Generator().manual_seed(0)
    mu1, mu2 = torch.randn(64, 2, generator=g, dtype=torch.float64), torch.randn(64, 2, generator=g, dtype=torch.float64)
    s1, s2 = random_spd(64, g), random_spd(64, g)
    w = wasserstein2_sq(mu1, s1, mu2, s2)
    torch.testing.assert_close(w, w2_eigen(mu1, s1, mu2, s2), rtol=1e-9, atol=1e-10)
    assert (w >= 0).all()
    assert wasserstein2_sq(mu1, s1, mu1, s1).abs().max() < 1e-9


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_w2_is_exact_for_small_targets(dtype):
    # A target 1.5-3 px across at L = 128 px (256x160): covariances of ~1e-4 units^2, whose
    # determinants multiply to ~1e-16. W2 must stay exact there, with a gradient that pulls.
    scale = pixel_loss_scale(256, 160)
    s_true = torch.tensor([[[3.0**2, 0.5], [0.5, 1.5**2]]], dtype=torch.float64) / scale**2
    s_pred = torch.tensor([[[2.5**2, 0.0], [0.0, 1.8**2]]], dtype=torch.float64) / scale**2
    mu_true = torch.zeros(1, 2, dtype=torch.float64)
    for offset_px in [0.5, 2.0]:
        mu_pred = torch.tensor([[offset_px, 0.0]], dtype=torch.float64) / scale
        want = w2_eigen(mu_pred, s_pred, mu_true, s_true)
        mu = mu_pred.to(dtype).requires_grad_()
        got = wasserstein2_sq(mu, s_pred.to(dtype), mu_true.to(dtype), s_true.to(dtype))
        torch.testing.assert_close(got.double(), want, rtol=1e-3 if dtype == torch.float32 else 1e-9, atol=0.0)
        got.sum().backward()
        # d W2 / d mu_x = 2 (mu_x - mu_true_x): the loss pulls the centre back.
        torch.testing.assert_close(mu.grad[0, 0].double(), 2 * mu_pred[0, 0], rtol=1e-3, atol=0.0)


def test_w2_commuting_closed_form():
    # Diagonal covariances: W2^2 = |dmu|^2 + sum (sigma1_k - sigma2_k)^2.
    s1 = torch.diag(torch.tensor([4.0, 1.0], dtype=torch.float64))[None]
    s2 = torch.diag(torch.tensor([9.0, 0.25], dtype=torch.float64))[None]
    mu1 = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    mu2 = torch.tensor([[3.0, 4.0]], dtype=torch.float64)
    assert wasserstein2_sq(mu1, s1, mu2, s2).item() == pytest.approx(25 + 1 + 0.25)


@pytest.mark.parametrize("case", ["equal", "singular1", "both_singular", "near_singular"])
def test_w2_gradients_finite(case):
    base = torch.tensor([[[2.0, 0.7], [0.7, 1.0]]], dtype=torch.float64)
    thin = torch.tensor([[[1.0, 1.0], [1.0, 1.0]]], dtype=torch.float64)  # det = 0
    s1, s2 = {
        "equal": (base, base),
        "singular1": (thin, base),
        "both_singular": (thin, thin),
        "near_singular": (thin + 1e-9 * torch.eye(2, dtype=torch.float64), base),
    }[case]
    s1, s2 = s1.clone().requires_grad_(), s2.clone().requires_grad_()
    mu1 = torch.zeros(1, 2, dtype=torch.float64, requires_grad=True)
    mu2 = torch.zeros(1, 2, dtype=torch.float64)
    wasserstein2_sq(mu1, s1, mu2, s2).sum().backward()
    for t in (mu1, s1, s2):
        assert torch.isfinite(t.grad).all()


def test_kl_and_js_hand_cases():
    p = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    q = torch.tensor([[0.25, 0.75]], dtype=torch.float64)
    assert kl(p, q).item() == pytest.approx(0.5 * math.log(2) + 0.5 * math.log(2 / 3))
    assert kl(p, p).item() == pytest.approx(0.0, abs=1e-15)
    a = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    b = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    assert js(a, b).item() == pytest.approx(math.log(2))  # disjoint supports
    m = 0.5 * (p + q)
    expected = 0.5 * (p * (p / m).log()).sum() + 0.5 * (q * (q / m).log()).sum()
    assert js(p, q).item() == pytest.approx(expected.item())
    assert js(p, q).item() == pytest.approx(js(q, p).item())


def _batch(w=64, h=48):
    mu = torch.tensor([[30.0, 20.0], [20.0, 25.0]], dtype=torch.float64)
    cov = torch.tensor([[[30.0, 5.0], [5.0, 15.0]], [[10.0, -3.0], [-3.0, 12.0]]], dtype=torch.float64)
    heat = torch.stack([torch.from_numpy(render_heatmap(m.numpy(), c.numpy(), w, h)) for m, c in zip(mu, cov)])
    return heat[:, None].float(), mu, cov


def test_gauss_loss_modes_and_minimum():
    heat, mu, cov = _batch()
    logits = heat.double().log().float()  # flat_softmax(logits) == heat
    for mode in ("w+js", "w", "js"):
        loss, parts = GaussLoss(mode=mode)(logits, heat, mu, cov)
        assert loss.item() < 1e-6 and parts["w"] < 1e-6 and parts["js"] < 1e-6
    noisy = (logits + torch.randn(logits.shape, generator=torch.Generator().manual_seed(0))).requires_grad_()
    crit = GaussLoss(lambda_js=2.0)
    loss, parts = crit(noisy, heat, mu, cov)
    assert loss.item() == pytest.approx(parts["w"] + 2.0 * parts["js"], rel=1e-6)
    loss.backward()
    assert torch.isfinite(noisy.grad).all()
    assert GaussLoss(mode="w")(noisy, heat, mu, cov)[0].item() == pytest.approx(parts["w"], rel=1e-6)


def test_w_loss_units_are_isotropic_pixels():
    heat, mu, cov = _batch()
    logits = heat.double().log().float()
    shift = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)  # 1 px in x, 1 px in y
    _, parts = GaussLoss(mode="w")(logits, heat, mu + shift, cov)
    # Both samples are 1 px off -> L_W = 1 / L^2 with L = max(W, H) / 2.
    assert parts["w"] == pytest.approx(1.0 / pixel_loss_scale(64, 48) ** 2, rel=1e-6)


def test_moments_target_uses_truncated_label():
    w, h = 64, 48
    mu = torch.tensor([[2.0, 24.0]], dtype=torch.float64)  # truncated at the left border
    cov = torch.tensor([[[80.0, 0.0], [0.0, 20.0]]], dtype=torch.float64)
    heat = torch.from_numpy(render_heatmap(mu[0].numpy(), cov[0].numpy(), w, h))[None, None].float()
    logits = heat.double().log().float()
    assert GaussLoss(mode="w", w_target="moments")(logits, heat, mu, cov)[1]["w"] < 1e-8
    assert GaussLoss(mode="w", w_target="analytic")(logits, heat, mu, cov)[1]["w"] > 1e-3
