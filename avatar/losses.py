"""Losses for fitting Gaussian avatars, as 3DGS-Avatar defines them (weights in its configs:
rgb 1, mask 0.1, isopos 1, isocov 100; skinning 10 for the first 1k iterations, then 0.1).

LPIPS, which 3DGS-Avatar also reports, needs network weights that would have to be
downloaded; it is out of reach offline and not provided.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def rgb_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference of images (H, W, 3)."""
    return (pred - target).abs().mean()


def mask_l1(alpha: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference between the rendered alpha and the (0/1) mask, (H, W)."""
    return (alpha - mask.to(alpha.dtype)).abs().mean()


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
                             neighbours: torch.Tensor) -> torch.Tensor:
    """AIAP: L1 between each point's distances to its canonical neighbours before and after
    deformation. (N, C) points (C = 3 for positions, 6 for covariances), (N, k) neighbours."""
    # index_select's backward is an index_add, several times faster than advanced indexing's
    # accumulating index_put on these sizes
    flat = neighbours.reshape(-1)

    def spread(x):
        return (x[:, None] - x.index_select(0, flat).view(*neighbours.shape, x.shape[-1])).norm(dim=-1)

    return (spread(canonical) - spread(deformed)).abs().mean()


def _window(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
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
    g = _window().to(a.dtype)
    moments = torch.cat([x, y, x * x, y * y, x * y], 1)  # (B, 5C, H, W)
    k = moments.shape[1]
    blurred = F.conv2d(F.conv2d(moments, g.view(1, 1, 1, 11).expand(k, 1, 1, 11), padding=(0, 5), groups=k),
                       g.view(1, 1, 11, 1).expand(k, 1, 11, 1), padding=(5, 0), groups=k)
    mx, my, exx, eyy, exy = blurred.split(C, 1)
    sxx, syy, sxy = exx - mx ** 2, eyy - my ** 2, exy - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx ** 2 + my ** 2 + c1) * (sxx + syy + c2))
    if mask is not None:
        return s.mean(1)[mask.reshape(-1, *mask.shape[-2:])].mean()
    return s.mean()


def psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Peak signal-to-noise ratio in dB of images in [0, 1], over `mask`'s pixels if given."""
    err = (a - b).square()
    mse = err[mask].mean() if mask is not None else err.mean()
    return float(10 * torch.log10(1.0 / mse.clamp(min=1e-12)))
