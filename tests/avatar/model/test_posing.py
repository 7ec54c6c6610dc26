"""The renderer's posing kernel agrees with the torch maths that fitting differentiates through;
the floor kernel gives the floor a direct evaluation gives."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar.body.model import BodyModel
from avatar.model.default import build_default_avatar
from avatar.fit.train import FittedAvatar
from avatar.render.floor import CELL, FADE, SHADOW_RGB, TONE_A, TONE_B, Backdrop
from avatar.model.lean import LeanAvatarModel


@pytest.fixture(scope="module")
def body():
    return BodyModel.default()


def random_poses(seed, n=1):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 24, 3, generator=g) - 0.5) * 1.2


def test_transforms_are_forwards(body):
    poses = random_poses(0, 3)
    assert torch.allclose(body.transforms(poses), body.forward(poses).transforms, atol=1e-6)


@pytest.mark.parametrize("shading", [False, True])
def test_lean_avatar_posed_by_the_kernel_matches_torch(body, shading):
    """Means, covariances and view-dependent colours (shaded by a fitted-looking light and
    highlights, or neither) of a lean avatar with trained-looking (dense, perturbed) skinning,
    SH and shapes, from the kernel and from `pose` + `colors`."""
    model = LeanAvatarModel(body, num_gaussians=3000, seed=1, shading=shading, specular=shading)
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():
        if shading:
            model.light_sh.add_(torch.randn(model.light_sh.shape, generator=g) * 0.8)
            model.spec_logits.copy_(torch.randn(model.spec_logits.shape, generator=g) * 2)
            model.lobe_dirs.add_(torch.randn(model.lobe_dirs.shape, generator=g) * 0.5)
            model.lobe_log_amps.add_(torch.randn(model.lobe_log_amps.shape, generator=g) * 0.5)
            highlights = model.specular(model.pose(random_poses(3)[0], torch.zeros(3)), torch.tensor([[0.5, 1.2, 3.0]]))
            assert highlights.max() > 0.3  # strong enough to be compared
        model.skin_logits.add_(torch.randn(model.skin_logits.shape, generator=g))
        model.sh_dc.copy_(torch.randn(model.sh_dc.shape, generator=g) * 0.5)
        model.sh_rest.copy_(torch.randn(model.sh_rest.shape, generator=g) * 0.3)
        model.quats.copy_(torch.randn(model.quats.shape, generator=g))
        model.log_scales.add_(torch.randn(model.log_scales.shape, generator=g) * 0.3)
    avatar = FittedAvatar(model)
    poses, trans, eye = random_poses(3)[0], torch.tensor([0.3, -0.1, 0.8]), torch.tensor([0.5, 1.2, 3.0])
    means, covs, colors, opacities = avatar.frame(poses, trans, eye)
    with torch.no_grad():
        p = model.pose(poses, trans)
        ref_colors = model.colors(p, eye[None])[0]
    # weights under WEIGHT_MIN are dropped: a fraction of a millimetre at most
    assert (means - p["means"]).norm(dim=-1).max() < 2e-4
    rel = (covs - p["covars"]).flatten(1).norm(dim=1) / p["covars"].flatten(1).norm(dim=1)
    assert rel.max() < 1e-3
    assert torch.allclose(colors, ref_colors, atol=2e-3)
    assert torch.allclose(opacities, p["opacities"])
    assert (torch.linalg.eigvalsh(covs) > -1e-9).all()


def test_default_avatar_frame_matches_pose(body):
    avatar = build_default_avatar(body, num_gaussians=2000)
    poses, trans = random_poses(4)[0], torch.tensor([1.0, 0.0, -2.0])
    means, covs, colors, _ = avatar.frame(poses, trans, torch.zeros(3))
    ref_means, ref_covs = avatar.pose(poses[None], trans[None])
    assert isinstance(means, np.ndarray) and isinstance(covs, np.ndarray)
    np.testing.assert_allclose(means, ref_means[0], atol=1e-5)
    np.testing.assert_allclose(covs, ref_covs[0], rtol=1e-4, atol=1e-9)
    assert colors is avatar.colors


def _floor_reference(view, K, level, bg, spots, H, W):
    """The floor as `avatar.render.floor` documents it, evaluated per pixel in float64 numpy."""
    R, eye = view[:3, :3], -view[:3, :3].T @ view[:3, 3]
    j, i = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = np.stack([(j - K[0, 2]) / K[0, 0], (i - K[1, 2]) / K[1, 1], np.ones_like(i)], -1) @ R  # Rᵀ per pixel
    h = eye[1] - level
    hit = d[..., 1] < -1e-4
    along = np.where(hit, h / np.where(hit, -d[..., 1], 1), 0)
    px, pz = eye[0] + along * d[..., 0], eye[2] + along * d[..., 2]
    norm = np.linalg.norm(d, axis=-1)
    reach = along * norm
    w = np.maximum(reach / (K[0, 0] * CELL) / np.maximum(-d[..., 1] / norm, 0.02), 1e-3)

    def tri(x):
        return np.abs(x / 2 - np.floor(x / 2) - 0.5)

    def square(x):
        return (tri(x - w / 2) - tri(x + w / 2)) * (2 / w)

    checker = square(px / CELL) * square(pz / CELL)
    tone = np.exp(-(reach / FADE) ** 2) * ((TONE_A + TONE_B) / 2 - (TONE_B - TONE_A) / 2 * checker)
    lit = np.ones_like(px)
    for x, z, k, o in spots:
        lit *= 1 - o * np.exp(-((px - x) ** 2 + (pz - z) ** 2) * k)
    floor = bg + (0.5 - bg) * tone[..., None]
    floor = floor * lit[..., None] + np.asarray(SHADOW_RGB) * (1 - lit[..., None])
    return np.where(hit[..., None], floor, bg)


def test_floor_matches_a_direct_evaluation():
    """Two frames of a camera following the figure match the floor evaluated per pixel in
    float64 (contact shadows included)."""
    from avatar.render.cameras import intrinsics, look_at

    H = W = 64
    K = intrinsics(W, H)
    bg = np.array([1.0, 1.0, 1.0])
    backdrop = Backdrop(bg, level=0.0)
    joints = np.zeros((24, 3))
    joints[:, 1] = 0.9
    joints[[7, 8, 10, 11], 1] = 0.08
    empty = np.zeros((H, W, 3), np.float32), np.zeros((H, W, 1), np.float32)
    for x in (0.0, 0.37):
        joints[:, 0] = x
        view = look_at(np.array([x, 1.3, 4.0]), np.array([x, 0.9, 0.0]))
        got = backdrop.composite(*empty, view, K, joints)
        spots, _ = backdrop.spots(joints, view, K, W, H)
        want = _floor_reference(view, K, 0.0, bg, spots, H, W)
        # spots are evaluated to 3 sigma (exp(-9) ≈ 1e-4)
        assert np.abs(got - want).max() < 2e-3, x
        assert (got < 0.9).any()  # a floor with squares and shadows in view, not only background


def test_floor_behind_a_figure_of_any_width():
    """The figure goes over the floor (premultiplied: rgb + (1 - alpha)·floor) at widths that
    are no multiple of the kernel's 16 lanes, and where the figure is opaque nothing shows."""
    from avatar.render.cameras import intrinsics, look_at

    rng = np.random.default_rng(3)
    joints = np.zeros((24, 3))
    joints[:, 1] = 0.9
    joints[[7, 8, 10, 11], 1] = 0.05
    for H, W in ((40, 16), (48, 75), (33, 130)):
        K = intrinsics(W, H)
        view = look_at(np.array([0.2, 1.4, 3.5]), np.array([0.0, 0.8, 0.0]))
        bg = rng.random(3)
        backdrop = Backdrop(bg, level=0.0)
        alpha = rng.random((H, W, 1)).astype(np.float32)
        alpha[:, : W // 3] = 1.0
        premul = (rng.random((H, W, 3)) * alpha).astype(np.float32)
        got = backdrop.composite(premul, alpha, view, K, joints)
        spots, _ = backdrop.spots(joints, view, K, W, H)
        floor = _floor_reference(view, K, 0.0, bg, spots, H, W)
        want = premul + np.where(1 - alpha > 1 / 1024, 1 - alpha, 0) * floor
        assert np.abs(got - want).max() < 2e-3, (H, W)
        assert np.array_equal(got[:, : W // 3], premul[:, : W // 3])


def test_fitting_kernels_match_torch_values_and_gradients():
    """skin_gaussians and view_colors against blend_skinning and sh_view_colors: the same outputs
    and the same gradients for every input fitting learns, through a loss on every output: the
    Gaussians' and, for a fit that refines its poses, the skinning transforms' and trans'."""
    from avatar.model.common import blend_skinning, sh_view_colors
    from avatar.model.posing import skin_gaussians, view_colors

    g = torch.Generator().manual_seed(5)
    n = 700
    w = torch.softmax(torch.randn(n, 24, generator=g) * 2, -1).requires_grad_()
    xyz = (torch.randn(n, 3, generator=g) * 0.4).requires_grad_()
    quats = (torch.randn(n, 4, generator=g) * 0.7).requires_grad_()
    log_scales = (torch.randn(n, 3, generator=g) * 0.3 - 4).requires_grad_()
    sh = (torch.randn(n, 4, 3, generator=g) * 0.4).requires_grad_()
    body = BodyModel.default()
    A = body.transforms(random_poses(6))[0].clone().requires_grad_()
    trans = torch.tensor([0.2, 0.1, -0.3], requires_grad=True)
    centres = torch.tensor([[0.0, 1.0, 3.0], [2.5, 0.5, -1.0], [-1.0, 2.0, 1.0]])
    weights = [torch.randn(s, generator=g) for s in ((n, 3), (n, 3, 3), (n, 3, 3), (3, n, 3))]

    def run(kernels: bool):
        if kernels:
            means, cov, M, cov_can = skin_gaussians(w, xyz, quats, log_scales, A, trans)
            colors = view_colors(sh, means, M, centres)
        else:
            means, cov, M, cov_can = blend_skinning(w, A, xyz, quats, log_scales, trans)
            colors = sh_view_colors(sh, means, M, centres)
        outs = (means, cov * 1e4, cov_can * 1e4, colors)
        loss = sum((o * k).sum() for o, k in zip(outs, weights))
        grads = torch.autograd.grad(loss, (w, xyz, quats, log_scales, sh, A, trans))
        return [o.detach() for o in outs], grads

    (got, got_g), (want, want_g) = run(True), run(False)
    for a, b in zip(got, want):
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5)
    for name, a, b in zip(("weights", "xyz", "quats", "log_scales", "sh", "transforms", "trans"), got_g, want_g):
        assert torch.allclose(a, b, rtol=1e-3, atol=1e-3 * b.abs().max()), name


def test_scene_transforms_by_blocks_are_each_frames_own(body):
    """The renderer computes skinning transforms for BLOCK frames at a time: every frame, on
    either side of a block's end, gets its own pose's, for the default and lean avatars."""
    from avatar.demo import procedural_walk
    from avatar.render.motion import BLOCK, prepare

    motion = procedural_walk(seconds=(BLOCK + 20) / 30.0, fps=30.0)
    lean = LeanAvatarModel(body, num_gaussians=500, seed=0)
    for avatar in (build_default_avatar(body, num_gaussians=500), FittedAvatar(lean)):
        scene = prepare(motion, avatar, size=16, fps=30.0, floor="none")
        for t in (0, BLOCK - 1, BLOCK, scene.num_frames - 1):
            want = avatar.body_transforms(scene.poses[t:t + 1])[0]
            got = scene.transforms(avatar, t)
            assert type(got) is type(want)  # numpy for the default avatar, torch for a fitted one
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-6, err_msg=str(t))
