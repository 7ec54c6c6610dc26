"""Sampling points on triangle meshes, and their normals (numpy; the blue-noise sampler, which
needs warp's hash grid, is in `avatar.body.blue_noise`)."""

from __future__ import annotations

import numpy as np


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng, areas=None):
    """n points uniform on the surface: (face index (n,), barycentric weights (n, 3)) such that
    point = Σₖ bary[:, k] · vertices[faces[face, k]]. Area-weighted face choice, then
    sqrt-warped barycentrics (uniform within each triangle). Pass `areas` (face_areas) when
    sampling the same mesh repeatedly."""
    area = face_areas(vertices, faces) if areas is None else areas
    face = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return face, np.stack([1 - s, s * (1 - r2), s * r2], axis=1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals: the area-weighted sum of the adjacent faces' normals."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # 2·area·normal
    n = np.zeros_like(vertices, dtype=np.float64)
    np.add.at(n, faces.ravel(), np.repeat(cross, 3, axis=0))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
