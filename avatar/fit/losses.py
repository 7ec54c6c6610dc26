"""Losses for fitting Gaussian avatars, as 3DGS-Avatar defines them (weights in its configs:
rgb 1, mask 0.1, isopos 1, isocov 100; skinning 10 for the first 1k iterations, then 0.1).

LPIPS, which 3DGS-Avatar also reports, needs network weights that would have to be
downloaded; it is out of reach offline and not provided.
"""

import numpy as np
import torch
import torch.nn.functional as F


def rgb_l1(pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Mean absolute difference of images (..., H, W, 3), each pixel by `weights` (..., H, W)
    if given."""
    d = (pred - target).abs()
    return d.mean() if weights is None else (d * weights[..., None]).mean()


def mask_l1(alpha: torch.Tensor, mask: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Mean absolute difference between the rendered alpha and the (0/1) mask, (..., H, W),
    each pixel by `weights` if given."""
    d = (alpha - mask.to(alpha.dtype)).abs()
    return d.mean() if weights is None else (d * weights).mean()


def skinning_mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Squared weight error summed over the 24 joints, averaged over points: (N, 24) each."""
    return (pred - target).square().sum(-1).mean()


def knn(points: np.ndarray | torch.Tensor, k: int = 5) -> torch.Tensor:
    """(N, k) indices of each point's k nearest other points (scipy's cKDTree; O(N log N),
    about 0.1 s for 50k points on these machines)."""
    from scipy.spatial import cKDTree

    p = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    _, idx = cKDTree(p).query(p, k=k + 1)
    return torch.from_numpy(idx[:, 1:].astype(np.int64))


def cov6(cov: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) symmetric -> (N, 6) upper triangle xx, xy, xz, yy, yz, zz."""
    i, j = torch.triu_indices(3, 3)
    return cov[:, i, j]


def as_isometric_as_possible(canonical: torch.Tensor, deformed: torch.Tensor,
                             neighbours: torch.Tensor, rows: slice | None = None) -> torch.Tensor:
    """AIAP: L1 between each point's distances to its canonical neighbours before and after
    deformation, averaged over the (N, k) `neighbours`, or over the pairs of the points `rows`
    (a slice, e.g. every other point) alone. Points (N, 3), or symmetric matrices (N, 3, 3)
    such as covariances, compared by their six upper-triangle entries (`cov6`).

    One warp kernel each way (`_Aiap`): in torch, the gathers, norms and their backward
    (scatters into every neighbour) were the largest part of a fitting iteration's autograd.
    `as_isometric_as_possible_torch` is the same loss in plain torch, the reference."""
    from splat_cpu import init_warp

    if canonical.shape != deformed.shape or canonical.shape[1:] not in ((3,), (3, 3)):
        raise ValueError(f"as_isometric_as_possible: expected two (N, 3) or two (N, 3, 3) tensors, got "
                         f"{tuple(canonical.shape)} and {tuple(deformed.shape)}")
    init_warp()
    start, stop, step = (rows or slice(None)).indices(canonical.shape[0])
    return _Aiap.apply(canonical, deformed, neighbours[start:stop:step], start, step)


def as_isometric_as_possible_torch(canonical: torch.Tensor, deformed: torch.Tensor,
                                   neighbours: torch.Tensor, rows: slice | None = None) -> torch.Tensor:
    """`as_isometric_as_possible` in plain torch."""
    if canonical.dim() == 3:
        canonical, deformed = cov6(canonical), cov6(deformed)
    centres = torch.arange(canonical.shape[0])[rows or slice(None)]
    neighbours = neighbours[centres]
    flat = neighbours.reshape(-1)

    def spread(x):
        return (x[centres, None] - x.index_select(0, flat).view(*neighbours.shape, x.shape[-1])).norm(dim=-1)

    return (spread(canonical) - spread(deformed)).abs().mean()


def on_rows(kernel, rows: int, inputs) -> None:
    """`kernel` launched over `rows` tasks (image rows, chunks of points), a contiguous band of
    them per thread; its `first` argument is spliced in at the place None holds in `inputs`.
    For the fit's loss kernels (here, `fast_ssim`, `image_losses`)."""
    import warp as wp

    from splat_cpu import on_all_threads, thread_ranges

    ranges = thread_ranges(rows)
    at = next(i for i, x in enumerate(inputs) if x is None)  # by identity: arrays compare elementwise

    def run(slot):
        lo, hi = ranges[slot]
        args = list(inputs)
        args[at] = lo
        wp.launch(kernel, dim=hi - lo, inputs=args, device="cpu")

    on_all_threads(run, len(ranges))


