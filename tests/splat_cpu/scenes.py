"""Small random scenes for the rasterizer tests: Gaussians around the origin, cameras looking
at it (OpenCV axes: x right, y down, z forward)."""

from __future__ import annotations

import math

import torch


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, -1.0, 0.0)) -> torch.Tensor:
    """World-to-camera 4x4 for a camera at `eye` looking at `target`."""
    eye, target, up = (torch.tensor(v, dtype=torch.float32) for v in (eye, target, up))
    z = target - eye
    z = z / z.norm()
    x = torch.linalg.cross(z, up)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])
    view = torch.eye(4)
    view[:3, :3] = R
    view[:3, 3] = -R @ eye
    return view


def cameras(C: int, width: int, height: int, dist: float = 3.0, f: float | None = None):
    f = f if f is not None else 1.2 * max(width, height)
    views = torch.stack([
        look_at((dist * math.sin(2 * math.pi * c / C), 0.3 * c, -dist * math.cos(2 * math.pi * c / C)))
        for c in range(C)
    ])
    K = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    return views, K.expand(C, 3, 3).contiguous()


def gaussians(N: int, D: int = 3, seed: int = 0, spread: float = 0.5, log_scale: float = -3.0):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(N, 3, generator=g) * 2 - 1) * spread
    quats = torch.randn(N, 4, generator=g)
    scales = torch.exp(torch.randn(N, 3, generator=g) * 0.5 + log_scale)
    opacities = torch.rand(N, generator=g) * 0.9 + 0.05
    colors = torch.rand(N, D, generator=g)
    return means, quats, scales, opacities, colors
