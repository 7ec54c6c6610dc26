"""Surface sampling, even and uniform, that the avatars are built from."""

from __future__ import annotations

import numpy as np
import trimesh

from avatar.body.blue_noise import nearest_neighbours, sample_surface_evenly
from avatar.body.surface import face_areas, sample_surface


def sphere(radius=0.3):
    m = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def test_nearest_neighbours_match_brute_force():
    rng = np.random.default_rng(0)
    p = rng.random((500, 3)).astype(np.float32)
    d, j = nearest_neighbours(p, 0.08)
    full = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(full, np.inf)
    want_d, want_j = full.min(1), full.argmin(1)
    near = want_d < 0.08
    assert near.any() and not near.all()
    assert np.allclose(d[near], want_d[near], atol=1e-6) and np.array_equal(j[near], want_j[near])
    assert np.isinf(d[~near]).all() and (j[~near] == -1).all()


def test_even_samples_cover_the_surface_without_clumps():
    """Exactly n points on the surface, no two nearly on top of each other as uniform samples
    are, and the closest spacings far wider than uniform sampling's."""
    v, f = sphere(0.3)
    area = face_areas(v, f)
    n = 3000
    points = {}
    for name, sample in (("uniform", sample_surface), ("even", sample_surface_evenly)):
        face, bary = sample(v, f, n, np.random.default_rng(1), area)
        assert len(face) == n and (bary >= 0).all() and np.allclose(bary.sum(1), 1)
        points[name] = np.einsum("nk,nkc->nc", bary, v[f[face]])
        assert np.allclose(np.linalg.norm(points[name], axis=1), 0.3, atol=2e-3)  # on the (faceted) sphere
    spacing = np.sqrt(area.sum() / n)
    gap = {k: nearest_neighbours(p, spacing)[0] for k, p in points.items()}
    assert gap["uniform"].min() < 0.1 * spacing
    assert gap["even"].min() > 0.5 * spacing
    assert np.percentile(gap["even"], 5) > 2 * np.percentile(gap["uniform"], 5)
