"""View-dependent colour from spherical-harmonic coefficients, as 3DGS and gsplat evaluate it.

Real spherical harmonics up to degree 3 in the basis order and sign convention of the
original 3DGS code (and gsplat): index l² + l + m for degree l, order m. Plain array code on
numpy arrays or torch tensors (autograd then gives the gradients); the cost is a few
elementwise ops per Gaussian and camera. Importing this module does not import torch.
"""

from __future__ import annotations

import numpy as np

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
      0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435)
MAX_DEGREE = 3


def _xp(a):
    """The array module of a: numpy for arrays, torch (loaded, since a exists) for tensors."""
    import sys

    return np if isinstance(a, np.ndarray) else sys.modules["torch"]


def sh_bases(degree: int, dirs):
    """[..., 3] unit directions -> [..., (degree + 1)²] basis values, numpy or torch."""
    xp = _xp(dirs)
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    out = [xp.full_like(x, C0)]
    if degree >= 1:
        out += [-C1 * y, C1 * z, -C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [C2[0] * x * y, C2[1] * y * z, C2[2] * (2 * zz - xx - yy), C2[3] * x * z,
                C2[4] * (xx - yy)]
    if degree >= 3:
        out += [C3[0] * y * (3 * xx - yy), C3[1] * x * y * z, C3[2] * y * (4 * zz - xx - yy),
                C3[3] * z * (2 * zz - 3 * xx - 3 * yy), C3[4] * x * (4 * zz - xx - yy),
                C3[5] * z * (xx - yy), C3[6] * x * (xx - 3 * yy)]
    return xp.stack(out, -1)


def sh_colors(degree: int, means, coeffs, viewmats):
    """Colours [C, N, 3] of Gaussians seen from each camera, gsplat's post-activation rule:
    Σ_k basis_k(view direction) · coeffs_k + 0.5, clamped at 0.

    means [N, 3]; coeffs [N, K, 3] or [C, N, K, 3] with K ≥ (degree + 1)²; viewmats [C, 4, 4]
    world-to-camera (the camera centre is −Rᵀt). numpy arrays or torch tensors, all alike.
    """
    R, t = viewmats[:, :3, :3], viewmats[:, :3, 3]
    centres = -(R.swapaxes(-1, -2) @ t[..., None])[..., 0]  # [C, 3]
    dirs = means[None] - centres[:, None]  # [C, N, 3]
    if isinstance(dirs, np.ndarray):
        dirs = dirs / np.maximum(np.linalg.norm(dirs, axis=-1, keepdims=True), 1e-12)
    else:
        dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    n = (degree + 1) ** 2
    bases = sh_bases(degree, dirs)  # [C, N, n]
    coeffs = coeffs[..., :n, :]
    if coeffs.ndim == 3:
        coeffs = coeffs[None]
    out = (bases[..., None] * coeffs).sum(-2) + 0.5
    return np.maximum(out, 0.0) if isinstance(out, np.ndarray) else out.clamp_min(0.0)
