"""Tile binning: which Gaussians can touch which 16×16 tiles, in front-to-back order.

A Gaussian's alpha passes 1/255 exactly where 2σ = dᵀ Q d ≤ 2 ln(255 o) =: thr (Q its conic),
an ellipse. Binning by that ellipse instead of its bounding box drops the box's empty corner
tiles (308k instead of 371k pairs on the body-shell scene).

Each list entry also carries its Gaussian (`pair_vec`), written by the same pass, so the tile
kernels read their lists in sequence.

Order: the N depths are radix-sorted once (float keys: exact, no depth quantisation as
32-bit (tile, depth) keys would need) and the pairs are then placed by a counting sort over
tiles, split between threads by ranges of that order; no per-pair sort.
"""

from __future__ import annotations

import torch
import warp as wp

from . import _warp
from ._warp import DEVICE, MODULE_OPTIONS, parallel

wp.set_module_options(MODULE_OPTIONS)

TILE = 16
# thr is widened slightly so that float rounding in this test never drops a pixel that the
# raster kernels' alpha test keeps; a tile too many costs nothing but time
THR_SLACK = 1.0 + 1e-4


def ellipse_thresholds(opacities: torch.Tensor) -> torch.Tensor:
    """thr = 2 ln(255 o) per Gaussian (widened by THR_SLACK), [N] -> [N] float32."""
    return 2.0 * torch.log(opacities.clamp(min=1.0 / 255.0) * 255.0) * THR_SLACK + 1e-4


@wp.struct
class Ellipse:
    """A Gaussian's α ≥ 1/255 region, {d : dᵀQd ≤ thr}, with what the span tests reuse."""

    mx: float
    my: float
    b: float
    inv_a: float
    k: float  # b² − ac
    a_thr: float  # a·thr
    hx: float  # half extents
    hy: float
    yr: float  # row offset where the right edge peaks (the left edge peaks at −yr)


@wp.func
def make_ellipse(m: wp.vec2, q: wp.vec3, thr: float):
    e = Ellipse()
    det = q[0] * q[2] - q[1] * q[1]
    e.mx = m[0]
    e.my = m[1]
    e.b = q[1]
    e.inv_a = 1.0 / q[0]
    e.k = -det
    e.a_thr = q[0] * thr
    e.hx = wp.sqrt(thr * q[2] / det)
    e.hy = wp.sqrt(thr * q[0] / det)
    e.yr = -q[1] * e.hx / q[2]  # −b·√(thr / (c·det)), from hx without another root
    return e


@wp.func
def edges(e: Ellipse, dy: float):
    """x offsets of the left and right edges at row offset dy."""
    h = wp.sqrt(wp.max(dy * dy * e.k + e.a_thr, 0.0))
    return (-e.b * dy - h) * e.inv_a, (-e.b * dy + h) * e.inv_a


@wp.func
def band_span(e: Ellipse, dy0: float, dy1: float):
    """x extent (lo, hi) of the ellipse over rows dy in [dy0, dy1]; lo > hi if it misses.

    The right edge is concave in dy, peaking at yr, the left edge its mirror (peak at −yr):
    each extreme is the peak when inside the band, else the band end nearest to it.
    """
    y0 = wp.max(dy0, -e.hy)
    y1 = wp.min(dy1, e.hy)
    lo = float(1.0)
    hi = float(-1.0)
    if y0 <= y1:
        l0, r0 = edges(e, y0)
        l1, r1 = edges(e, y1)
        hi = wp.where(e.yr < y0, r0, wp.where(e.yr > y1, r1, e.hx))
        lo = wp.where(-e.yr < y0, l0, wp.where(-e.yr > y1, l1, -e.hx))
    return lo, hi


@wp.func
def tile_range(c: float, lo: float, hi: float, n: int):
    """Tiles (along one axis) whose pixel centres p+0.5 can lie in [c+lo, c+hi]."""
    return (wp.max(int(wp.ceil((c + lo - 15.5) / 16.0)), 0),
            wp.min(int(wp.floor((c + hi - 0.5) / 16.0)), n - 1))


# A Gaussian as the binning and the tile kernels read it: (mx, my, a, b, c, thr, opacity, 0,
# and its first four colour channels, zero padded).
# The tile kernels get one per tile-list entry, in list order: read in sequence, where
# gathering each from [N] arrays by id missed the cache (forward kernel −20 %, backward −13 %).
pair_vec = wp.types.vector(length=12, dtype=wp.float32)
PAIR = pair_vec._length_


@wp.kernel
def tile_pairs(
    splats: wp.array(dtype=pair_vec),
    order: wp.array(dtype=wp.int32),
    tiles_x: int,
    tiles_y: int,
    k0: int,
    k1: int,
    slot: int,
    emit: int,
    base: int,
    cursors: wp.array2d(dtype=wp.int32),
    flatten_ids: wp.array(dtype=wp.int32),
    pairs: wp.array(dtype=pair_vec),
):
    """One thread's range [k0, k1) of the depth-ordered Gaussians, as a single task, so the
    per-tile cursors cursors[slot] are its own. emit = 0: count each tile's pairs there;
    emit = 1: write base + order[k] and the Gaussian itself at the cursor (which starts at
    this range's place in the tile's list) and advance it. splats[k] is Gaussian order[k]."""
    for k in range(k0, k1):
        v = splats[k]
        e = make_ellipse(wp.vec2(v[0], v[1]), wp.vec3(v[2], v[3], v[4]), v[5])
        ty0, ty1 = tile_range(e.my, -e.hy, e.hy, tiles_y)
        bx0, bx1 = tile_range(e.mx, -e.hx, e.hx, tiles_x)
        for ty in range(ty0, ty1 + 1):
            y = float(ty * TILE) - e.my
            lo = -e.hx
            hi = e.hx
            # a band's chord can only drop tiles when the box spans several of each
            if ty0 != ty1 and bx0 != bx1:
                lo, hi = band_span(e, y + 0.5, y + 15.5)
            if lo <= hi:
                tx0, tx1 = tile_range(e.mx, lo, hi, tiles_x)
                for tx in range(tx0, tx1 + 1):
                    t = ty * tiles_x + tx
                    c = cursors[slot, t]
                    if emit != 0:
                        flatten_ids[c] = base + order[k]
                        pairs[c] = v
                    cursors[slot, t] = c + 1