_CHUNK = 1024
# which of a flattened row's entries the distances count: a point's 3, a symmetric 3x3 matrix's
# upper triangle (the lower entries repeat it, and their gradients stay 0, as cov6's do)
_COUNTED = {3: (1.0, 1.0, 1.0), 9: (1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0)}


def _aiap_kernels(width: int):
    """(forward, backward, row type) for rows of `width` floats (3 or 9). Rows are typed vectors
    so that a pair's differences and norms compile to straight-line code (a loop over a 2-D
    array's columns took 2-3x as long). (This module has no `from __future__ import
    annotations`: warp reads the kernels' annotations, and `row` is local.)"""
    import warp as wp

    from splat_cpu import KERNEL_OPTIONS

    row = wp.types.vector(length=width, dtype=wp.float32)

    @wp.func
    def norm(d: row, counted: row):
        return wp.sqrt(wp.dot(wp.cw_mul(d, d), counted))

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def forward(a: wp.array(dtype=row), b: wp.array(dtype=row), nb: wp.array2d(dtype=wp.int64), counted: row,
                row0: int, step: int, first: int, partial: wp.array(dtype=wp.float32)):
        # nb's row m holds the neighbours of point row0 + m·step
        chunk = first + wp.tid()
        total = float(0.0)
        for m in range(chunk * _CHUNK, wp.min((chunk + 1) * _CHUNK, nb.shape[0])):
            i = row0 + m * step
            ai = a[i]
            bi = b[i]
            for k in range(nb.shape[1]):
                j = int(nb[m, k])
                total = total + wp.abs(norm(ai - a[j], counted) - norm(bi - b[j], counted))
        partial[chunk] = total

    @wp.kernel(module="unique", module_options=KERNEL_OPTIONS)
    def backward(a: wp.array(dtype=row), b: wp.array(dtype=row), nb: wp.array2d(dtype=wp.int64), counted: row,
                 row0: int, step: int, g: float, first: int, ga: wp.array(dtype=row), gb: wp.array(dtype=row)):
        # a launch runs its chunks in order on one thread, and each thread has gradients of its
        # own (summed after), so the scatters into neighbours need no atomics
        chunk = first + wp.tid()
        for m in range(chunk * _CHUNK, wp.min((chunk + 1) * _CHUNK, nb.shape[0])):
            i = row0 + m * step
            ai = a[i]
            bi = b[i]
            gai = row()
            gbi = row()
            for k in range(nb.shape[1]):
                j = int(nb[m, k])
                da = wp.cw_mul(ai - a[j], counted)
                db = wp.cw_mul(bi - b[j], counted)
                la = wp.sqrt(wp.dot(da, da))
                lb = wp.sqrt(wp.dot(db, db))
                e = la - lb
                s = wp.where(e > 0.0, g, wp.where(e < 0.0, -g, 0.0))
                # a pair at distance 0 has a difference of 0: no branch needed
                va = da * (s / wp.max(la, 1e-30))
                vb = db * (s / wp.max(lb, 1e-30))
                gai = gai + va
                gbi = gbi - vb
                ga[j] = ga[j] - va
                gb[j] = gb[j] + vb
            ga[i] = ga[i] + gai
            gb[i] = gb[i] + gbi

    return forward, backward, row


