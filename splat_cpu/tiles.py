"""Tile binning: which Gaussians can touch which 16×16 tiles, in front-to-back order.

A Gaussian's alpha passes 1/255 exactly where 2σ = dᵀ Q d ≤ 2 ln(255 o) =: thr (Q its conic),
an ellipse. Binning by that ellipse instead of its bounding box drops the box's empty corner
tiles (about a fifth of the pairs on the body-shell scene).

Order: the N depths are radix-sorted once (float keys: exact, no quantisation; stable, so
equal depths keep index order) into ranks, and each pair gets the key (tile << rank_bits) |
rank, 32 bits wide while they fit (1M Gaussians on a 1024² image), else 64. One more radix
sort of the pairs then gives every tile's list front to back.
"""

from __future__ import annotations

import torch
import warp as wp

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
    e.yr = -q[1] * wp.sqrt(thr / (q[2] * det))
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


@wp.kernel
def tile_pairs(
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    thresholds: wp.array(dtype=float),
    radii: wp.array(dtype=wp.vec2i),
    tiles_x: int,
    tiles_y: int,
    i0: int,
    emit: int,
    rank_bits: int,
    base: int,
    ranks: wp.array(dtype=wp.int32),
    starts: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
    keys32: wp.array(dtype=wp.uint32),
    keys64: wp.array(dtype=wp.int64),
    gauss_ids: wp.array(dtype=wp.int32),
):
    """Gaussian i's tiles: counted into counts[i] (emit = 0), or written from starts[i] on as
    sort keys (tile << rank_bits | depth rank) and ids (emit = 1 into keys32, 2 into keys64)."""
    i = wp.tid() + i0
    n = int(0)
    if radii[i][0] > 0:
        e = make_ellipse(means2d[i], conics[i], thresholds[i])
        ty0, ty1 = tile_range(e.my, -e.hy, e.hy, tiles_y)
        at = int(0)
        key = int(0)
        if emit != 0:
            at = starts[i]
            key = ranks[i]
        for ty in range(ty0, ty1 + 1):
            y = float(ty * TILE) - e.my
            lo, hi = band_span(e, y + 0.5, y + 15.5)
            if lo <= hi:
                tx0, tx1 = tile_range(e.mx, lo, hi, tiles_x)
                if emit != 0:
                    for tx in range(tx0, tx1 + 1):
                        tile = ty * tiles_x + tx
                        if emit == 1:
                            keys32[at + n] = (wp.uint32(tile) << wp.uint32(rank_bits)) | wp.uint32(key)
                        else:
                            keys64[at + n] = (wp.int64(tile) << wp.int64(rank_bits)) | wp.int64(key)
                        gauss_ids[at + n] = base + i
                        n += 1
                else:
                    n += wp.max(tx1 - tx0 + 1, 0)
    if emit == 0:
        counts[i] = n


def bin_gaussians(means2d, conics, thresholds, radii, depths, width, height, base=0):
    """Per-tile, front-to-back Gaussian lists for one camera.

    Args (torch, one camera): means2d [N,2], conics [N,3], thresholds [N] (from
    `ellipse_thresholds`), radii [N,2] int32, depths [N]; base is added to the ids written
    (gsplat flattens camera c's ids to c·N + i).

    Returns (tile_offsets [tiles_y·tiles_x + 1] int32, flatten_ids [pairs] int32).

    Steps: 1. count each Gaussian's tiles; 2. radix-sort the Gaussians that have any by depth
    (stable: equal depths keep index order) to get depth ranks; 3. write the pairs with keys
    (tile, rank); 4. radix-sort the pairs by key.
    """
    N = means2d.shape[0]
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    n_tiles = tiles_x * tiles_y
    offsets = torch.zeros(n_tiles + 1, dtype=torch.int32)
    if N == 0:
        return offsets, torch.empty(0, dtype=torch.int32)
    geo = [wp.from_torch(means2d, dtype=wp.vec2), wp.from_torch(conics, dtype=wp.vec3),
           wp.from_torch(thresholds), wp.from_torch(radii, dtype=wp.vec2i), tiles_x, tiles_y]
    none = wp.empty(0, dtype=wp.int32, device=DEVICE)
    none32 = wp.empty(0, dtype=wp.uint32, device=DEVICE)
    none64 = wp.empty(0, dtype=wp.int64, device=DEVICE)

    def launch(emit, rank_bits, ranks, starts, counts, keys32, keys64, ids):
        def run(_slot, lo, hi):
            wp.launch(tile_pairs, hi - lo, inputs=[*geo, lo, emit, rank_bits, base, ranks, starts],
                      outputs=[counts, keys32, keys64, ids], device=DEVICE)
        parallel(run, N, min_items=4096)

    # 1.
    counts = torch.empty(N, dtype=torch.int32)
    launch(0, 0, none, none, wp.from_torch(counts), none32, none64, none)
    m = int((counts > 0).sum())
    if m == 0:
        return offsets, torch.empty(0, dtype=torch.int32)
    # 2. Gaussians without tiles go last (radix sort wants room for twice the keys)
    keys = torch.empty(2 * N, dtype=torch.float32)
    order = torch.empty(2 * N, dtype=torch.int32)
    keys[:N] = depths.masked_fill(counts == 0, torch.inf)
    order[:N] = torch.arange(N, dtype=torch.int32)
    wp.utils.radix_sort_pairs(wp.from_torch(keys), wp.from_torch(order), N)
    ranks = torch.empty(N, dtype=torch.int32)
    ranks[order[:N].long()] = torch.arange(N, dtype=torch.int32)
    # 3. 32-bit keys sort in half the passes of 64-bit ones; ranks, unlike quantised depths,
    # never reorder close Gaussians
    rank_bits = max(1, (m - 1).bit_length())
    key_bits = rank_bits + max(1, (n_tiles - 1).bit_length())
    wide = key_bits > 32
    ends = torch.cumsum(counts, 0, dtype=torch.int32)
    n_pairs = int(ends[-1])
    starts = ends - counts
    pair_keys = torch.empty(2 * n_pairs, dtype=torch.int64 if wide else torch.int32)
    ids = torch.empty(2 * n_pairs, dtype=torch.int32)
    w_keys = wp.from_torch(pair_keys, dtype=wp.int64 if wide else wp.uint32)
    launch(2 if wide else 1, rank_bits, wp.from_torch(ranks), wp.from_torch(starts), none,
           none32 if wide else w_keys, w_keys if wide else none64, wp.from_torch(ids))
    # 4.
    wp.utils.radix_sort_pairs(w_keys, wp.from_torch(ids), n_pairs, 0, key_bits)
    sorted_keys = pair_keys[:n_pairs]
    if key_bits == 32:  # uint32 keys read back through an int32 tensor
        sorted_keys = sorted_keys.to(torch.int64) & 0xFFFFFFFF
    bounds = torch.arange(n_tiles + 1, dtype=sorted_keys.dtype) << rank_bits
    offsets[:] = torch.searchsorted(sorted_keys, bounds)
    return offsets, ids[:n_pairs].clone()
