"""Pure-torch reference of `splat_cpu.rasterization`: the same semantics, written for reading.

Every step is a plain tensor expression and gradients come from torch's autograd, so the fast
warp kernels (and their hand-written backward) are tested against this file. It is dense within
a strip of pixel rows: every pixel of the strip against every Gaussian whose bounding box meets
the strip. That culling cannot change the result (outside its box a Gaussian's alpha is below
1/255 and is skipped anyway); it only keeps memory bounded. Strips are checkpointed, so the
backward pass holds one strip's tensors at a time.

Semantics (classic 3DGS, as gsplat 1.5 defines them):

1. Σ = R(q) diag(s)² R(q)ᵀ with q normalised (or the given covariances).
2. Camera space: μc = Rv μ + tv, Σc = Rv Σ Rvᵀ.
3. EWA: Σ2d = J Σc Jᵀ + eps2d·I, with J the pinhole Jacobian evaluated at the mean clamped to
   1.3× the field of view (gsplat's `persp_proj`); μ2d = K μc / z (not clamped).
4. A Gaussian is kept for a camera when near ≤ z ≤ far, det Σ2d > 0, its opacity ≥ 1/255, and
   its box (radius ⌈e·√Σ2d_ii⌉ per axis, e = min(3.33, √(2 ln(255 o))): the pixels where its
   alpha can reach 1/255) meets the image.
5. Per pixel (centre at +0.5), Gaussians front to back by depth (ties: lower index first):
   σ = ½(a dx² + c dy²) + b dx dy with conic (a, b, c) = Σ2d⁻¹; α = min(0.99, o e^{−σ});
   α < 1/255 is skipped; the walk stops, without that Gaussian, once T(1 − α) ≤ 1e-4.
   C = Σ cᵢ αᵢ Tᵢ + T·background, alpha = 1 − T.
"""

from __future__ import annotations


import torch
from torch.utils.checkpoint import checkpoint

from ._constants import ALPHA_MAX, ALPHA_MIN, EXTENT_MAX, T_MIN, TILE  # noqa: F401 - TILE for readers


