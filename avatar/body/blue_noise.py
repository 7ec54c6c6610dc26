"""Points spread evenly over a triangle mesh (blue noise), by nearest-neighbour elimination over
warp's hash grid."""

from __future__ import annotations

import numpy as np
import warp as wp

from splat_cpu import KERNEL_OPTIONS

from avatar.body.surface import face_areas, sample_surface

wp.set_module_options(KERNEL_OPTIONS)


def sample_surface_evenly(vertices: np.ndarray, faces: np.ndarray, n: int, rng, areas=None,
                          oversample: float = 2.0):
    """n points spread evenly over the surface (blue noise), as `sample_surface` returns them.

    `oversample`·n uniform samples are thinned in rounds: each round finds every sample's
    nearest neighbour and drops the samples with the closest neighbours, up to a quarter of
    those left (of two that are each other's nearest, only one), until n remain. A greedy,
    vectorised form of sample elimination (Yuksel 2015, "Sample Elimination for Generating
    Poisson Disk Sample Sets"). Uniform samples clump and leave gaps (the closest pair of
    40,000 on the default body is 0.04 mm apart, the median spacing 2.9 mm); thinned, the
    closest of 30,000 are 3.4 mm apart, the median 4.8 mm. Distances are straight-line, not
    along the surface, which on the thinnest parts thins across them a little too."""
    area = face_areas(vertices, faces) if areas is None else areas
    face, bary = sample_surface(vertices, faces, int(round(n * oversample)), rng, area)
    points = np.einsum("nk,nkc->nc", bary, vertices[faces[face]])
    # neighbours beyond the final mean spacing never count among the closest (a round drops
    # at most a quarter, whose neighbours are all nearer than that)
    reach = np.sqrt(area.sum() / n)
    keep = np.arange(len(face))
    while len(keep) > n:
        d, j = nearest_neighbours(points[keep], reach)
        drop = min(len(keep) - n, max(len(keep) // 4, 1))
        closest = np.argsort(d, kind="stable")[:2 * drop]
        closest = closest[np.isfinite(d[closest])]
        among = np.zeros(len(keep), bool)
        among[closest] = True
        # a mutual nearest pair both among the closest: the one with the higher index goes
        twin = (j[closest] < closest) & (j[j[closest]] == closest) & among[j[closest]]
        gone = np.ones(len(keep), bool)
        gone[closest[~twin][:drop]] = False
        keep = keep[gone]
    return face[keep], bary[keep]


@wp.kernel
def _nearest(grid: wp.uint64, points: wp.array(dtype=wp.vec3), reach: float, dist: wp.array(dtype=float),
             index: wp.array(dtype=int)):
    i = wp.tid()
    p = points[i]
    best = reach
    found = int(-1)
    near = wp.hash_grid_query(grid, p, reach)
    j = int(0)
    while wp.hash_grid_query_next(near, j):
        if j != i:
            d = wp.length(points[j] - p)
            if d < best:
                best = d
                found = j
    dist[i] = wp.where(found >= 0, best, wp.inf)
    index[i] = found


def nearest_neighbours(points: np.ndarray, reach: float):
    """Each point's nearest other point within `reach`: distances (n,) (inf where there is none)
    and indices (n,) int (−1 there), through warp's hash grid (points (n, 3))."""
    from splat_cpu import init_warp

    init_warp()
    pts = wp.array(np.ascontiguousarray(points, dtype=np.float32), dtype=wp.vec3, device="cpu")
    grid = wp.HashGrid(128, 128, 128, device="cpu")
    grid.build(pts, float(reach))
    dist = wp.empty(len(points), dtype=float, device="cpu")
    index = wp.empty(len(points), dtype=int, device="cpu")
    wp.launch(_nearest, len(points), inputs=[grid.id, pts, float(reach)], outputs=[dist, index], device="cpu")
    return dist.numpy(), index.numpy()
