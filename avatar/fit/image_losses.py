"""The fit's per-pixel losses in one warp kernel each way: the background laid behind the
rendering, the colour L1, the mask L1 and the masked squared error the training curve's PSNR
reports, all in one pass over the views.

The same losses as `avatar.fit.losses.rgb_l1`, `mask_l1` and `psnr` of the rendering over its
background, which stay as their torch reference. In torch they were some thirty image-sized
element-wise ops an iteration, forward and backward (the background's product and sum, the
differences, their absolute values, the trust weights, the means, the masked error), each a
pass over four crops of about 440 x 360 pixels: 2-3 ms apiece on these machines.

The backward needs no saved intermediate: it evaluates each pixel's difference again, and
writes the rendering's and alpha's gradients, the background's part of alpha's included.
"""

import math

import torch

from avatar.fit.losses import on_rows


def _kernels():
    import warp as wp

    from splat_cpu import KERNEL_OPTIONS

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def forward(render: wp.array4d(dtype=float), alpha: wp.array3d(dtype=float), target: wp.array4d(dtype=float),
                mask: wp.array3d(dtype=wp.uint8), weights: wp.array3d(dtype=float), weighted: int, bg: wp.vec3,
                first: int, sums: wp.array2d(dtype=float)):
        # one image row (view v, row y): its sums of |colour difference|, |alpha − mask| (both by
        # the trust weights) and, inside the mask, the squared colour difference and the pixels
        row = first + wp.tid()
        v = row // render.shape[1]
        y = row - v * render.shape[1]
        s_rgb = float(0.0)
        s_mask = float(0.0)
        sse = float(0.0)
        count = float(0.0)
        for x in range(render.shape[2]):
            a = alpha[v, y, x]
            w = float(1.0)
            if weighted != 0:
                w = weights[v, y, x]
            inside = float(mask[v, y, x])
            d0 = render[v, y, x, 0] + bg[0] * (1.0 - a) - target[v, y, x, 0]
            d1 = render[v, y, x, 1] + bg[1] * (1.0 - a) - target[v, y, x, 1]
            d2 = render[v, y, x, 2] + bg[2] * (1.0 - a) - target[v, y, x, 2]
            s_rgb = s_rgb + w * (wp.abs(d0) + wp.abs(d1) + wp.abs(d2))
            s_mask = s_mask + w * wp.abs(a - inside)
            sse = sse + inside * (d0 * d0 + d1 * d1 + d2 * d2)
            count = count + inside
        sums[row, 0] = s_rgb
        sums[row, 1] = s_mask
        sums[row, 2] = sse
        sums[row, 3] = count

    @wp.func
    def sign(d: float):
        return wp.where(d > 0.0, 1.0, wp.where(d < 0.0, -1.0, 0.0))

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def backward(render: wp.array4d(dtype=float), alpha: wp.array3d(dtype=float), target: wp.array4d(dtype=float),
                 mask: wp.array3d(dtype=wp.uint8), weights: wp.array3d(dtype=float), weighted: int, bg: wp.vec3,
                 g_rgb: float, g_mask: float, first: int, v_render: wp.array4d(dtype=float),
                 v_alpha: wp.array3d(dtype=float)):
        row = first + wp.tid()
        v = row // render.shape[1]
        y = row - v * render.shape[1]
        for x in range(render.shape[2]):
            a = alpha[v, y, x]
            w = float(1.0)
            if weighted != 0:
                w = weights[v, y, x]
            gc = g_rgb * w
            v0 = gc * sign(render[v, y, x, 0] + bg[0] * (1.0 - a) - target[v, y, x, 0])
            v1 = gc * sign(render[v, y, x, 1] + bg[1] * (1.0 - a) - target[v, y, x, 1])
            v2 = gc * sign(render[v, y, x, 2] + bg[2] * (1.0 - a) - target[v, y, x, 2])
            v_render[v, y, x, 0] = v0
            v_render[v, y, x, 1] = v1
            v_render[v, y, x, 2] = v2
            # the background shows through 1 − alpha
            v_alpha[v, y, x] = (g_mask * w * sign(a - float(mask[v, y, x]))
                                - (bg[0] * v0 + bg[1] * v1 + bg[2] * v2))

    return forward, backward