class _Aiap(torch.autograd.Function):
    kernels = {}

    @staticmethod
    def forward(ctx, canonical, deformed, neighbours, row0, step):
        import warp as wp

        width = 3 if canonical.dim() == 2 else 9
        if width not in _Aiap.kernels:
            _Aiap.kernels[width] = _aiap_kernels(width)
        forward, _, row = _Aiap.kernels[width]
        n = canonical.shape[0]
        a = canonical.detach().reshape(n, width).contiguous()
        b = deformed.detach().reshape(n, width).contiguous()
        nb = neighbours.contiguous()
        chunks = (nb.shape[0] + _CHUNK - 1) // _CHUNK
        partial = torch.zeros(max(chunks, 1))
        on_rows(forward, chunks, [wp.from_torch(a, dtype=row), wp.from_torch(b, dtype=row), wp.from_torch(nb),
                                  row(*_COUNTED[width]), row0, step, None, wp.from_torch(partial)])
        ctx.save_for_backward(a, b, nb)
        ctx.shape, ctx.rows = canonical.shape, (row0, step)
        return partial.sum() / max(nb.numel(), 1)

    @staticmethod
    def backward(ctx, g_out):
        import warp as wp

        from splat_cpu import on_all_threads, thread_ranges

        a, b, nb = ctx.saved_tensors
        width = a.shape[1]
        _, backward, row = _Aiap.kernels[width]
        ranges = thread_ranges((nb.shape[0] + _CHUNK - 1) // _CHUNK)
        grads = torch.zeros(2, len(ranges), *a.shape)
        args = [wp.from_torch(a, dtype=row), wp.from_torch(b, dtype=row), wp.from_torch(nb), row(*_COUNTED[width]),
                *ctx.rows, float(g_out) / max(nb.numel(), 1)]

        def run(slot):
            lo, hi = ranges[slot]
            wp.launch(backward, dim=hi - lo, device="cpu",
                      inputs=[*args, lo, wp.from_torch(grads[0, slot], dtype=row),
                              wp.from_torch(grads[1, slot], dtype=row)])

        on_all_threads(run, len(ranges))
        ga, gb = grads.sum(1)
        return ga.view(ctx.shape), gb.view(ctx.shape), None, None, None


SSIM_C1, SSIM_C2 = 0.01 ** 2, 0.03 ** 2


def ssim_window(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """The 1-D Gaussian whose outer product with itself is SSIM's 2-D window."""
    x = torch.arange(size, dtype=torch.float32) - size // 2
    g = torch.exp(-x ** 2 / (2 * sigma ** 2))
    return g / g.sum()


def ssim(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean SSIM of two images (H, W, C) or batches (B, H, W, C) in [0, 1] (Wang et al. 2004;
    Gaussian window 11, σ 1.5, C1 = 0.01², C2 = 0.03², zero padding as 3DGS computes it); over
    `mask`'s pixels ((H, W) or (B, H, W)) if given.

    The window is separable, so the five local moments are blurred in one pass of a 1×11 and
    one of an 11×1 depthwise convolution: 5.5× fewer operations than the 11×11 window, and
    one call instead of five (the fit's SSIM term went from about 40 % of an iteration)."""
    C = a.shape[-1]
    x, y = a.reshape(-1, *a.shape[-3:]).permute(0, 3, 1, 2), b.reshape(-1, *b.shape[-3:]).permute(0, 3, 1, 2)
    g = ssim_window().to(a.dtype)
    moments = torch.cat([x, y, x * x, y * y, x * y], 1)  # (B, 5C, H, W)
    k = moments.shape[1]
    blurred = F.conv2d(F.conv2d(moments, g.view(1, 1, 1, 11).expand(k, 1, 1, 11), padding=(0, 5), groups=k),
                       g.view(1, 1, 11, 1).expand(k, 1, 11, 1), padding=(5, 0), groups=k)
    mx, my, exx, eyy, exy = blurred.split(C, 1)
    sxx, syy, sxy = exx - mx ** 2, eyy - my ** 2, exy - mx * my
    c1, c2 = SSIM_C1, SSIM_C2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx ** 2 + my ** 2 + c1) * (sxx + syy + c2))
    if mask is not None:
        return s.mean(1)[mask.reshape(-1, *mask.shape[-2:])].mean()
    return s.mean()


def psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Peak signal-to-noise ratio in dB of images in [0, 1], over `mask`'s pixels if given."""
    err = (a - b).square()
    # a product and two sums: gathering the masked pixels took 15 ms of each fitting iteration
    if mask is None:
        mse = err.mean()
    else:  # a mask of the leading dims covers every channel, as err[mask] would
        m = mask[(...,) + (None,) * (err.ndim - mask.ndim)].expand_as(err)
        mse = (err * m).sum() / m.sum()
    return float(10 * torch.log10(1.0 / mse.clamp(min=1e-12)))
