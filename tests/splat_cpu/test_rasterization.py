"""splat_cpu.rasterization against the pure-torch reference: images, meta, gradients, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import splat_cpu
from splat_cpu import _warp, reference, tiles

from scenes import cameras, gaussians

ATOL = 1e-5


def render_both(means, quats, scales, opacities, colors, viewmats, Ks, W, H, **kw):
    out = splat_cpu.rasterization(means, quats, scales, opacities, colors, viewmats, Ks, W, H, **kw)
    ref = reference.rasterization(means, quats, scales, opacities, colors, viewmats, Ks, W, H, **kw)
    return out, ref


def assert_images_match(out, ref, depth_channels=0):
    (img, alpha, _), (rimg, ralpha, _) = out, ref
    assert img.shape == rimg.shape and alpha.shape == ralpha.shape
    torch.testing.assert_close(alpha, ralpha, atol=ATOL, rtol=0)
    D = img.shape[-1] - depth_channels
    torch.testing.assert_close(img[..., :D], rimg[..., :D], atol=ATOL, rtol=0)
    if depth_channels:  # depths are metres (~3 here): float32 agreement is relative
        torch.testing.assert_close(img[..., D:], rimg[..., D:], atol=ATOL, rtol=1e-5)


def scene(N=300, C=1, W=48, H=40, D=3, seed=0, **kw):
    views, Ks = cameras(C, W, H)
    return (*gaussians(N, D, seed, **kw), views, Ks, W, H)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_scenes_match_reference(seed):
    args = scene(N=400, seed=seed)
    out, ref = render_both(*args)
    assert_images_match(out, ref)
    assert out[1].max() > 0.5  # the scene is actually visible


@pytest.mark.parametrize("W,H", [(1, 1), (17, 33), (16, 16), (70, 5)])
def test_odd_image_sizes(W, H):
    views, Ks = cameras(1, W, H)
    g = gaussians(200, seed=3, log_scale=-2.5)
    assert_images_match(*render_both(*g, views, Ks, W, H))


def test_several_cameras_and_per_camera_colors():
    means, quats, scales, opac, _, *_ = scene()
    views, Ks = cameras(3, 40, 32)
    colors = torch.rand(3, means.shape[0], 3, generator=torch.Generator().manual_seed(3))
    out, ref = render_both(means, quats, scales, opac, colors, views, Ks, 40, 32)
    assert out[0].shape == (3, 32, 40, 3)
    assert_images_match(out, ref)
    assert out[2]["flatten_ids"].max() >= 2 * means.shape[0]  # ids are camera·N + i


@pytest.mark.parametrize("D", [1, 5, 32])
def test_any_number_of_channels(D):
    assert_images_match(*render_both(*scene(N=200, D=D)))


@pytest.mark.parametrize("mode,depth_channels", [("D", 1), ("ED", 1), ("RGB+D", 1), ("RGB+ED", 1)])
def test_depth_modes(mode, depth_channels):
    args = scene(N=300)
    bg = torch.tensor([[0.2, 0.5, 0.9]])
    out, ref = render_both(*args, render_mode=mode, backgrounds=bg)
    assert out[0].shape[-1] == (1 if mode in ("D", "ED") else 4)
    assert_images_match(out, ref, depth_channels)
    if mode == "ED":  # expected depth of covered pixels lies within the scene's depth range
        covered = out[1][..., 0] > 0.5
        assert 2.0 < out[0][..., 0][covered].min() and out[0][..., 0][covered].max() < 4.0


def test_backgrounds():
    args = scene()
    bg = torch.tensor([[1.0, 0.0, 0.5]])
    (img, alpha, _), ref = render_both(*args, backgrounds=bg)
    assert_images_match((img, alpha, None), ref)
    empty = alpha[..., 0] == 0
    assert empty.any()
    assert torch.equal(img[empty], bg.expand(int(empty.sum()), 3))


def test_edge_case_gaussians():
    """Behind the camera, beyond the far plane, partly off-screen, huge, sub-pixel,
    needle-thin, zero opacity, and two at exactly the same depth."""
    W, H = 40, 36
    views, Ks = cameras(1, W, H)  # camera at (0, 0, -3) looking along +z
    means = torch.tensor([
        [0.0, 0.0, -4.0],   # behind
        [0.0, 0.0, 50.0],   # beyond far (far_plane=20 below)
        [1.7, 0.0, 0.0],    # centre off-screen, extent reaching in
        [0.0, 0.0, 1.0],    # huge: covers the image
        [0.1, 0.1, -1.0],   # sub-pixel
        [-0.2, 0.1, 0.0],   # needle
        [0.0, -0.2, -0.5],  # zero opacity
        [0.15, 0.0, -0.2],  # equal depth pair
        [0.25, 0.05, -0.2],
    ])
    scales = torch.tensor([
        [0.1] * 3, [0.1] * 3, [0.5, 0.3, 0.3], [3.0, 3.0, 3.0], [1e-4] * 3,
        [1e-4, 0.4, 1e-4], [0.2] * 3, [0.1] * 3, [0.1] * 3,
    ])
    quats = torch.tensor([[1.0, 0, 0, 0]] * 9) + 0.1 * torch.randn(9, 4, generator=torch.Generator().manual_seed(0))
    opac = torch.tensor([0.9, 0.9, 0.8, 0.3, 0.9, 0.7, 0.0, 0.6, 0.6])
    colors = torch.rand(9, 3, generator=torch.Generator().manual_seed(1))
    out, ref = render_both(means, quats, scales, opac, colors, views, Ks, W, H, far_plane=20.0)
    assert_images_match(out, ref)
    radii = out[2]["radii"][0]
    assert (radii[[0, 1, 6]] == 0).all()  # behind, too far, transparent: dropped
    assert (radii[[2, 3, 4, 5, 7, 8]] > 0).all()
    assert radii[3].min() > W  # the huge one reaches past the image on every side


def test_alpha_is_capped_at_0_99():
    """An opaque Gaussian leaves 1% of the background showing at its centre, as in 3DGS."""
    views, Ks = cameras(1, 15, 15)  # the Gaussian's centre falls on pixel (7, 7)'s centre
    one = torch.ones(1)
    args = (torch.zeros(1, 3), torch.tensor([[1.0, 0, 0, 0]]), torch.full((1, 3), 0.3), one,
            torch.ones(1, 3), views, Ks, 15, 15)
    out, ref = render_both(*args, backgrounds=torch.zeros(1, 3))
    assert_images_match(out, ref)
    assert out[1].max() == pytest.approx(0.99, abs=1e-6)
    p = [t.clone().requires_grad_() for t in args[:5]]
    img, alpha, _ = splat_cpu.rasterization(*p, *args[5:])
    alpha[0, 7, 7].sum().backward()
    assert p[3].grad.abs().max() == 0  # clamped: the centre pixel does not depend on opacity


def test_saturating_pixels_stop_early():
    """Many opaque layers: transmittance hits the 1e-4 stop on most pixels."""
    W = H = 32
    views, Ks = cameras(1, W, H)
    g = gaussians(600, seed=5, log_scale=-1.2, spread=1.2)
    opac = torch.full((600,), 0.95)
    out, ref = render_both(g[0], g[1], g[2], opac, g[4], views, Ks, W, H)
    assert_images_match(out, ref)
    assert (out[1] > 0.999).float().mean() > 0.5


def test_empty_scene():
    views, Ks = cameras(2, 20, 10)
    e = torch.zeros(0, 3)
    img, alpha, meta = splat_cpu.rasterization(
        e, torch.zeros(0, 4), torch.zeros(0, 3), torch.zeros(0), torch.zeros(0, 3), views, Ks, 20, 10,
        backgrounds=torch.ones(2, 3))
    assert img.shape == (2, 10, 20, 3) and (img == 1).all() and (alpha == 0).all()
    assert meta["flatten_ids"].numel() == 0


@pytest.mark.parametrize("form", ["full", "packed"])
def test_covariance_input(form):
    means, quats, scales, opac, colors, views, Ks, W, H = scene()
    cov = reference.quat_scale_to_covar(quats, scales)
    if form == "packed":
        i, j = torch.triu_indices(3, 3)
        cov = cov[:, i, j]
    out = splat_cpu.rasterization(means, None, None, opac, colors, views, Ks, W, H, covars=cov)
    ref = reference.rasterization(means, quats, scales, opac, colors, views, Ks, W, H)
    assert_images_match(out, ref)


def test_meta_matches_gsplat_layout():
    means, quats, scales, opac, colors, views, Ks, W, H = scene(N=300, W=50, H=40)
    img, alpha, meta = splat_cpu.rasterization(means, quats, scales, opac, colors, views, Ks, W, H)
    ref = reference.rasterization(means, quats, scales, opac, colors, views, Ks, W, H)[2]
    assert meta["tile_width"] == 4 and meta["tile_height"] == 3 and meta["tile_size"] == 16
    assert meta["isect_offsets"].shape == (1, 3, 4)
    assert torch.equal(meta["radii"], ref["radii"])
    for key in ("means2d", "depths", "conics"):
        torch.testing.assert_close(meta[key], ref[key], rtol=1e-5, atol=1e-5)
    # every tile's list is front to back, ties by index
    offsets = torch.cat([meta["isect_offsets"].flatten(), torch.tensor([meta["flatten_ids"].numel()])])
    depths = meta["depths"].flatten()
    for t in range(offsets.numel() - 1):
        ids = meta["flatten_ids"][offsets[t]:offsets[t + 1]].long()
        key = depths[ids].double() * 1e7 + ids.double() * 1e-3
        assert torch.all(key[1:] > key[:-1])


def test_threads_give_identical_results(monkeypatch):
    args = scene(N=2000, W=64, H=64)
    outs = []
    for n in (1, 2):
        monkeypatch.setattr(_warp, "NUM_THREADS", n)
        # with two threads, split the projection and binning too (by default only from 16k)
        monkeypatch.setattr(_warp, "PARALLEL_MIN", 1 if n == 2 else 10**9)
        p = [t.clone().requires_grad_() for t in args[:5]]
        img, alpha, _ = splat_cpu.rasterization(*p, *args[5:])
        (img.sum() + alpha.sum()).backward()
        outs.append([img, alpha] + [t.grad for t in p])
    (one, two) = outs
    assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1])  # tiles are independent
    for a, b in zip(one[2:], two[2:]):  # gradients: per-thread sums, added in another order
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("threads", [1, 2])
def test_binning_retries_when_its_first_guess_of_room_is_short(monkeypatch, threads):
    # the binning makes room for tiles.PAIRS_GUESS tiles per Gaussian, counts, and retries
    # with room for all when a thread found more: the tile lists must not change
    args = scene(N=500, W=80, H=64, log_scale=-1.5)  # large Gaussians: many tiles each
    monkeypatch.setattr(_warp, "NUM_THREADS", threads)
    monkeypatch.setattr(_warp, "PARALLEL_MIN", 1)
    img, alpha, meta = splat_cpu.rasterization(*args)
    assert meta["flatten_ids"].numel() > 2 * 500
    monkeypatch.setattr(tiles, "PAIRS_GUESS", 1)
    img2, alpha2, meta2 = splat_cpu.rasterization(*args)
    assert torch.equal(meta["flatten_ids"], meta2["flatten_ids"])
    assert torch.equal(meta["isect_offsets"], meta2["isect_offsets"])
    assert torch.equal(img, img2) and torch.equal(alpha, alpha2)
    assert_images_match((img, alpha, meta), reference.rasterization(*args))


def test_matches_gsplat_torch_projection():
    gsplat_impl = pytest.importorskip("gsplat.cuda._torch_impl")
    means, quats, scales, opac, colors, views, Ks, W, H = scene(N=500, C=2, W=64, H=48)
    covars = reference.quat_scale_to_covar(quats, scales)
    radii, means2d, depths, conics, _ = gsplat_impl._fully_fused_projection(
        means, covars, views, Ks, W, H)
    meta = splat_cpu.rasterization(means, quats, scales, opac, colors, views, Ks, W, H)[2]
    ours = meta["radii"].min(dim=-1).values > 0
    theirs = radii.min(dim=-1).values > 0
    # gsplat's torch version skips the opacity-aware extent, so it keeps a superset
    assert (ours <= theirs).all() and ours.any()
    torch.testing.assert_close(meta["means2d"][ours], means2d[ours], rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(meta["depths"][ours], depths[ours], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(meta["conics"][ours], conics[ours], rtol=1e-4, atol=1e-6)


def grads_both(params, fixed, loss_seed=0, **kw):
    """Gradients of a random linear loss of (image, alpha) w.r.t. params, for both
    implementations; params/fixed are dicts of rasterization keyword arguments. The reference
    runs in float64: it is the truth that the float32 kernels are held to."""
    results = []
    for fn, dtype in ((splat_cpu.rasterization, torch.float32), (reference.rasterization, torch.float64)):
        def cast(v):
            return v.to(dtype) if isinstance(v, torch.Tensor) else v
        leaves = {k: cast(v).clone().requires_grad_() for k, v in params.items()}
        img, alpha, meta = fn(**leaves, **{k: cast(v) for k, v in fixed.items()}, **kw)
        g = torch.Generator().manual_seed(loss_seed)
        loss = (img * torch.randn(img.shape, generator=g)).sum() + (
            alpha * torch.randn(alpha.shape, generator=g)).sum()
        loss.backward()
        results.append({k: v.grad.float() for k, v in leaves.items() if v.grad is not None})
    return results


def assert_grads_match(ours, ref):
    assert ours.keys() == ref.keys()
    for key in ref:
        a, b = ours[key], ref[key]
        assert b.abs().max() > 0, key
        # relative error where the gradient is not tiny next to the largest one
        big = b.abs() > 1e-3 * b.abs().max()
        rel = ((a - b).abs() / b.abs())[big]
        assert rel.max() <= 1e-3, (key, rel.max().item())
        assert (a - b).abs().max() <= 1e-5 * b.abs().max() * 100, key


def kwargs(args):
    names = ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks", "width", "height")
    return dict(zip(names, args))


@pytest.mark.parametrize("mode", ["RGB", "RGB+ED", "D"])
def test_gradients_match_reference(mode):
    k = kwargs(scene(N=300, C=2, W=40, H=32, seed=7))
    k["backgrounds"] = torch.rand(2, 3, generator=torch.Generator().manual_seed(7))
    params = {n: k.pop(n) for n in ("means", "quats", "scales", "opacities", "colors")}
    if mode != "D":
        params["backgrounds"] = k.pop("backgrounds")
    ours, ref = grads_both(params, k, render_mode=mode)
    assert_grads_match(ours, ref)


def test_gradients_with_many_channels():
    """D = 6 goes through the kernels as two channel groups; their gradients must add up."""
    k = kwargs(scene(N=200, W=32, H=24, D=6, seed=9))
    params = {n: k.pop(n) for n in ("means", "opacities", "colors", "scales")}
    ours, ref = grads_both(params, k)
    assert_grads_match(ours, ref)


def test_gradients_with_covariances_and_off_screen_clamping():
    """Covariance input; Gaussians beyond the field of view (clamped Jacobian) reaching in."""
    k = kwargs(scene(N=200, W=32, H=32, seed=8, spread=1.6, log_scale=-1.5))
    cov = reference.quat_scale_to_covar(k.pop("quats"), k.pop("scales"))
    params = {n: k.pop(n) for n in ("means", "opacities", "colors")}
    params["covars"] = cov
    k.update(quats=None, scales=None)
    ours, ref = grads_both(params, k)
    assert_grads_match(ours, ref)


@pytest.mark.parametrize("covariances", [False, True])
def test_viewmat_gradients_match_reference(covariances):
    """Camera refinement learns a correction of each view matrix through these gradients; the
    view-dependent part of the loss (SH colours) is left out, so this is the projection's own."""
    k = kwargs(scene(N=300, C=3, W=40, H=32, seed=11))
    if covariances:
        k["covars"] = reference.quat_scale_to_covar(k.pop("quats"), k.pop("scales"))
        k.update(quats=None, scales=None)
    params = {"viewmats": k.pop("viewmats"), "means": k.pop("means")}
    ours, ref = grads_both(params, k)
    assert_grads_match(ours, ref)
    assert (ours["viewmats"][:, 3] == 0).all()  # the last row is not a free parameter here either


