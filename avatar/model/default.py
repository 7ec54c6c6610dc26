"""The default avatar: Gaussians on the default body's surface, coloured by segment. No training.

Each Gaussian is a flat disc lying on the mesh (normal axis an eighth of the tangent ones),
placed by even (blue-noise) sampling of the surface, skinned with the barycentric blend of its
triangle's vertex weights, and coloured by its triangle's segment (skin, hair, shirt,
trousers, shoes) with soft shading baked in from a fixed key light and a sky/ground ambient
term, so form reads in a render without any lighting model at render time.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bridge.errors import OutputError
from bridge.outputs import atomic_output

from avatar.body import blue_noise, surface
from avatar.body.model import SEGMENT_COLOURS as PALETTE
from avatar.body.model import SEGMENT_NAMES, BodyModel
from avatar.body.surface import face_areas, vertex_normals
KEY_LIGHT = np.array([0.35, 0.75, 0.55])


@dataclass
class GaussianAvatar:
    """Canonical (rest-pose) Gaussians of an avatar and the body that skins them.

    means (N, 3), rotations (N, 3, 3) (columns: tangent, bitangent, normal), scales (N, 3),
    opacities (N,), colors (N, 3), weights (N, 24), all float32 numpy arrays: rendering the
    default avatar needs no torch.
    """

    body: BodyModel
    means: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    colors: np.ndarray
    weights: np.ndarray

    @property
    def num_gaussians(self) -> int:
        return self.means.shape[0]

    def pose(self, poses, trans=None):
        """Posed means (B, N, 3) and covariances (B, N, 3, 3), numpy, for SMPL poses (B, 24, 3)
        and trans (B, 3) (numpy or torch).

        Linear blend skinning of the centres, and of the covariances by the blended
        transform's linear part: Σ' = M Σ Mᵀ with M = Σⱼ wⱼ Aⱼ[:3, :3]. The reference that
        `frame`'s kernel is tested against.
        """
        A = self.body.transforms(_numpy(poses))  # (B, 24, 4, 4)
        T = np.einsum("nj,bjrc->bnrc", self.weights, A[..., :3, :])  # (B, N, 3, 4)
        means = (T[..., :3] @ self.means[..., None])[..., 0] + T[..., 3]
        if trans is not None:
            means = means + np.asarray(_numpy(trans), dtype=np.float32)[:, None]
        L = T[..., :3] @ (self.rotations * self.scales[:, None, :])  # M R S
        return means, L @ L.swapaxes(-1, -2)

    @functools.cached_property
    def _poser(self):
        from avatar.model.posing import GaussianPoser

        return GaussianPoser(self.weights, self.means, self.rotations * self.scales[:, None, :])

    def body_transforms(self, poses):
        """(T, 24, 4, 4) skinning transforms of the body for poses (T, 24, 3), numpy."""
        return self.body.transforms(_numpy(poses))

    def frame(self, poses, trans, cam_centre, transforms=None):
        """One frame for the renderer, numpy: means, covariances, colours, opacities (poses (24,
        3), trans (3,); `transforms` (24, 4, 4) the body's for those poses, if the caller has
        them); colours do not depend on the view. `pose`'s maths in one kernel
        (`avatar.model.posing`)."""
        if transforms is None:
            transforms = self.body_transforms(_numpy(poses)[None])[0]
        means, covs, _ = self._poser(_numpy(transforms), _numpy(trans), _numpy(cam_centre))
        return means, covs, self.colors, self.opacities


def _numpy(x):
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def cache_dir() -> Path:
    """Where results worth keeping between runs live: $MOTION2AVATAR_CACHE, else
    $XDG_CACHE_HOME/motion2avatar, else ~/.cache/motion2avatar."""
    if os.environ.get("MOTION2AVATAR_CACHE"):
        return Path(os.environ["MOTION2AVATAR_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "motion2avatar"


def _even_samples(v: np.ndarray, f: np.ndarray, n: int, seed: int, area: np.ndarray):
    """`sample_surface_evenly`'s (faces, barycentrics) for this surface, count and seed, kept in
    the cache: thinning 60,000 samples was 0.4 s of every render's, batch's and viewer's start.
    The key covers the surface, the arguments and the samplers' source, so a changed sampler
    never reads an old result; an unreadable or unwritable cache only costs the time."""
    key = hashlib.sha1()
    for part in (v.tobytes(), f.tobytes(), f"{n} {seed}".encode(),
                 Path(blue_noise.__file__).read_bytes(), Path(surface.__file__).read_bytes()):
        key.update(part)
    path = cache_dir() / f"even_samples_{key.hexdigest()[:24]}.npz"
    try:
        with np.load(path) as d:
            faces, bary = d["faces"], d["bary"]
        if faces.shape == (n,) and bary.shape == (n, 3):
            return faces, bary
    except (OSError, KeyError, ValueError, EOFError):
        pass
    faces, bary = blue_noise.sample_surface_evenly(v, f, n, np.random.default_rng(seed), area)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path) as tmp, open(tmp, "wb") as out:
            np.savez(out, faces=faces, bary=bary)
    except (OSError, OutputError):
        pass
    return faces, bary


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
    samples did (benchmarks/RESULTS.md, rendering, 2026-12-15)."""
    return int(min(max(30_000 * (size / 512) ** 2, 7_500), 30_000))


def build_default_avatar(body: BodyModel | None = None, num_gaussians: int = 30_000,
                         seed: int = 0) -> GaussianAvatar:
    """Gaussians on `body` (the default body unless given, which must carry segments)."""
    body = BodyModel.default() if body is None else body
    if body.arrays["segments"] is None:
        raise ValueError("build_default_avatar: the body has no segment labels (use the default body)")
    v = body.arrays["v_template"].astype(np.float64)
    f = body.arrays["faces"]
    area = face_areas(v, f)
    vert_n = vertex_normals(v, f)
    faces, bary = _even_samples(v, f, num_gaussians, seed, area)
    idx = f[faces]
    means = np.einsum("nk,nkc->nc", bary, v[idx])
    normals = np.einsum("nk,nkc->nc", bary, vert_n[idx])
    # interpolated vertex normals: shading varies smoothly across triangles
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    weights = np.einsum("nk,nkj->nj", bary, body.arrays["weights"].astype(np.float64)[idx])

    # discs about as wide as the spacing between samples, so the surface closes
    spacing = np.sqrt(area.sum() / num_gaussians)
    scales = np.tile([1.0 * spacing, 1.0 * spacing, 0.1 * spacing], (num_gaussians, 1))

    segment = body.arrays["segments"][idx[np.arange(num_gaussians), bary.argmax(1)]]
    base = np.array([PALETTE[name] for name in SEGMENT_NAMES])[segment]
    key = np.clip(normals @ (KEY_LIGHT / np.linalg.norm(KEY_LIGHT)), 0.0, 1.0)
    ambient = 0.55 + 0.2 * normals[:, 1]  # brighter facing the sky than the ground
    colors = np.clip(base * (ambient + 0.45 * key)[:, None], 0.0, 1.0)

    f32 = (lambda a: np.ascontiguousarray(a, dtype=np.float32))
    return GaussianAvatar(body, f32(means), f32(_frames(normals)), f32(scales),
                          np.full(num_gaussians, 0.95, np.float32), f32(colors), f32(weights))
