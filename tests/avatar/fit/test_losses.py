"""Losses and the skinning field on hand-checkable inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from avatar.fit.losses import (as_isometric_as_possible, cov6, knn, mask_l1, psnr, rgb_l1, skinning_mse,
                           ssim)
from avatar.model.skinning import SkinningField, hierarchical_softmax, surface_samples


def test_simple_losses():
    a = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]])
    assert rgb_l1(a, torch.ones_like(a)) == 0.5
    assert mask_l1(torch.tensor([[0.25, 1.0]]), torch.tensor([[False, True]])) == 0.125
    one_hot = torch.eye(24)[:2]
    assert skinning_mse(one_hot, one_hot) == 0
    assert math.isclose(float(skinning_mse(one_hot, torch.full((2, 24), 1 / 24))),
                        (23 / 24) ** 2 + 23 / 24 ** 2, rel_tol=1e-6)
    img = torch.rand(20, 20, 3, generator=torch.Generator().manual_seed(0))
    assert math.isclose(float(ssim(img, img)), 1.0, rel_tol=1e-6)
    assert ssim(img, torch.rand(20, 20, 3, generator=torch.Generator().manual_seed(1))) < 0.3
    assert math.isclose(psnr(img, img + 0.1), 20.0, rel_tol=1e-5)


def test_aiap_is_zero_for_rigid_motion_and_measures_stretch():
    x = torch.randn(200, 3, generator=torch.Generator().manual_seed(1))
    nn = knn(x, 5)
    assert nn.shape == (200, 5) and (nn != torch.arange(200)[:, None]).all()
    R = torch.linalg.qr(torch.randn(3, 3))[0]
    assert as_isometric_as_possible(x, x @ R.T + 2.0, nn) < 1e-6
    d = (x[:, None] - x[nn]).norm(dim=-1).mean()
    torch.testing.assert_close(as_isometric_as_possible(x, 2 * x, nn), d)
    cov = torch.diag_embed(torch.rand(200, 3) + 0.1)
    assert torch.equal(cov6(cov)[:, [0, 3, 5]], torch.diagonal(cov, dim1=-2, dim2=-1))


def test_hierarchical_softmax():
    logits = torch.randn(1000, 25, generator=torch.Generator().manual_seed(2)) * 3
    w = hierarchical_softmax(logits)
    assert (w > 0).all()
    torch.testing.assert_close(w.sum(-1), torch.ones(1000))
    # all mass kept by the pelvis when nothing passes it on
    assert hierarchical_softmax(torch.full((1, 25), -30.0))[0, 0] > 0.999
    # passed on at the pelvis, to the left hip, and kept there
    x = torch.full((1, 25), -30.0)
    x[0, 0] = 30.0  # pelvis passes its mass on
    x[0, 1] = 10.0  # ... mostly to the left hip (softmax over 1, 2, 3)
    assert hierarchical_softmax(x)[0, 1] > 0.999


def test_skinning_field_learns_body_weights():
    from avatar.body.model import BodyModel

    body = BodyModel.default()
    v = body.arrays["v_template"].astype(np.float64)
    points, target = surface_samples(v, body.arrays["faces"], body.arrays["weights"], 2000,
                                     np.random.default_rng(0))
    torch.testing.assert_close(target.sum(-1), torch.ones(2000), atol=1e-5, rtol=0)
    field = SkinningField(v.min(0) - 0.1, v.max(0) + 0.1)
    opt = torch.optim.Adam(field.parameters(), lr=1e-3)
    first = None
    for _ in range(150):
        loss = skinning_mse(field(points), target)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first


def test_hash_grid_encoding_is_smooth_and_trainable():
    from avatar.model.avatar import HashGridEncoding

    torch.manual_seed(0)
    enc = HashGridEncoding(levels=4, features=2, log2_table=10)
    with torch.no_grad():
        enc.tables.normal_()
    x = torch.rand(100, 3) * 1.8 - 0.9
    y = enc(x)
    assert y.shape == (100, 8)
    near = enc(x + 1e-4)
    assert (near - y).abs().max() < 0.05  # trilinear: continuous
    y.square().sum().backward()
    assert enc.tables.grad.abs().sum() > 0


@pytest.mark.parametrize("n, threads", [(500, 1), (5000, 3)])
def test_aiap_kernel_matches_torch_value_and_gradients(n, threads):
    """Also split over threads, each with gradients of its own: the neighbours' scatters cross
    the ranges' edges."""
    from avatar.fit.losses import as_isometric_as_possible, as_isometric_as_possible_torch, knn
    from splat_cpu import _warp

    g = torch.Generator().manual_seed(0)
    before = _warp.NUM_THREADS
    _warp.set_threads(threads)
    try:
        for shape in ((n, 3), (n, 3, 3)):  # points, and covariances compared by their upper triangles
            a = torch.randn(shape, generator=g)
            b = a * 1.1 + 0.05 * torch.randn(shape, generator=g)
            if len(shape) == 3:
                a, b = a @ a.transpose(1, 2), b @ b.transpose(1, 2)
            a, b = a.requires_grad_(), b.requires_grad_()
            nb = knn(a.detach().reshape(n, -1), 5)
            for rows in (None, slice(1, None, 2), slice(2, n // 2, 3)):  # all points, or some points' pairs
                got = as_isometric_as_possible(a, b, nb, rows)
                want = as_isometric_as_possible_torch(a, b, nb, rows)
                assert torch.allclose(got, want, rtol=1e-5)
                ga, gb = torch.autograd.grad(got * 3.0, (a, b))
                wa, wb = torch.autograd.grad(want * 3.0, (a, b))
                assert torch.allclose(ga, wa, atol=1e-6) and torch.allclose(gb, wb, atol=1e-6)
    finally:
        _warp.set_threads(before)


@pytest.mark.parametrize("shape", [(37, 23, 3), (64, 48, 1), (9, 70, 3)])
def test_fast_ssim_matches_torch_value_and_gradient(shape):
    """The fit's D-SSIM term runs in kernels (avatar.fit.fast_ssim); the torch SSIM is its
    reference, borders (zero padding) and images smaller than the window included."""
    from avatar.fit.fast_ssim import fast_ssim

    g = torch.Generator().manual_seed(sum(shape))
    x = torch.rand(shape, generator=g)
    target = (x + 0.2 * torch.randn(shape, generator=g)).clamp(0, 1)
    ours, ref = x.clone().requires_grad_(), x.clone().requires_grad_()
    (1 - fast_ssim(ours, target)).backward()
    (1 - ssim(ref, target)).backward()
    with torch.no_grad():
        assert math.isclose(float(fast_ssim(x, target)), float(ssim(x, target)), rel_tol=1e-5)
    torch.testing.assert_close(ours.grad, ref.grad, rtol=1e-4, atol=1e-4 * float(ref.grad.abs().max()))
    with pytest.raises(ValueError, match="fast_ssim"):
        fast_ssim(x, target[:-1])


@pytest.mark.parametrize("weighted, background", [(False, (0.0, 0.0, 0.0)), (True, (0.2, 0.5, 0.9))])
def test_image_losses_kernel_matches_torch_value_and_gradients(weighted, background):
    """The fit's fused per-pixel losses (avatar.fit.image_losses) against the torch terms over
    the rendering laid on its background, over views split between threads."""
    from avatar.fit.image_losses import image_losses
    from splat_cpu import _warp

    g = torch.Generator().manual_seed(3)
    V, H, W = 3, 37, 29
    alpha = torch.rand(V, H, W, generator=g).requires_grad_()
    render = (torch.rand(V, H, W, 3, generator=g) * alpha.detach()[..., None]).requires_grad_()
    target = torch.rand(V, H, W, 3, generator=g)
    mask = torch.rand(V, H, W, generator=g) > 0.5
    weights = torch.rand(V, H, W, generator=g) if weighted else None
    before = _warp.NUM_THREADS
    _warp.set_threads(2)
    try:
        rgb, m, p = image_losses(render, alpha, target, mask, weights, background)
    finally:
        _warp.set_threads(before)
    composited = render + torch.tensor(background) * (1 - alpha[..., None])
    want_rgb, want_mask = rgb_l1(composited, target, weights), mask_l1(alpha, mask, weights)
    torch.testing.assert_close(rgb, want_rgb)
    torch.testing.assert_close(m, want_mask)
    assert math.isclose(p, psnr(composited.detach(), target, mask), rel_tol=1e-5)
    got = torch.autograd.grad(2.0 * rgb + 0.3 * m, (render, alpha))
    want = torch.autograd.grad(2.0 * want_rgb + 0.3 * want_mask, (render, alpha))
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b)