@wp.kernel
def gather_splats(
    order: wp.array(dtype=wp.int32),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    thresholds: wp.array(dtype=float),
    opacities: wp.array(dtype=float),
    colors: wp.array2d(dtype=float),
    k0: int,
    splats: wp.array(dtype=pair_vec),
):
    """splats[k] = Gaussian order[k] as a `pair_vec` (its first four colour channels)."""
    k = wp.tid() + k0
    i = order[k]
    m = means2d[i]
    q = conics[i]
    v = pair_vec(m[0], m[1], q[0], q[1], q[2], thresholds[i], opacities[i], 0.0, 0.0, 0.0, 0.0, 0.0)
    for c in range(wp.min(colors.shape[1], 4)):
        v[8 + c] = colors[i, c]
    splats[k] = v


def bin_gaussians(means2d, conics, thresholds, opacities, colors, radii, depths, width, height, base=0):
    """Per-tile, front-to-back Gaussian lists for one camera.

    Args (torch, one camera): means2d [N,2], conics [N,3], thresholds [N] (from
    `ellipse_thresholds`), opacities [N], colors [N, D] (the first four channels travel in the
    lists), radii [N,2] int32, depths [N]; base is added to the ids written (gsplat flattens
    camera c's ids to c·N + i).

    Returns (tile_offsets [tiles_y·tiles_x + 1] int32, flatten_ids [pairs] int32, and each
    entry's Gaussian as a `pair_vec` [pairs, 12]).

    Steps: 1. radix-sort the kept Gaussians by depth (float keys: exact; stable: equal depths
    keep index order), dropped ones last; 2. gather their ellipses into that order, so the
    passes below read memory in sequence; 3. each thread counts, per tile, the pairs of its
    range of the order; 4. prefix sums give every (thread, tile) its place; 5. each thread
    writes its pairs there. A counting sort in depth order: no per-pair sort at all.
    """
    N = means2d.shape[0]
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    n_tiles = tiles_x * tiles_y
    offsets = torch.zeros(n_tiles + 1, dtype=torch.int32)
    kept = radii[:, 0] > 0
    m = int(kept.sum()) if N else 0
    if m == 0:
        return offsets, torch.empty(0, dtype=torch.int32), torch.empty(0, PAIR)
    # 1. (radix sort wants room for twice the keys)
    keys = torch.empty(2 * N, dtype=torch.float32)
    order = torch.empty(2 * N, dtype=torch.int32)
    keys[:N] = depths.masked_fill(~kept, torch.inf)
    order[:N] = torch.arange(N, dtype=torch.int32)
    wp.utils.radix_sort_pairs(wp.from_torch(keys), wp.from_torch(order), N)
    order = order[:m]
    # 2.
    splats = torch.empty(m, PAIR)
    w_splats = wp.from_torch(splats, dtype=pair_vec)
    gathered = [wp.from_torch(order), wp.from_torch(means2d, dtype=wp.vec2),
                wp.from_torch(conics, dtype=wp.vec3), wp.from_torch(thresholds),
                wp.from_torch(opacities), wp.from_torch(colors)]

    def gather(_slot, lo, hi):
        wp.launch(gather_splats, hi - lo, inputs=[*gathered, lo], outputs=[w_splats], device=DEVICE)

    parallel(gather, m, min_items=16384)
    # 3.
    n_threads = _warp.NUM_THREADS if m >= 16384 else 1
    cuts = [m * j // n_threads for j in range(n_threads + 1)]
    cursors = torch.zeros(n_threads, n_tiles, dtype=torch.int32)
    args = [w_splats, wp.from_torch(order), tiles_x, tiles_y]
    w_cursors = wp.from_torch(cursors)

    def run(emit, flat, pairs):
        def one(slot, _lo, _hi):
            wp.launch(tile_pairs, 1, inputs=[*args, cuts[slot], cuts[slot + 1], slot, emit, base],
                      outputs=[w_cursors, flat, pairs], device=DEVICE)
        parallel(one, n_threads, min_items=1)

    run(0, wp.empty(0, dtype=wp.int32, device=DEVICE), wp.empty(0, dtype=pair_vec, device=DEVICE))
    # 4.
    per_tile = cursors.sum(0)
    offsets[1:] = torch.cumsum(per_tile, 0)
    starts = offsets[:-1] + torch.cumsum(cursors, 0) - cursors  # [thread, tile]
    cursors.copy_(starts)
    flatten_ids = torch.empty(int(offsets[-1]), dtype=torch.int32)
    pairs = torch.empty(len(flatten_ids), PAIR)
    # 5.
    run(1, wp.from_torch(flatten_ids), wp.from_torch(pairs, dtype=pair_vec))
    return offsets, flatten_ids, pairs
