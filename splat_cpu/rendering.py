"""`rasterization`: gsplat's entry point for classic 3DGS, on the CPU, forward and backward.

Per call: validation -> EWA projection of every Gaussian for every camera (`project`) ->
per-camera tile lists in depth order (`tiles`) -> tile compositing (`raster`) -> background
and expected depth. Kernels run on all cores: the projection's and the compositing's
launches run on every thread and take chunks of Gaussians or tiles from a shared counter
(`_warp.on_all_threads`); the binning gives each thread one range of the depth order.

The kernels' buffers are numpy arrays: a program that only renders (numpy in, numpy out, no
gradients) never imports torch, and the work around the kernels stays off torch's OpenMP
threads, which after each large op spin for milliseconds on the core that the kernels'
second thread needs (measured in benchmarks/RESULTS.md). With torch tensors, two
`torch.autograd.Function`s join the kernels to autograd, projection and compositing, so
`meta["means2d"]` is a real graph node and `.retain_grad()` on it gives the screen-space
gradients that 3DGS densification reads, as with gsplat.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import warp as wp

from . import project as _project
from . import raster as _raster
from . import _warp
from ._warp import init as _init
from ._warp import on_all_threads, view
from .sh import MAX_DEGREE, sh_colors
from .tiles import TILE, bin_gaussians, pair_vec

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")


# ---------------------------------------------------------------------------------------------
# validation


def _fail(name: str, expected: str, got) -> None:
    raise ValueError(f"rasterization: `{name}` must be {expected}; got {got}")


def _is_tensor(x) -> bool:
    torch = sys.modules.get("torch")  # a tensor exists only if torch is loaded
    return torch is not None and isinstance(x, torch.Tensor)


def _check_tensor(name, x, shape, allow_none=False, numpy=False):
    """shape: tuple of ints or None (any size) per dim. x must be a float32 CPU torch tensor,
    or with `numpy` a float32 numpy array. Returns x's (min, max) as floats, (nan, nan) when
    empty.

    The reductions run in numpy: torch would run them on its OpenMP threads from 32k values
    up, which then spin on the core that the kernels' second thread needs."""
    if x is None:
        if allow_none:
            return None
        _fail(name, "a tensor", None)
    if numpy:
        if not isinstance(x, np.ndarray):
            _fail(name, "a numpy array, as `means` is", type(x).__name__)
        if x.dtype != np.float32:
            _fail(name, "float32", x.dtype)
    else:
        if not _is_tensor(x):
            _fail(name, "a torch.Tensor" + (" or, with every input, a numpy array" if name == "means" else ""),
                  type(x).__name__)
        if x.dtype != sys.modules["torch"].float32:
            _fail(name, "float32", x.dtype)
        if x.device.type != "cpu":
            _fail(name, "on the CPU", x.device)
    if x.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
        want = "[" + ",".join("*" if s is None else str(s) for s in shape) + "]"
        _fail(name, f"of shape {want}", list(x.shape))
    a = x if numpy else x.detach().numpy()
    if not a.size:
        return float("nan"), float("nan")
    # min and max propagate NaN and expose ±inf: finite iff both are
    lo, hi = float(a.min()), float(a.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        _fail(name, "finite", "NaN or inf values")
    return lo, hi


def _row_max_abs(a: np.ndarray) -> np.ndarray:
    """max_j |a[i, j]| per row, column by column (numpy's reduction along a short last axis
    is 20× slower)."""
    m = np.abs(a[:, 0])
    for j in range(1, a.shape[1]):
        np.maximum(m, np.abs(a[:, j]), out=m)
    return m


def _validate(means, quats, scales, opacities, colors, viewmats, Ks, width, height,
              near_plane, far_plane, eps2d, backgrounds, render_mode, covars, sh_degree=None):
    if render_mode not in RENDER_MODES:
        _fail("render_mode", f"one of {RENDER_MODES}", repr(render_mode))
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            _fail(name, "a positive int", repr(v))
    if not (0.0 <= near_plane < far_plane):
        _fail("near_plane/far_plane", "0 <= near_plane < far_plane", (near_plane, far_plane))
    if not eps2d >= 0.0:
        _fail("eps2d", ">= 0", eps2d)
    numpy = isinstance(means, np.ndarray)

    def check(name, x, shape, allow_none=False):
        return _check_tensor(name, x, shape, allow_none, numpy)

    def shape_of(x):
        return list(x.shape) if hasattr(x, "shape") else type(x).__name__

    check("means", means, (None, 3))
    N = means.shape[0]
    lo, hi = check("opacities", opacities, (N,))
    if N:
        if lo < 0 or hi > 1:
            _fail("opacities", "in [0, 1]", f"values in [{lo:g}, {hi:g}]")
    check("viewmats", viewmats, (None, 4, 4))
    C = viewmats.shape[0]
    if C == 0:
        _fail("viewmats", "at least one camera", "[0,4,4]")
    check("Ks", Ks, (C, 3, 3))
    if min(Ks[:, 0, 0].min(), Ks[:, 1, 1].min()) <= 0:
        _fail("Ks", "pinhole matrices with positive focal lengths fx, fy",
              f"fx={Ks[:, 0, 0].tolist()}, fy={Ks[:, 1, 1].tolist()}")
    if covars is None:
        check("quats", quats, (N, 4))
        lo, _ = check("scales", scales, (N, 3))
        if N and _row_max_abs(_np(quats)).min() == 0:
            _fail("quats", "non-zero", "a zero quaternion")
        if N and lo <= 0:
            _fail("scales", "positive (linear, not log)", f"min {lo:g}")
    else:
        if not hasattr(covars, "shape") or tuple(covars.shape[1:]) not in ((6,), (3, 3)):
            _fail("covars", "of shape [N,6] or [N,3,3]", shape_of(covars))
        check("covars", covars, (N,) + tuple(covars.shape[1:]))
    if sh_degree is None:
        if not hasattr(colors, "shape") or colors.ndim not in (2, 3):
            _fail("colors", "of shape [N,D] or [C,N,D]", shape_of(colors))
        check("colors", colors, ((N, None) if colors.ndim == 2 else (C, N, None)))
        D = colors.shape[-1]
        if render_mode in ("RGB", "RGB+D", "RGB+ED") and D < 1:
            _fail("colors", "at least one channel", list(colors.shape))
    else:
        if isinstance(sh_degree, bool) or not isinstance(sh_degree, int) or not 0 <= sh_degree <= MAX_DEGREE:
            _fail("sh_degree", f"None or an int in [0, {MAX_DEGREE}]", repr(sh_degree))
        if not hasattr(colors, "shape") or colors.ndim not in (3, 4):
            _fail("colors", "SH coefficients of shape [N,K,3] or [C,N,K,3] when sh_degree is set",
                  shape_of(colors))
        check("colors", colors, ((N, None, 3) if colors.ndim == 3 else (C, N, None, 3)))
        if colors.shape[-2] < (sh_degree + 1) ** 2:
            _fail("colors", f"at least {(sh_degree + 1) ** 2} SH coefficients for sh_degree "
                  f"{sh_degree}", list(colors.shape))
        D = 3
    check("backgrounds", backgrounds, (C, D), allow_none=True)
    return C, N, D


# ---------------------------------------------------------------------------------------------
# the two steps on numpy buffers


def _np(t) -> np.ndarray:
    """t (a numpy array or a CPU torch tensor) as a C-contiguous numpy array, without a copy
    when it is one already."""
    return np.ascontiguousarray(t if isinstance(t, np.ndarray) else t.detach().numpy())


def _project_all(means, quats, scales, covars, opacities, viewmats, Ks, width, height, eps2d, near, far):
    """numpy in and out: (means2d [C,N,2], conics [C,N,3], depths [C,N], radii [C,N,2] int32)."""
    _init()
    C, N = viewmats.shape[0], means.shape[0]
    outs = (np.empty((C, N, 2), np.float32), np.empty((C, N, 3), np.float32), np.empty((C, N), np.float32),
            np.empty((C, N, 2), np.int32))
    _project.project(means, quats, scales, covars, opacities, viewmats, Ks, width, height, eps2d, near, far, outs)
    return outs


def _channel_groups(D: int):
    """(first channel, count) of each group of up to 4 channels the kernels composite at once."""
    return [(j, min(4, D - j)) for j in range(0, D, 4)]


def _composite_all(means2d, conics, opacities, colors, radii, depths, width, height):
    """numpy in and out, all cameras: means2d [C,N,2], conics [C,N,3], opacities [C,N], colors
    [C,N,D], radii [C,N,2], depths [C,N]. Returns (render [C,H,W,D], alpha [C,H,W], and what
    the backward reads: tile_offsets, flatten_ids, pairs, T and the index of each pixel's last
    blend (from its tile's list start, −1: none), tile by tile)."""
    _init()
    C, N, D = colors.shape
    tiles_x = (width + TILE - 1) // TILE
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    offsets, flats, packed, total = [], [], [], 0
    for cam in range(C):
        off, flat, pairs = bin_gaussians(means2d[cam], conics[cam], opacities[cam], colors[cam], radii[cam],
                                         depths[cam], width, height, base=cam * N)
        offsets.append(off if cam == 0 else off[1:] + total)
        flats.append(flat)
        packed.append(pairs)
        total += flat.size
    tile_offsets, flatten_ids, pairs = (x[0] if len(x) == 1 else np.concatenate(x) for x in (offsets, flats, packed))
    # every pixel is written by its tile's task
    render = np.empty((C, height, width, D), np.float32)
    A = np.empty((C, height, width), np.float32)
    T = np.empty((C * n_tiles, TILE, TILE), np.float32)
    last = np.empty((C * n_tiles, TILE, TILE), np.float32)
    common = (view(tile_offsets), view(flatten_ids), view(pairs, pair_vec), view(colors.reshape(C * N, D)))
    outs = (view(render), view(A), view(T, _raster.tile_mat), view(last, _raster.tile_mat))
    counters = np.zeros(D, np.int32)  # one per channel group: tiles taken
    for channels in _channel_groups(D):
        w_next = view(counters[channels[0]:channels[0] + 1])

        def run(_slot, channels=channels, w_next=w_next):
            _raster.forward(*common, channels, tiles_x, n_tiles, width, height, w_next, *outs)

        if total:
            on_all_threads(run, C * n_tiles)
    if not total:
        render[:] = 0.0
        A[:] = 0.0
        T[:] = 1.0
        last[:] = -1.0
    return render, A, (tile_offsets, flatten_ids, pairs, T, last)


def _composite_vjp(colors, saved, width, height, v_render, v_alpha, absgrad):
    """The compositing's gradients, numpy: (v_means2d [C,N,2], v_conics [C,N,3], v_opacities
    [C,N], v_colors [C,N,D], and with absgrad Σ|per-pixel v_means2d| [C,N,2], else None)."""
    tile_offsets, flatten_ids, pairs, T, last = saved
    C, N, D = colors.shape
    tiles_x = (width + TILE - 1) // TILE
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    common = (view(tile_offsets), view(flatten_ids), view(pairs, pair_vec), view(colors.reshape(C * N, D)))
    pixels = (view(T, _raster.tile_mat), view(last, _raster.tile_mat), view(v_render), view(v_alpha))
    # per-thread gradient buffers (tiles on different threads share Gaussians), one array so
    # that zeroing and the final sum are one op each; a Gaussian's gradients share a row, so a
    # tile's update touches one cache line, not four:
    # [thread, C·N, (means2d 2, conics 3, opacity 1, colours D[, |means2d| 2])]
    buf = np.zeros((_warp.NUM_THREADS, C * N, 6 + D + 2 * absgrad), np.float32)
    w_bufs = [(view(b[:, 0:2], dtype=wp.vec2), view(b[:, 2:5], dtype=wp.vec3), view(b[:, 5]), view(b[:, 6:6 + D]),
               view(b[:, 6 + D:] if absgrad else b[:, 0:2], dtype=wp.vec2)) for b in buf]
    used = 1
    counters = np.zeros(D, np.int32)
    for channels in _channel_groups(D):
        w_next = view(counters[channels[0]:channels[0] + 1])
        alpha_weight = 1.0 if channels[0] == 0 else 0.0

        def run(slot, channels=channels, w_next=w_next, alpha_weight=alpha_weight):
            _raster.backward(*common, channels, tiles_x, n_tiles, width, height, w_next,
                             *pixels, alpha_weight, w_bufs[slot], absgrad)

        used = max(used, len(on_all_threads(run, C * n_tiles)))
    for slot in range(1, used):  # into the first buffer
        np.add(buf[0], buf[slot], out=buf[0])
    total = buf[0]
    return (total[:, 0:2].reshape(C, N, 2), total[:, 2:5].reshape(C, N, 3), total[:, 5].reshape(C, N),
            total[:, 6:6 + D].reshape(C, N, D), total[:, 6 + D:].reshape(C, N, 2) if absgrad else None)


# ---------------------------------------------------------------------------------------------
# autograd functions (imported only with torch)


def _autograd():
    """The two autograd functions, defined on first use so that numpy callers never import
    torch."""
    global _AUTOGRAD
    if _AUTOGRAD is not None:
        return _AUTOGRAD
    import torch

    def tensor(a):
        return torch.from_numpy(a)

    class Projection(torch.autograd.Function):
        """(means, quats, scales | covars) -> (means2d, conics, depths, radii), all cameras."""

        @staticmethod
        def forward(ctx, means, quats, scales, covars, opacities, viewmats, Ks, width, height, eps2d, near, far):
            geo = [None if t is None else _np(t) for t in (means, quats, scales, covars)]
            cams = (_np(viewmats), _np(Ks))
            outs = _project_all(*geo, _np(opacities), *cams, width, height, eps2d, near, far)
            ctx.geo, ctx.cams, ctx.outs = geo, cams, outs
            ctx.set_materialize_grads(False)  # unused outputs get None, not zeros torch fills
            ctx.args = (width, height, eps2d, near)
            outs = tuple(tensor(o) for o in outs)
            ctx.mark_non_differentiable(outs[3])
            return outs

        @staticmethod
        def backward(ctx, v_means2d, v_conics, v_depths, _v_radii):
            _, conics, _, radii = ctx.outs
            # strided views are fine (the composite's gradients come as columns of one buffer),
            # as long as each row's components are adjacent
            grads = [np.zeros(o.shape, np.float32) if v is None else v.numpy() if v.stride(-1) == 1 else _np(v)
                     for v, o in zip((v_means2d, v_conics, v_depths), (conics[..., :2], conics, conics[..., 0]))]
            *vjp, v_views = _project.project_vjp(*ctx.geo, *ctx.cams, *ctx.args, conics, radii, *grads,
                                                 want_views=ctx.needs_input_grad[5])
            v_views = None if v_views is None else tensor(v_views)
            vjp = [tensor(g) for g in vjp]
            if ctx.geo[3] is None:
                v_means, v_quats, v_scales = vjp
                return v_means, v_quats, v_scales, None, None, v_views, None, None, None, None, None, None
            v_means, v_covars = vjp
            return v_means, None, None, v_covars, None, v_views, None, None, None, None, None, None

    class Composite(torch.autograd.Function):
        @staticmethod
        def forward(ctx, means2d, conics, opacities, colors, radii, depths, width, height, absgrad):
            cols = _np(colors)
            render, A, saved = _composite_all(_np(means2d), _np(conics), _np(opacities), cols, _np(radii),
                                              _np(depths), width, height)
            ctx.cols, ctx.saved, ctx.dims = cols, saved, (width, height)
            ctx.absgrad = means2d if absgrad else None
            ctx.set_materialize_grads(False)
            tile_offsets, flatten_ids = tensor(saved[0]), tensor(saved[1])
            ctx.mark_non_differentiable(tile_offsets, flatten_ids)
            return tensor(render), tensor(A)[..., None], tile_offsets, flatten_ids

        @staticmethod
        def backward(ctx, v_render, v_alphas, _v_off, _v_flat):
            width, height = ctx.dims
            C, N, D = ctx.cols.shape
            if ctx.saved[1].size == 0:
                grads = [np.zeros(shape, np.float32) for shape in ((C, N, 2), (C, N, 3), (C, N), (C, N, D))]
                absgrad = np.zeros((C, N, 2), np.float32)
            else:
                v_render = np.zeros((C, height, width, D), np.float32) if v_render is None else _np(v_render)
                v_alpha = np.zeros((C, height, width), np.float32) if v_alphas is None else _np(v_alphas[..., 0])
                *grads, absgrad = _composite_vjp(ctx.cols, ctx.saved, width, height, v_render, v_alpha,
                                                 ctx.absgrad is not None)
            if ctx.absgrad is not None:  # where gsplat leaves it: an attribute of the means2d tensor
                ctx.absgrad.absgrad = tensor(absgrad)
            return (*(tensor(g) for g in grads), None, None, None, None, None)

    _AUTOGRAD = (Projection, Composite)
    return _AUTOGRAD


_AUTOGRAD = None


# ---------------------------------------------------------------------------------------------
# public entry point


def rasterization(
    means,
    quats,
    scales,
    opacities,
    colors,
    viewmats,
    Ks,
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
    backgrounds=None,
    render_mode: str = "RGB",
    covars=None,
    sh_degree: int | None = None,
    absgrad: bool = False,
):
    """Render 3D Gaussians to C images: gsplat's `rasterization` for classic 3DGS, on the CPU.

    Differentiable with respect to means, quats, scales, covars, opacities, colors,
    backgrounds and viewmats (not Ks). All tensors float32 on the CPU; or all numpy float32
    arrays, for rendering without torch: then the outputs and meta are numpy arrays too (no
    gradients, and this never imports torch).

    Args:
        means: Gaussian centres, world space. [N, 3]
        quats: rotations, w,x,y,z, any non-zero norm (normalised here). [N, 4]
        scales: standard deviations along the rotated axes, linear. [N, 3]
        opacities: in [0, 1]. [N]
        colors: per-Gaussian features, any D >= 1; or per camera. [N, D] or [C, N, D].
            With sh_degree: spherical-harmonic coefficients. [N, K, 3] or [C, N, K, 3]
        viewmats: world-to-camera matrices (OpenCV: x right, y down, z forward). [C, 4, 4]
        Ks: pinhole intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; pixel centres at +0.5. [C, 3, 3]
        width, height: image size in pixels.
        near_plane, far_plane: Gaussians with camera depth outside [near, far] are dropped.
        eps2d: added to the 2D covariance's diagonal (pixels²), a low-pass filter.
        backgrounds: composited behind the Gaussians with the remaining transmittance. [C, D]
        render_mode: "RGB" (colors), "D" (accumulated depth Σ wᵢ zᵢ), "ED" (expected depth,
            D / alpha), "RGB+D", "RGB+ED" (depth appended as the last channel).
        covars: covariances instead of quats and scales: full, or gsplat's packed upper
            triangle (xx, xy, xz, yy, yz, zz). [N, 3, 3] or [N, 6]
        sh_degree: None, or 0-3: colors are SH coefficients (K ≥ (sh_degree + 1)²),
            evaluated per camera at the direction from its centre to each mean, + 0.5 and
            clamped at 0, as gsplat does (`splat_cpu.sh`).
        absgrad: also sum each pixel's |dL/d means2d| per component, as gsplat does for
            AbsGS's densification (Ye et al. 2024): after backward, `meta["means2d"].absgrad`
            [C, N, 2]. Gradients that cancel between pixels, as across a stripe, still count.
            With more than 4 channels it is summed per group of 4.

    Returns:
        render_colors: [C, height, width, X], X = D, 1 or D + 1 by render_mode.
        render_alphas: [C, height, width, 1], 1 − final transmittance.
        meta: dict with
            radii [C, N, 2] int32 (0 for dropped Gaussians), means2d [C, N, 2] (retain_grad()
            gives screen-space gradients), depths [C, N], conics [C, N, 3] (upper triangle of
            the inverse 2D covariance), opacities [C, N], tile_size 16, tile_width, tile_height,
            isect_offsets [C, tile_height, tile_width] int32 (start of each tile's list),
            flatten_ids [n_isects] int32 (camera·N + Gaussian, front to back per tile),
            width, height, n_cameras.

    Per pixel, Gaussians blend front to back: σ = ½ dᵀ conic d, α = min(0.99, o·e^(−σ)),
    blends with α < 1/255 skipped, and the walk stops, without the Gaussian that would take the
    transmittance to 1e-4 or below. Exactly the pixels with α ≥ 1/255 are considered: gsplat's
    opacity-aware 3.33σ extent bounds them, so no tile boundary truncates a Gaussian. As in
    3DGS, α is capped at 0.99 (gsplat 1.x caps at 0.999). `splat_cpu.reference` holds the same
    semantics as plain torch.

    Renders are deterministic. With several threads, gradients can differ in their last bits
    from run to run: threads take tiles as they free up and sum their own partial gradients,
    much as gsplat's atomics do on the GPU.
    """
    C, N, D = _validate(means, quats, scales, opacities, colors, viewmats, Ks, width, height,
                        near_plane, far_plane, eps2d, backgrounds, render_mode, covars, sh_degree)
    numpy = isinstance(means, np.ndarray)
    if numpy:
        xp = np
        cat = (lambda xs: np.concatenate(xs, -1))
    else:
        import torch as xp

        cat = (lambda xs: xp.cat(xs, -1))
    if covars is not None:
        quats = scales = None
        if covars.shape[-1] == 6:
            xx, xy, xz, yy, yz, zz = (covars[:, k] for k in range(6))
            covars = xp.stack([xx, xy, xz, xy, yy, yz, xz, yz, zz], -1).reshape(N, 3, 3)
    args = (width, height, float(eps2d), float(near_plane), float(far_plane))
    if numpy:
        means2d, conics, depths, radii = _project_all(*(None if t is None else _np(t) for t in (means, quats, scales, covars)),
                                                      _np(opacities), _np(viewmats), _np(Ks), *args)
    else:
        Projection, Composite = _autograd()
        means2d, conics, depths, radii = Projection.apply(means, quats, scales, covars, opacities, viewmats, Ks, *args)
    if sh_degree is not None:
        colors = sh_colors(sh_degree, means, colors, viewmats)
    elif colors.ndim == 2:
        # a view for one camera: expand's backward would copy
        colors = colors[None] if C == 1 else (np.broadcast_to(colors, (C, N, D)) if numpy else colors.expand(C, N, D))
    if render_mode in ("D", "ED"):
        colors = depths[..., None]
    elif render_mode in ("RGB+D", "RGB+ED"):
        colors = cat([colors, depths[..., None]])
    opac = opacities[None] if C == 1 else (np.broadcast_to(opacities, (C, N)) if numpy else opacities.expand(C, N))
    if numpy:
        render, alphas, saved = _composite_all(means2d, conics, _np(opac), _np(colors), radii, depths, width, height)
        alphas, tile_offsets, flatten_ids = alphas[..., None], saved[0], saved[1]
    else:
        render, alphas, tile_offsets, flatten_ids = Composite.apply(means2d, conics, opac, colors, radii, depths,
                                                                    width, height, bool(absgrad))
    if backgrounds is not None and render_mode not in ("D", "ED"):
        bg = backgrounds
        if render_mode != "RGB":
            bg = cat([bg, bg[:, :1] * 0])
        render = render + bg[:, None, None, :] * (1.0 - alphas)
    if render_mode in ("ED", "RGB+ED"):
        floor = np.maximum(alphas, 1e-10) if numpy else alphas.clamp(min=1e-10)
        render = cat([render[..., :-1], render[..., -1:] / floor])
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    meta = {
        "radii": radii,
        "means2d": means2d,
        "depths": depths,
        "conics": conics,
        "opacities": opac,
        "tile_size": TILE,
        "tile_width": tiles_x,
        "tile_height": tiles_y,
        "isect_offsets": tile_offsets[:-1].reshape(C, tiles_y, tiles_x),
        "flatten_ids": flatten_ids,
        "width": width,
        "height": height,
        "n_cameras": C,
    }
    return render, alphas, meta
