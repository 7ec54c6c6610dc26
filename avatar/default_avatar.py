"""The default avatar: Gaussians on the default body's surface, coloured by segment. No training.

Each Gaussian is a flat disc lying on the mesh (normal axis an eighth of the tangent ones),
placed by even (blue-noise) sampling of the surface, skinned with the barycentric blend of its
triangle's vertex weights, and coloured by its triangle's segment (skin, hair, shirt,
trousers, shoes) with soft shading baked in from a fixed key light and a sky/ground ambient
term, so form reads in a render without any lighting model at render time.

The body is a closed surface, so a disc facing away from the camera is hidden by the surface
in front of it unless it reaches past the silhouette: such discs are culled before
rasterizing (`cull_cosines`): 16 % of them in a walk at 512², which saves a tenth of the
rasterizer's time (benchmarks/RESULTS.md, session 8).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from .body import SEGMENT_NAMES, BodyModel
from .surface import face_areas, is_closed, sample_surface_evenly, vertex_curvature, vertex_normals

# sRGB-ish base colours: a neutral mannequin in a blue shirt and dark trousers
PALETTE = {
    "skin": (0.87, 0.72, 0.62),
    "hair": (0.22, 0.15, 0.11),
    "upper_clothing": (0.25, 0.45, 0.78),
    "lower_clothing": (0.22, 0.23, 0.28),
    "shoes": (0.12, 0.12, 0.13),
}
KEY_LIGHT = np.array([0.35, 0.75, 0.55])
OPACITY = 0.95


@dataclass
class GaussianAvatar:
    """Canonical (rest-pose) Gaussians of an avatar and the body that skins them.

    means (N, 3), rotations (N, 3, 3) (columns: tangent, bitangent, normal), scales (N, 3),
    opacities (N,), colors (N, 3), weights (N, 24), all float32 torch tensors; cull_cos (N,) or
    None: a disc whose normal makes a cosine below this with the direction to the camera is
    hidden by the body in front of it, and left out of a rendered frame.
    """

    body: BodyModel
    means: torch.Tensor
    rotations: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    colors: torch.Tensor
    weights: torch.Tensor
    cull_cos: torch.Tensor | None = None

    @property
    def num_gaussians(self) -> int:
        return self.means.shape[0]

    def pose(self, poses: torch.Tensor, trans: torch.Tensor | None = None):
        """Posed means (B, N, 3) and covariances (B, N, 3, 3) for SMPL poses (B, 24, 3).

        Linear blend skinning of the centres, and of the covariances by the blended
        transform's linear part: Σ' = M Σ Mᵀ with M = Σⱼ wⱼ Aⱼ[:3, :3].
        """
        A = self.body.forward(poses, None).transforms  # (B, 24, 4, 4)
        T = torch.einsum("nj,bjrc->bnrc", self.weights, A[..., :3, :])  # (B, N, 3, 4)
        means = (T[..., :3] @ self.means[..., None])[..., 0] + T[..., 3]
        if trans is not None:
            means = means + torch.as_tensor(trans, dtype=torch.float32)[:, None]
        L = T[..., :3] @ (self.rotations * self.scales[:, None, :])  # M R S
        return means, L @ L.transpose(-1, -2)

    @functools.cached_property
    def _poser(self):
        from splat_cpu.sh import C0

        from .posing import GaussianPoser

        # the fixed colours as degree-0 SH, which the poser turns back into them
        sh = ((self.colors - 0.5) / C0)[:, None, :]
        cull = {} if self.cull_cos is None else {"normals": self.rotations[:, :, 2], "cull_cos": self.cull_cos}
        return GaussianPoser(self.weights, self.means, self.rotations * self.scales[:, None, :], sh,
                             self.opacities, **cull)

    def body_transforms(self, poses: torch.Tensor) -> torch.Tensor:
        """(T, 24, 4, 4) skinning transforms of the body for poses (T, 24, 3)."""
        return self.body.transforms(poses)

    def frame(self, poses: torch.Tensor, trans: torch.Tensor, cam_centre: torch.Tensor,
              transforms: torch.Tensor | None = None):
        """One frame for the renderer: means, covariances, colours, opacities of the Gaussians
        that can show from cam_centre (poses (24, 3), trans (3,); `transforms` (24, 4, 4) the
        body's for those poses, if the caller has them); colours do not depend on the view.
        `pose`'s maths in one kernel (`avatar.posing`)."""
        if transforms is None:
            transforms = self.body.transforms(poses[None])[0]
        return self._poser(transforms, trans, cam_centre)[:4]


def cull_cosines(curvature: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """Per disc, the cosine between its normal and the direction to the camera below which the
    surface in front of it hides it: curvature (N,) the surface's largest curvature there
    (1 / m), reach (N,) the disc's visible radius (m).

    On a surface of radius R = 1/κ, a disc turned φ past the silhouette projects to R cos φ +
    reach·sin φ from the axis at most, beyond the silhouette R exactly while tan(φ/2) < κ·reach.
    A disc turned further, its cosine to the camera below −sin(2 atan(κ·reach)), projects
    inside the silhouette of the surface in front, which hides it. On thin parts (fingers,
    toes, κ·reach ≥ 1) nothing is culled.
    """
    return -np.sin(np.minimum(2.0 * np.arctan(curvature * reach), np.pi / 2))


def _frames(normals: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations whose third column is each unit normal."""
    helper = np.where(np.abs(normals[:, 1:2]) < 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, normals)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(normals, t)
    return np.stack([t, b, normals], axis=2)


def default_gaussians(size: int) -> int:
    """As many Gaussians as a size² frame resolves: 30,000 at 512² and above, fewer by area
    below, at least 7,500. Spread evenly, 30,000 close the surface better than 40,000 uniform
    samples did (benchmarks/RESULTS.md, session 8)."""
    return int(min(max(30_000 * (size / 512) ** 2, 7_500), 30_000))


def build_default_avatar(body: BodyModel | None = None, num_gaussians: int = 30_000,
                         seed: int = 0) -> GaussianAvatar:
    """Gaussians on `body` (the default body unless given, which must carry segments)."""
    body = BodyModel.default() if body is None else body
    if body.segments is None:
        raise ValueError("build_default_avatar: the body has no segment labels (use the default body)")
    v = body.v_template.double().numpy()
    f = body.faces.numpy()
    area = face_areas(v, f)
    vert_n = vertex_normals(v, f)
    faces, bary = sample_surface_evenly(v, f, num_gaussians, np.random.default_rng(seed), area)
    idx = f[faces]
    means = np.einsum("nk,nkc->nc", bary, v[idx])
    normals = np.einsum("nk,nkc->nc", bary, vert_n[idx])
    # interpolated vertex normals: shading varies smoothly across triangles
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    weights = np.einsum("nk,nkj->nj", bary, body.weights.double().numpy()[idx])

    # discs about as wide as the spacing between samples, so the surface closes
    spacing = np.sqrt(area.sum() / num_gaussians)
    scales = np.tile([1.0 * spacing, 1.0 * spacing, 0.1 * spacing], (num_gaussians, 1))

    segment = body.segments.numpy()[idx[np.arange(num_gaussians), bary.argmax(1)]]
    base = np.array([PALETTE[name] for name in SEGMENT_NAMES])[segment]
    key = np.clip(normals @ (KEY_LIGHT / np.linalg.norm(KEY_LIGHT)), 0.0, 1.0)
    ambient = 0.55 + 0.2 * normals[:, 1]  # brighter facing the sky than the ground
    colors = np.clip(base * (ambient + 0.45 * key)[:, None], 0.0, 1.0)

    # a disc shows where its alpha passes 1/255: out to sqrt(2 ln(255 o)) standard deviations
    reach = scales[:, 0] * np.sqrt(2 * np.log(255 * OPACITY))
    # the largest curvature at its triangle's corners: the bound holds in the most curved direction
    # (only a closed surface hides what faces away)
    cull = cull_cosines(vertex_curvature(v, f)[idx].max(1), reach) if is_closed(f) else None

    as_t = (lambda a: torch.from_numpy(np.ascontiguousarray(a)).float())
    return GaussianAvatar(body, as_t(means), as_t(_frames(normals)), as_t(scales),
                          torch.full((num_gaussians,), OPACITY), as_t(colors), as_t(weights),
                          None if cull is None else as_t(cull))