def test_means2d_retain_grad():
    """3DGS densification reads screen-space gradients from meta['means2d'], as with gsplat."""
    args = scene(N=200)
    means = args[0].clone().requires_grad_()
    img, alpha, meta = splat_cpu.rasterization(means, *args[1:])
    meta["means2d"].retain_grad()
    img.sum().backward()
    g = meta["means2d"].grad
    assert g.shape == (1, 200, 2) and g.abs().sum() > 0
    assert (g[meta["radii"].min(-1).values == 0] == 0).all()


def test_absgrad_sums_each_pixels_absolute_gradient():
    """AbsGS's densification statistic: Σ over pixels of |dℓ_pixel / d means2d|, per component,
    against the reference compositing's per-pixel Jacobian."""
    means, quats, scales, opac, colors, views, Ks, W, H = scene(N=40, W=24, H=20, seed=4)
    means = means.clone().requires_grad_()
    g = torch.Generator().manual_seed(5)
    G, Ga = torch.randn(1, H, W, 3, generator=g), torch.randn(1, H, W, 1, generator=g)
    img, alpha, meta = splat_cpu.rasterization(means, quats, scales, opac, colors, views, Ks, W, H, absgrad=True)
    meta["means2d"].retain_grad()
    ((img * G).sum() + (alpha * Ga).sum()).backward()
    m2d = meta["means2d"].detach()[0]

    def per_pixel(m):
        rgb, a = reference.composite(m, meta["conics"][0].detach(), opac, colors, meta["depths"][0].detach(),
                                     meta["radii"][0], W, H)
        return ((rgb * G[0]).sum(-1) + (a * Ga[0]).sum(-1)).reshape(-1)

    jac = torch.autograd.functional.jacobian(per_pixel, m2d)  # [H·W, N, 2]
    torch.testing.assert_close(meta["means2d"].grad[0], jac.sum(0), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(meta["means2d"].absgrad[0], jac.abs().sum(0), atol=1e-4, rtol=1e-4)
    assert (meta["means2d"].absgrad >= meta["means2d"].grad.abs() - 1e-5).all()
    assert (jac.abs().sum(0) > jac.sum(0).abs() + 1e-3).any()  # cancelling gradients exist here

    img, alpha, meta = splat_cpu.rasterization(means, quats, scales, opac, colors, views, Ks, W, H)
    img.sum().backward()
    assert not hasattr(meta["means2d"], "absgrad")


@pytest.mark.parametrize("mode", ["RGB", "RGB+ED", "D"])
def test_numpy_in_numpy_out_matches_torch(mode):
    means, quats, scales, opac, colors, views, Ks, W, H = scene(N=300, C=2, seed=6)
    bg = torch.rand(2, 3, generator=torch.Generator().manual_seed(1))
    kw = dict(render_mode=mode, backgrounds=None if mode == "D" else bg)
    img, alpha, meta = splat_cpu.rasterization(means, quats, scales, opac, colors, views, Ks, W, H, **kw)
    kw["backgrounds"] = None if mode == "D" else bg.numpy()
    args = [t.numpy() for t in (means, quats, scales, opac, colors, views, Ks)]
    nimg, nalpha, nmeta = splat_cpu.rasterization(*args, W, H, **kw)
    assert isinstance(nimg, np.ndarray) and nimg.dtype == np.float32 and nimg.shape == img.shape
    np.testing.assert_array_equal(nimg, img.numpy())
    np.testing.assert_array_equal(nalpha, alpha.numpy())
    for key in ("radii", "means2d", "flatten_ids", "isect_offsets"):
        assert isinstance(nmeta[key], np.ndarray)
        np.testing.assert_array_equal(nmeta[key], meta[key].numpy())
    # covariances and SH coefficients take the same path
    cov = reference.quat_scale_to_covar(quats, scales)
    sh = torch.randn(300, 4, 3, generator=torch.Generator().manual_seed(2)) * 0.3
    a = splat_cpu.rasterization(means, None, None, opac, sh, views, Ks, W, H, covars=cov, sh_degree=1)[0]
    b = splat_cpu.rasterization(means.numpy(), None, None, opac.numpy(), sh.numpy(), views.numpy(), Ks.numpy(),
                                W, H, covars=cov.numpy(), sh_degree=1)[0]
    np.testing.assert_allclose(b, a.numpy(), atol=1e-6)


def test_mixed_numpy_and_torch_inputs_are_refused():
    means, quats, scales, opac, colors, views, Ks, W, H = scene(N=10)
    with pytest.raises(ValueError, match="`opacities` must be a numpy array"):
        splat_cpu.rasterization(means.numpy(), quats.numpy(), scales.numpy(), opac, colors.numpy(),
                                views.numpy(), Ks.numpy(), W, H)
    with pytest.raises(ValueError, match="`means` must be a torch.Tensor or, with every input, a numpy array"):
        splat_cpu.rasterization(means.tolist(), quats, scales, opac, colors, views, Ks, W, H)


@pytest.mark.parametrize("change,needle", [
    (dict(means=torch.zeros(5, 3)), "opacities"),
    (dict(means=torch.zeros(300, 2)), "means"),
    (dict(opacities=torch.full((300,), float("nan"))), "opacities"),
    (dict(opacities=torch.full((300,), 1.5)), "opacities"),
    (dict(scales=-torch.ones(300, 3)), "scales"),
    (dict(quats=torch.zeros(300, 4)), "quats"),
    (dict(means=torch.full((300, 3), float("inf"))), "means"),
    (dict(quats=torch.full((300, 4), float("nan"))), "quats"),
    (dict(scales=torch.full((300, 3), float("nan"))), "scales"),
    (dict(covars=torch.full((300, 6), float("nan"))), "covars"),
    (dict(colors=torch.full((300, 3), float("nan"))), "colors"),
    (dict(means=torch.zeros(300, 3, dtype=torch.float64)), "means"),
    (dict(colors=torch.zeros(300)), "colors"),
    (dict(Ks=torch.zeros(1, 3, 3)), "Ks"),
    (dict(viewmats=torch.eye(4)), "viewmats"),
    (dict(width=0), "width"),
    (dict(render_mode="RGBD"), "render_mode"),
    (dict(backgrounds=torch.zeros(1, 4)), "backgrounds"),
    (dict(covars=torch.zeros(300, 5)), "covars"),
])
def test_bad_input_names_the_argument(change, needle):
    k = kwargs(scene(N=300))
    k.update(change)
    with pytest.raises(ValueError, match=needle):
        splat_cpu.rasterization(**k)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_spherical_harmonics_match_gsplat(degree):
    gsplat_impl = pytest.importorskip("gsplat.cuda._torch_impl")
    from splat_cpu.sh import sh_colors

    means, quats, scales, opac, _, views, Ks, W, H = scene(N=300, C=2)
    coeffs = torch.randn(300, 16, 3, generator=torch.Generator().manual_seed(degree)) * 0.3
    ours = sh_colors(degree, means, coeffs, views)
    campos = torch.inverse(views)[:, :3, 3]
    dirs = means[None] - campos[:, None]
    theirs = torch.clamp_min(
        gsplat_impl._spherical_harmonics(degree, dirs, coeffs.expand(2, -1, -1, -1)) + 0.5, 0.0)
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-6)
    # and through the rasterizer, with gradients reaching the coefficients
    c = coeffs.clone().requires_grad_()
    img, alpha, _ = splat_cpu.rasterization(means, quats, scales, opac, c, views, Ks, W, H,
                                            sh_degree=degree)
    ref = splat_cpu.rasterization(means, quats, scales, opac, theirs, views, Ks, W, H)[0]
    torch.testing.assert_close(img.detach(), ref, atol=ATOL, rtol=0)
    img.sum().backward()
    n = (degree + 1) ** 2
    assert c.grad[:, :n].abs().sum() > 0 and (c.grad[:, n:] == 0).all()


def test_sh_degree_bad_input():
    k = kwargs(scene(N=50))
    with pytest.raises(ValueError, match="sh_degree"):
        splat_cpu.rasterization(**k, sh_degree=4)
    with pytest.raises(ValueError, match="at least 16 SH coefficients"):
        splat_cpu.rasterization(**{**k, "colors": torch.zeros(50, 9, 3)}, sh_degree=3)


@pytest.mark.parametrize("where", [0, 299])
@pytest.mark.parametrize("name,value,needle", [
    ("means", float("nan"), "finite"), ("scales", 0.0, "positive"),
    ("opacities", -0.1, r"in \[0, 1\]"), ("quats", float("inf"), "finite"),
])
def test_a_single_bad_value_is_found(where, name, value, needle):
    k = kwargs(scene(N=300))
    x = k[name].clone()
    x[where] = value
    k[name] = x
    with pytest.raises(ValueError, match=f"`{name}` must be {needle}"):
        splat_cpu.rasterization(**k)