class _ImageLosses(torch.autograd.Function):
    kernels = None

    @staticmethod
    def forward(ctx, render, alpha, target, mask, weights, background):
        import warp as wp

        if _ImageLosses.kernels is None:
            _ImageLosses.kernels = _kernels()
        V, H, W, _ = render.shape
        render, alpha, target = (t.detach().float().contiguous() for t in (render, alpha, target))
        mask = mask.contiguous().view(torch.uint8) if mask.dtype == torch.bool else mask.to(torch.uint8).contiguous()
        weighted = weights is not None
        weights = weights.float().contiguous() if weighted else alpha
        common = [wp.from_torch(render), wp.from_torch(alpha), wp.from_torch(target), wp.from_torch(mask),
                  wp.from_torch(weights), int(weighted), wp.vec3(*background)]
        sums = torch.zeros(V * H, 4)
        out = wp.from_torch(sums)
        on_rows(_ImageLosses.kernels[0], V * H, [*common, None, out])
        ctx.save_for_backward(render, alpha, target, mask, weights)
        ctx.weighted, ctx.background = weighted, tuple(background)
        total = sums.sum(0)
        n = V * H * W
        sse, count = total[2], total[3]
        ctx.mark_non_differentiable(sse, count)
        return total[0] / (3 * n), total[1] / n, sse, count

    @staticmethod
    def backward(ctx, g_rgb, g_mask, _g_sse, _g_count):
        import warp as wp

        render, alpha, target, mask, weights = ctx.saved_tensors
        V, H, W, _ = render.shape
        n = V * H * W
        v_render, v_alpha = torch.empty_like(render), torch.empty_like(alpha)
        common = [wp.from_torch(render), wp.from_torch(alpha), wp.from_torch(target), wp.from_torch(mask),
                  wp.from_torch(weights), int(ctx.weighted), wp.vec3(*ctx.background),
                  float(g_rgb) / (3 * n), float(g_mask) / n]
        outs = [wp.from_torch(v_render), wp.from_torch(v_alpha)]
        on_rows(_ImageLosses.kernels[1], V * H, [*common, None, *outs])
        return v_render, v_alpha, None, None, None, None


def image_losses(render: torch.Tensor, alpha: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                 weights: torch.Tensor | None = None, background=(0.0, 0.0, 0.0)):
    """(rgb L1, mask L1, masked PSNR in dB) of renderings (V, H, W, 3) with alpha (V, H, W),
    laid over `background` (3,), against targets (V, H, W, 3) and bool masks (V, H, W); each
    pixel of both L1 terms by `weights` (V, H, W) if given. The two L1 terms are tensors
    that carry gradients to `render` and `alpha`; the PSNR (over the masks' pixels, as
    `losses.psnr`) is a float."""
    from splat_cpu import init_warp

    if render.shape[-1] != 3 or render.shape[:-1] != alpha.shape or target.shape != render.shape \
            or mask.shape != alpha.shape or (weights is not None and weights.shape != alpha.shape):
        raise ValueError(f"image_losses: expected render and target (V, H, W, 3), alpha, mask and weights "
                         f"(V, H, W); got {tuple(render.shape)}, {tuple(target.shape)}, {tuple(alpha.shape)}, "
                         f"{tuple(mask.shape)}, {None if weights is None else tuple(weights.shape)}")
    init_warp()
    rgb, mask_l1, sse, count = _ImageLosses.apply(render, alpha, target, mask, weights,
                                                  tuple(float(c) for c in background))
    mse = float(sse) / max(3 * float(count), 1.0)
    return rgb, mask_l1, 10 * math.log10(1.0 / max(mse, 1e-12))