def quat_scale_to_covar(quats: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """[N,4] w,x,y,z (any norm) and [N,3] linear scales -> [N,3,3] covariances R S² Rᵀ."""
    w, x, y, z = torch.unbind(quats / quats.norm(dim=-1, keepdim=True), dim=-1)
    R = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(quats.shape[:-1] + (3, 3))
    M = R * scales[..., None, :]
    return M @ M.transpose(-1, -2)


def covar_from_6(covars6: torch.Tensor) -> torch.Tensor:
    """gsplat's packed upper triangle [N,6] (xx, xy, xz, yy, yz, zz) -> [N,3,3]."""
    xx, xy, xz, yy, yz, zz = torch.unbind(covars6, dim=-1)
    return torch.stack([xx, xy, xz, xy, yy, yz, xz, yz, zz], dim=-1).reshape(
        covars6.shape[:-1] + (3, 3)
    )


def project(means, covars, viewmats, Ks, width, height, opacities, near_plane, far_plane, eps2d):
    """Steps 2-4 for C cameras.

    Returns radii [C,N,2] int32, means2d [C,N,2], depths [C,N], conics [C,N,3] (a, b, c).
    """
    R, t = viewmats[:, None, :3, :3], viewmats[:, None, :3, 3]
    mc = (R @ means[None, :, :, None])[..., 0] + t  # [C,N,3]
    cc = R @ covars[None] @ R.transpose(-1, -2)  # [C,N,3,3]
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    tx, ty, tz = torch.unbind(mc, dim=-1)
    # The Jacobian is taken at the mean clamped to 1.3x the field of view, so Gaussians far off
    # screen do not blow up into huge splats (gsplat's persp_proj).
    lim_x_pos = (width - cx) / fx + 0.3 * (0.5 * width / fx)
    lim_x_neg = cx / fx + 0.3 * (0.5 * width / fx)
    lim_y_pos = (height - cy) / fy + 0.3 * (0.5 * height / fy)
    lim_y_neg = cy / fy + 0.3 * (0.5 * height / fy)
    jx = tz * torch.minimum(torch.maximum(tx / tz, -lim_x_neg), lim_x_pos)
    jy = tz * torch.minimum(torch.maximum(ty / tz, -lim_y_neg), lim_y_pos)
    zero = torch.zeros_like(tz)
    J = torch.stack(
        [fx / tz, zero, -fx * jx / (tz * tz), zero, fy / tz, -fy * jy / (tz * tz)], dim=-1
    ).reshape(mc.shape[:-1] + (2, 3))
    cov2d = J @ cc @ J.transpose(-1, -2)
    a = cov2d[..., 0, 0] + eps2d
    b = 0.5 * (cov2d[..., 0, 1] + cov2d[..., 1, 0])
    c = cov2d[..., 1, 1] + eps2d
    det = a * c - b * b
    conics = torch.stack([c, -b, a], dim=-1) / det[..., None]
    means2d = torch.stack([fx * tx / tz + cx, fy * ty / tz + cy], dim=-1)

    op = opacities.expand(tz.shape)
    extent = torch.sqrt(2.0 * torch.log(op.clamp(min=ALPHA_MIN) / ALPHA_MIN)).clamp(max=EXTENT_MAX)
    rx = torch.ceil(extent * torch.sqrt(a.clamp(min=0)))
    ry = torch.ceil(extent * torch.sqrt(c.clamp(min=0)))
    mx, my = means2d[..., 0], means2d[..., 1]
    valid = (
        (tz >= near_plane) & (tz <= far_plane) & (det > 0) & (op >= ALPHA_MIN)
        & (mx + rx > 0) & (mx - rx < width) & (my + ry > 0) & (my - ry < height)
    )
    radii = torch.stack([rx, ry], dim=-1) * valid[..., None]
    return radii.detach().to(torch.int32), means2d, tz, conics


def _composite_strip(y0, y1, means2d, conics, opacities, colors, width):
    """Front-to-back compositing of pixel rows y0..y1-1 against Gaussians already depth-sorted."""
    ys, xs = torch.meshgrid(
        torch.arange(y0, y1, dtype=means2d.dtype) + 0.5,
        torch.arange(width, dtype=means2d.dtype) + 0.5,
        indexing="ij",
    )
    dx = xs.reshape(-1, 1) - means2d[None, :, 0]  # [P,M]
    dy = ys.reshape(-1, 1) - means2d[None, :, 1]
    a, b, c = conics[:, 0], conics[:, 1], conics[:, 2]
    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    alpha = torch.clamp(opacities * torch.exp(-sigma), max=ALPHA_MAX)
    alpha = torch.where((sigma >= 0) & (alpha >= ALPHA_MIN), alpha, torch.zeros_like(alpha))
    # T after each Gaussian; since skipped ones multiply by 1, T is monotone, so "stop once T
    # would fall to 1e-4" is exactly "keep while the inclusive product stays above 1e-4".
    t_incl = torch.cumprod(1.0 - alpha, dim=1)
    t_excl = torch.cat([torch.ones_like(t_incl[:, :1]), t_incl[:, :-1]], dim=1)
    weights = alpha * t_excl * (t_incl > T_MIN)
    rgb = weights @ colors  # [P,D]
    acc = weights.sum(dim=1, keepdim=True)
    return torch.cat([rgb, acc], dim=1)


def composite(means2d, conics, opacities, colors, depths, radii, width, height, strip=16):
    """Step 5 for one camera, without background. Returns colours [H,W,D] and alphas [H,W,1]."""
    D = colors.shape[-1]
    valid = (radii > 0).all(dim=-1)
    # stable sort by depth: equal depths keep index order, as in the tile kernels
    order = torch.argsort(depths.detach(), stable=True)
    order = order[valid[order]]
    out = []
    for y0 in range(0, height, strip):
        y1 = min(y0 + strip, height)
        my, ry = means2d[order, 1].detach(), radii[order, 1]
        sel = order[(my + ry > y0) & (my - ry < y1)]
        if sel.numel() == 0:
            out.append(means2d.new_zeros((y1 - y0) * width, D + 1))
            continue
        args = (y0, y1, means2d[sel], conics[sel], opacities[sel], colors[sel], width)
        if torch.is_grad_enabled():
            out.append(checkpoint(_composite_strip, *args, use_reentrant=False))
        else:
            out.append(_composite_strip(*args))
    img = torch.cat(out, dim=0).reshape(height, width, D + 1)
    return img[..., :D], img[..., D:]


def rasterization(
    means, quats, scales, opacities, colors, viewmats, Ks, width, height,
    near_plane=0.01, far_plane=1e10, eps2d=0.3, backgrounds=None, render_mode="RGB", covars=None,
    sh_degree=None,
):
    """Same arguments and outputs as `splat_cpu.rasterization` (meta holds radii, means2d,
    depths, conics only). Accepts float32 or float64."""
    if covars is None:
        cov3 = quat_scale_to_covar(quats, scales)
    elif covars.shape[-1] == 6:
        cov3 = covar_from_6(covars)
    else:
        cov3 = covars
    C = viewmats.shape[0]
    radii, means2d, depths, conics = project(
        means, cov3, viewmats, Ks, width, height, opacities, near_plane, far_plane, eps2d
    )
    if sh_degree is not None:
        from .sh import sh_colors

        colors = sh_colors(sh_degree, means, colors, viewmats)
    elif colors.dim() == 2:
        colors = colors.expand(C, -1, -1)
    if render_mode in ("D", "ED"):
        colors = depths[..., None]
    elif render_mode in ("RGB+D", "RGB+ED"):
        colors = torch.cat([colors, depths[..., None]], dim=-1)
    renders, alphas = [], []
    for cam in range(C):
        rgb, acc = composite(
            means2d[cam], conics[cam], opacities, colors[cam], depths[cam], radii[cam],
            width, height,
        )
        renders.append(rgb)
        alphas.append(acc)
    render_colors, render_alphas = torch.stack(renders), torch.stack(alphas)
    if backgrounds is not None and render_mode not in ("D", "ED"):
        bg = backgrounds
        if render_mode in ("RGB+D", "RGB+ED"):
            bg = torch.cat([bg, bg.new_zeros(C, 1)], dim=-1)
        render_colors = render_colors + bg[:, None, None, :] * (1.0 - render_alphas)
    if render_mode in ("ED", "RGB+ED"):
        render_colors = torch.cat(
            [render_colors[..., :-1], render_colors[..., -1:] / render_alphas.clamp(min=1e-10)],
            dim=-1,
        )
    meta = {"radii": radii, "means2d": means2d, "depths": depths, "conics": conics}
    return render_colors, render_alphas, meta
