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

from avatar.fit.losses import SSIM_C1, SSIM_C2, on_rows, ssim_window


def _kernels():
    import warp as wp

    from splat_cpu import KERNEL_OPTIONS

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def ssim_map(M: wp.array3d(dtype=float), c1: float, c2: float, scale: float, first: int,
                 s_rows: wp.array(dtype=float), partials: wp.array3d(dtype=float)):
        # one image row y: the sum of S over it, and scale · (∂S/∂M_x, ∂S/∂M_xx, ∂S/∂M_xy) at each
        # of its values. M (5, H, W·C) holds the blurred moments x, y, x², y², xy, and partials
        # (3, H, W·C) the three partials, each as the images are laid out (a row's pixels and
        # their channels in turn)
        y = first + wp.tid()
        total = float(0.0)
        for i in range(M.shape[2]):
            mx = M[0, y, i]
            my = M[1, y, i]
            exx = M[2, y, i]
            eyy = M[3, y, i]
            exy = M[4, y, i]
            a1 = 2.0 * mx * my + c1
            a2 = 2.0 * (exy - mx * my) + c2
            b1 = mx * mx + my * my + c1
            b2 = (exx - mx * mx) + (eyy - my * my) + c2
            inv = 1.0 / (b1 * b2)
            s = a1 * a2 * inv
            total = total + s
            partials[0, y, i] = scale * (2.0 * my * (a2 - a1) * inv - 2.0 * mx * s * (b2 - b1) * inv)
            partials[1, y, i] = scale * (-s / b2)
            partials[2, y, i] = scale * (2.0 * a1 * inv)
        s_rows[y] = total

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def combine(Q: wp.array3d(dtype=float), a: wp.array2d(dtype=float), b: wp.array2d(dtype=float), g_out: float,
                first: int, grad: wp.array2d(dtype=float)):
        # dL/dx = g_out (Q_x + 2 x Q_xx + y Q_xy), one image row (H, W·C) per task
        y = first + wp.tid()
        for i in range(a.shape[1]):
            grad[y, i] = g_out * (Q[0, y, i] + 2.0 * a[y, i] * Q[1, y, i] + b[y, i] * Q[2, y, i])

    return ssim_map, combine


def _blur(images: np.ndarray) -> np.ndarray:
    """Each (H, W, C) image of (K, H, W, C) blurred by the window, zero padded: OpenCV's
    separable filter, one call an image (a quarter of the time of torch's two depthwise
    convolutions here, and the images stay as they are laid out)."""
    import cv2

    g = ssim_window().numpy()
    out = np.empty_like(images)
    for k in range(len(images)):
        cv2.sepFilter2D(images[k], -1, g, g, dst=out[k], borderType=cv2.BORDER_CONSTANT)
    return out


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
        a = image.detach().float().contiguous()  # (H, W, C), as the images are: no transposes
        b = target.detach().float().contiguous()
        moments = np.empty((5, H, W, C), np.float32)
        x, y = a.numpy(), b.numpy()
        moments[0], moments[1] = x, y
        np.multiply(x, x, out=moments[2])
        np.multiply(y, y, out=moments[3])
        np.multiply(x, y, out=moments[4])
        M = torch.from_numpy(_blur(moments)).view(5, H, W * C)
        s_rows = torch.empty(H)
        partials = torch.empty(3, H, W * C)
        on_rows(_Ssim.kernels[0], H, [wp.from_torch(M), SSIM_C1, SSIM_C2, 1.0 / a.numel(), None,
                                       wp.from_torch(s_rows), wp.from_torch(partials)])
        ctx.save_for_backward(a, b, partials)
        return s_rows.sum() / a.numel()

    @staticmethod
    def backward(ctx, g_out):
        import warp as wp

        a, b, partials = ctx.saved_tensors
        H, W, C = a.shape
        Q = torch.from_numpy(_blur(partials.view(3, H, W, C).numpy())).view(3, H, W * C)
        grad = torch.empty_like(a)
        on_rows(_Ssim.kernels[1], H, [wp.from_torch(Q), wp.from_torch(a.view(H, W * C)),
                                       wp.from_torch(b.view(H, W * C)), float(g_out), None,
                                       wp.from_torch(grad.view(H, W * C))])
        return grad, None


def fast_ssim(image: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean SSIM of an image (H, W, C) float32 against a target of the same shape, which gets
    no gradient: `avatar.fit.losses.ssim` of the two, in kernels (module docstring)."""
    if image.shape != target.shape or image.ndim != 3:
        raise ValueError(f"fast_ssim: expected two (H, W, C) images, got {tuple(image.shape)} and {tuple(target.shape)}")
    return _Ssim.apply(image, target)
