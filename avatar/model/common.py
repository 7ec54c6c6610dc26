"""What both fitted-avatar models share: Gaussians sampled on the canonical body, linear blend
skinning of centres and covariances, and view directions taken back into canonical space."""

from __future__ import annotations

import math

import numpy as np
import torch

from bridge.rotations import matrix_to_quat, quat_to_matrix

from avatar.body.surface import face_areas, sample_surface, vertex_normals


def surface_gaussians(vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, n: int, seed: int,
                      flat: bool = False) -> dict:
    """n Gaussians uniform on a mesh (float64 numpy vertices (V, 3), faces (F, 3), skinning
    weights (V, 24)). Returns float32 tensors: xyz (n, 3), log_scales (n, 3), quats (n, 4)
    w,x,y,z, weights (n, 24) (the barycentric blend of the face's vertex weights).

    Scales: the mean spacing of samples on the surface; `flat` lays each Gaussian in the
    surface's tangent plane (normal axis a fifth of the tangent ones), else isotropic."""
    rng = np.random.default_rng(seed)
    area = face_areas(vertices, faces)
    face, bary = sample_surface(vertices, faces, n, rng, area)
    idx = faces[face]
    xyz = np.einsum("nk,nkc->nc", bary, vertices[idx])
    w = np.einsum("nk,nkj->nj", bary, weights[idx])
    spacing = math.sqrt(area.sum() / n)
    if flat:
        normal = np.einsum("nk,nkc->nc", bary, vertex_normals(vertices, faces)[idx])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        helper = np.where(np.abs(normal[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
        t = np.cross(helper, normal)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        R = np.stack([t, np.cross(normal, t), normal], axis=2)
        quats = matrix_to_quat(R)
        scales = np.tile([spacing, spacing, 0.2 * spacing], (n, 1))
    else:
        quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        scales = np.full((n, 3), spacing)
    f32 = (lambda a: torch.from_numpy(np.ascontiguousarray(a)).float())
    return {"xyz": f32(xyz), "log_scales": f32(np.log(scales)), "quats": f32(quats), "weights": f32(w)}


def blend_skinning(weights: torch.Tensor, transforms: torch.Tensor, xyz: torch.Tensor, quats: torch.Tensor,
                   log_scales: torch.Tensor, trans: torch.Tensor):
    """LBS of Gaussians. weights (N, 24), transforms (24, 4, 4) (the body's skinning transforms),
    canonical xyz (N, 3), quats (N, 4), log_scales (N, 3), trans (3,). Returns posed means (N, 3),
    covariances (N, 3, 3), the blended linear parts M (N, 3, 3), and the canonical covariances.
    Σ' = M R S² Rᵀ Mᵀ, computed as L Lᵀ with L = M R S so it stays positive semi-definite.
    The torch reference of `avatar.model.posing.skin_gaussians`, which the models use."""
    T = torch.einsum("nj,jrc->nrc", weights, transforms[:, :3, :])
    M = T[..., :3]
    rot = quat_to_matrix(quats / quats.norm(dim=-1, keepdim=True))
    RS = rot * torch.exp(log_scales)[:, None, :]
    means = (M @ xyz[..., None])[..., 0] + T[..., 3] + trans
    L = M @ RS
    return means, L @ L.transpose(-1, -2), M, RS @ RS.transpose(-1, -2)


def canonical_directions(means: torch.Tensor, M: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Unit view directions (C, N, 3) from camera centres (C, 3) to posed means (N, 3), taken
    back into canonical space by the inverse of each Gaussian's posing rotation (≈ Mᵀ: M is a
    blend of rotations), so a turning body keeps its view-dependent colour."""
    d = means[None] - centres[:, None]
    d = torch.einsum("nrc,knr->knc", M, d)  # Mᵀ d
    return d / d.norm(dim=-1, keepdim=True).clamp(min=1e-8)


def sh_view_colors(sh: torch.Tensor, means: torch.Tensor, M: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """(C, N, 3) colours from SH coefficients (N, K, 3) seen from camera centres (C, 3), with
    view directions taken into canonical space: gsplat's rule, Σ basis·coeffs + 0.5 clamped
    at 0. The torch reference of `avatar.model.posing.view_colors`."""
    from splat_cpu.sh import sh_bases

    degree = int(round(math.sqrt(sh.shape[1]))) - 1
    d = canonical_directions(means, M, centres)
    return torch.clamp_min((sh_bases(degree, d)[..., None] * sh[None]).sum(-2) + 0.5, 0.0)
