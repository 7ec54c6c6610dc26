"""SSIM of one image against a fixed target in warp kernels, forward and hand-written backward.

The same SSIM as `avatar.fit.losses.ssim` (Gaussian window 11, σ 1.5, zero padding, C1 = 0.01²,
C2 = 0.03², the mean over pixels and channels), which stays as its torch reference. In torch
the map's autograd took about 24 ms of a 165 ms fitting iteration on one 416 × 306 view:
two depthwise convolutions each way and some thirty image-sized element-wise ops.

With raw moments m = (E[x], E[x²], E[xy]) of the image x (the target y only enters as
constants), S is a function of the blurred moments M = G * m at each pixel, so

    dL/dx(p) = (G * ∂S/∂M_x)(p) + 2 x(p) (G * ∂S/∂M_xx)(p) + y(p) (G * ∂S/∂M_xy)(p),

G's zero-padded blur being its own adjoint (the window is symmetric). OpenCV's separable
filter blurs; one kernel evaluates S and its three partials at every pixel, another combines
the blurred partials, each taking bands of rows on all threads.
"""

from __future__ import annotations

import numpy as np
import torch

from avatar.fit.losses import SSIM_C1, SSIM_C2, ssim_window


def _kernels():
    import warp as wp

    from splat_cpu import KERNEL_OPTIONS

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def ssim_map(M: wp.array3d(dtype=float), channels: int, c1: float, c2: float, scale: float, first: int,
                 s_out: wp.array2d(dtype=float), partials: wp.array3d(dtype=float)):
        # one row (channel c, image row y) of S and scale · (∂S/∂M_x, ∂S/∂M_xx, ∂S/∂M_xy);
        # M holds the blurred moments x, y, x², y², xy as planes of `channels` each
        row = first + wp.tid()
        c = row // M.shape[1]
        y = row - c * M.shape[1]
        for x in range(M.shape[2]):
            mx = M[c, y, x]
            my = M[channels + c, y, x]
            exx = M[2 * channels + c, y, x]
            eyy = M[3 * channels + c, y, x]
            exy = M[4 * channels + c, y, x]
            a1 = 2.0 * mx * my + c1
            a2 = 2.0 * (exy - mx * my) + c2
            b1 = mx * mx + my * my + c1
            b2 = (exx - mx * mx) + (eyy - my * my) + c2
            inv = 1.0 / (b1 * b2)
            s = a1 * a2 * inv
            s_out[row, x] = s
            partials[c, y, x] = scale * (2.0 * my * (a2 - a1) * inv - 2.0 * mx * s * (b2 - b1) * inv)
            partials[channels + c, y, x] = scale * (-s / b2)
            partials[2 * channels + c, y, x] = scale * (2.0 * a1 * inv)

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def combine(Q: wp.array3d(dtype=float), a: wp.array3d(dtype=float), b: wp.array3d(dtype=float), channels: int,
                g_out: float, first: int, grad: wp.array3d(dtype=float)):
        # dL/dx = g_out (Q_x + 2 x Q_xx + y Q_xy), one row (channel, image row) per task
        row = first + wp.tid()
        c = row // a.shape[1]
        y = row - c * a.shape[1]
        for x in range(a.shape[2]):
            grad[c, y, x] = g_out * (Q[c, y, x] + 2.0 * a[c, y, x] * Q[channels + c, y, x]
                                     + b[c, y, x] * Q[2 * channels + c, y, x])

    return ssim_map, combine


def _blur(planes: torch.Tensor) -> torch.Tensor:
    """Each plane of (K, H, W) blurred by the window, zero padded (OpenCV's separable filter:
    a quarter of the time of torch's two depthwise convolutions here)."""
    import cv2

    g = ssim_window().numpy()
    src = planes.numpy()
    out = np.empty_like(src)
    for k in range(len(src)):
        cv2.sepFilter2D(src[k], -1, g, g, dst=out[k], borderType=cv2.BORDER_CONSTANT)
    return torch.from_numpy(out)


def _on_rows(kernel, height: int, inputs) -> None:
    """kernel launched over `height` rows, a band of rows per thread (its `first` argument is
    spliced in at the place None holds in inputs)."""
    import warp as wp

    from splat_cpu import on_all_threads, thread_ranges

    ranges = thread_ranges(height)
    at = inputs.index(None)

    def run(slot):
        lo, hi = ranges[slot]
        args = list(inputs)
        args[at] = lo
        wp.launch(kernel, dim=hi - lo, inputs=args, device="cpu")

    on_all_threads(run, len(ranges))


class _Ssim(torch.autograd.Function):
    kernels = None

    @staticmethod
    def forward(ctx, image, target):
        import warp as wp

        from splat_cpu import init_warp

        init_warp()
        if _Ssim.kernels is None:
            _Ssim.kernels = _kernels()
        H, W, C = image.shape
        a = image.detach().permute(2, 0, 1).contiguous()  # (C, H, W) planes
        b = target.detach().permute(2, 0, 1).contiguous()
        M = _blur(torch.cat([a, b, a * a, b * b, a * b]))
        s_map = torch.empty(C * H, W)
        partials = torch.empty(3 * C, H, W)
        _on_rows(_Ssim.kernels[0], C * H, [wp.from_torch(M), C, SSIM_C1, SSIM_C2, 1.0 / a.numel(), None,
                                           wp.from_torch(s_map), wp.from_torch(partials)])
        ctx.save_for_backward(a, b, partials)
        return s_map.mean()

    @staticmethod
    def backward(ctx, g_out):
        import warp as wp

        a, b, partials = ctx.saved_tensors
        C, H, W = a.shape
        Q = _blur(partials)
        grad = torch.empty_like(a)
        _on_rows(_Ssim.kernels[1], C * H, [wp.from_torch(Q), wp.from_torch(a), wp.from_torch(b), C, float(g_out),
                                           None, wp.from_torch(grad)])
        return grad.permute(1, 2, 0), None


def fast_ssim(image: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean SSIM of an image (H, W, C) float32 against a target of the same shape, which gets
    no gradient: `avatar.fit.losses.ssim` of the two, in kernels (module docstring)."""
    if image.shape != target.shape or image.ndim != 3:
        raise ValueError(f"fast_ssim: expected two (H, W, C) images, got {tuple(image.shape)} and {tuple(target.shape)}")
    return _Ssim.apply(image, target)
