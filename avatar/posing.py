"""Posing an avatar's Gaussians for rendering, in one warp kernel.

Per Gaussian, the same maths as `model.common.blend_skinning` and the lean model's `colors`
(the torch code that fitting differentiates through, and the reference the tests hold this
to):

1. T = Σⱼ wⱼ Aⱼ, the blend of the body's 24 skinning transforms (3 × 4);
2. centre T·[x, 1] + trans, covariance L Lᵀ with L = T[:, :3] · (R S) (positive semi-definite
   by construction);
3. with SH coefficients, colour Σ basis(d)·c + 0.5 clamped at 0, d the unit view direction
   taken back into canonical space by T[:, :3]ᵀ (degree ≤ 1: what the lean model stores).

Rendering needs no gradients, and in torch these are some twenty small ops per frame, each
a pass over every Gaussian (45 ms a frame for 25k Gaussians on the CI machine). Here they
are one pass over sparse skinning weights (see WEIGHT_MIN).
"""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from splat_cpu import KERNEL_OPTIONS

wp.set_module_options(KERNEL_OPTIONS)

# A weight this small moves a Gaussian by at most 24 × 1e-5 of the distance between two
# joints' transforms of it (under 0.1 mm on a body); dropping them leaves 2.4 weights a
# Gaussian on average instead of 24 in a fitted avatar's dense softmax.
WEIGHT_MIN = 1e-5
CHUNK = 512  # Gaussians per warp thread: warp's CPU threads cost too much to spend one each
SH_C0 = wp.constant(0.28209479177387814)
SH_C1 = wp.constant(0.4886025119029199)


@wp.kernel
def _pose(offsets: wp.array(dtype=int), joints: wp.array(dtype=int), weights: wp.array(dtype=float), xyz: wp.array(dtype=wp.vec3), RS: wp.array(dtype=wp.mat33),
          A: wp.array(dtype=wp.mat33), At: wp.array(dtype=wp.vec3), trans: wp.vec3, eye: wp.vec3,
          sh: wp.array3d(dtype=float), n_sh: int, means: wp.array(dtype=wp.vec3), covs: wp.array(dtype=wp.mat33),
          colors: wp.array(dtype=wp.vec3)):
    start = wp.tid() * CHUNK
    stop = wp.min(start + CHUNK, xyz.shape[0])
    for i in range(start, stop):
        M = wp.mat33(0.0)
        t = wp.vec3(0.0)
        for k in range(offsets[i], offsets[i + 1]):
            w = weights[k]
            M = M + w * A[joints[k]]
            t = t + w * At[joints[k]]
        m = M * xyz[i] + t + trans
        means[i] = m
        L = M * RS[i]
        covs[i] = L * wp.transpose(L)
        if n_sh > 0:
            rgb = SH_C0 * wp.vec3(sh[i, 0, 0], sh[i, 0, 1], sh[i, 0, 2])
            if n_sh > 1:
                d = wp.transpose(M) * (m - eye)
                d = d / wp.max(wp.length(d), 1.0e-8)
                for c in range(3):
                    rgb[c] = rgb[c] + SH_C1 * (-d[1] * sh[i, 1, c] + d[2] * sh[i, 2, c] - d[0] * sh[i, 3, c])
            colors[i] = wp.vec3(wp.max(rgb[0] + 0.5, 0.0), wp.max(rgb[1] + 0.5, 0.0), wp.max(rgb[2] + 0.5, 0.0))


class GaussianPoser:
    """Canonical Gaussians made ready to pose, frame after frame, without autograd.

    weights (N, 24) skinning weights, xyz (N, 3) canonical centres, RS (N, 3, 3) the canonical
    rotation times the scales (Σ = RS RSᵀ), sh (N, K, 3) SH coefficients with K = 1 or 4
    (degree 0 or 1) or None (colours stay the caller's); float32 torch tensors, copied once."""

    def __init__(self, weights, xyz, RS, sh=None):
        from splat_cpu import init_warp

        init_warp()
        if sh is not None and sh.shape[1] not in (1, 4):
            raise ValueError(f"GaussianPoser: SH of degree 0 or 1 ((N, 1 or 4, 3)), got {tuple(sh.shape)}")
        f32 = (lambda x: np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32))
        self.n = xyz.shape[0]
        # each Gaussian's weights as a sparse row: those above WEIGHT_MIN, rescaled to sum to 1
        w = f32(weights)
        keep = w > WEIGHT_MIN
        w = np.where(keep, w, 0.0) / np.maximum((w * keep).sum(1, keepdims=True), 1e-12)
        rows, cols = np.nonzero(keep)
        offsets = np.zeros(self.n + 1, np.int32)
        np.cumsum(np.bincount(rows, minlength=self.n), out=offsets[1:])
        self._offsets = wp.array(offsets, dtype=int, device="cpu")
        self._joints = wp.array(cols.astype(np.int32), dtype=int, device="cpu")
        self._weights = wp.array(w[rows, cols].astype(np.float32), dtype=float, device="cpu")
        self._xyz = wp.array(f32(xyz), dtype=wp.vec3, device="cpu")
        self._RS = wp.array(f32(RS), dtype=wp.mat33, device="cpu")
        self.n_sh = 0 if sh is None else sh.shape[1]
        self._sh = wp.array(f32(sh) if sh is not None else np.zeros((1, 1, 3), np.float32), dtype=float, device="cpu")

    def __call__(self, transforms: torch.Tensor, trans: torch.Tensor, eye: torch.Tensor):
        """transforms (24, 4, 4) the body's skinning transforms, trans (3,), eye (3,) the camera
        centre -> means (N, 3), covariances (N, 3, 3), colours (N, 3) (None without SH)."""
        A = np.ascontiguousarray(transforms.detach().numpy()[:, :3, :], dtype=np.float32)
        means = torch.empty(self.n, 3)
        covs = torch.empty(self.n, 3, 3)
        colors = torch.empty(self.n, 3) if self.n_sh else torch.empty(1, 3)
        wp.launch(_pose, dim=(self.n + CHUNK - 1) // CHUNK, device="cpu",
                  inputs=[self._offsets, self._joints, self._weights, self._xyz, self._RS,
                          wp.array(np.ascontiguousarray(A[:, :, :3]), dtype=wp.mat33, device="cpu"),
                          wp.array(np.ascontiguousarray(A[:, :, 3]), dtype=wp.vec3, device="cpu"),
                          wp.vec3(*trans.tolist()), wp.vec3(*eye.tolist()), self._sh, self.n_sh,
                          wp.from_torch(means, dtype=wp.vec3), wp.from_torch(covs, dtype=wp.mat33),
                          wp.from_torch(colors, dtype=wp.vec3)])
        return means, covs, colors if self.n_sh else None
