"""Tile binning: which Gaussians can touch which 16×16 tiles, in front-to-back order.

A Gaussian's alpha passes 1/255 exactly where 2σ = dᵀ Q d ≤ 2 ln(255 o) =: thr (Q its conic),
an ellipse. Binning by that ellipse instead of its bounding box drops the box's empty corner
tiles (308k instead of 371k pairs on the body-shell scene).

Each list entry also carries its Gaussian (`pair_vec`), written by the same pass, so the tile
kernels read their lists in sequence.

Order: the N depths are radix-sorted once (float keys: exact, no depth quantisation as
32-bit (tile, depth) keys would need) and the pairs are then placed by a counting sort over
tiles, split between threads by ranges of that order; no per-pair sort. The counting pass
records each pair's tile, so the ellipse-tile tests run once, not again when placing (10k
Gaussians at 256²: binning 1.7 -> 1.3 ms).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from . import _warp
from ._constants import ALPHA_MIN, TILE
from ._warp import DEVICE, LANES, MODULE_OPTIONS, lanes, log_pos, on_all_threads, view

wp.set_module_options(MODULE_OPTIONS)

# thr is widened slightly so that float rounding in this test never drops a pixel that the
# raster kernels' alpha test keeps; a tile too many costs nothing but time
THR_SLACK = 1.0 + 1e-4


@wp.func
def ellipse_threshold(o: float):
    """thr = 2 ln(255 o), widened by THR_SLACK. In a kernel, not torch: torch runs its log on
    OpenMP threads even for 10k values, and they then spin on the core that the tile kernels'
    second thread needs (10k Gaussians at 256²: forward 5.6 -> 4.3 ms)."""
    return 2.0 * log_pos(wp.max(o, ALPHA_MIN) / ALPHA_MIN) * THR_SLACK + 1e-4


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
def half_height(q: wp.vec3, thr: float):
    """Half the height of the ellipse dᵀQd ≤ thr."""
    return wp.sqrt(thr * q[0] / (q[0] * q[2] - q[1] * q[1]))


@wp.func
def half_width(q: wp.vec3, thr: float):
    """Half the width of the ellipse dᵀQd ≤ thr."""
    return wp.sqrt(thr * q[2] / (q[0] * q[2] - q[1] * q[1]))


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
    e.hx = half_width(q, thr)
    e.hy = half_height(q, thr)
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


# A Gaussian as the tile kernels read it: (mx, my, a, b, c, thr, opacity, half height hy, and
# its first four colour channels, zero padded).
# The tile kernels get one per tile-list entry, in list order: read in sequence, where
# gathering each from [N] arrays by id missed the cache (forward kernel −20 %, backward −13 %).
pair_vec = wp.types.vector(length=12, dtype=wp.float32)
PAIR = pair_vec._length_
# tile ids the binning makes room for per Gaussian before it knows (see `bin_gaussians`)
PAIRS_GUESS = 8


@wp.kernel
def depth_keys(
    radii: wp.array(dtype=wp.vec2i),
    depths: wp.array(dtype=float),
    n: int,
    keys: wp.array(dtype=float),
    order: wp.array(dtype=wp.int32),
    kept: wp.array(dtype=wp.int32),
):
    """The radix sort's input, as a single task: keys = depths, +inf for the Gaussians the
    projection dropped (radius 0), so they sort last; order = 0 .. n − 1; kept[0] = how many
    were kept."""
    count = int(0)
    for i in range(n):
        keep = radii[i][0] > 0
        keys[i] = wp.where(keep, depths[i], wp.inf)
        order[i] = i
        count += int(keep)
    kept[0] = count


@wp.kernel
def tile_starts(
    counts: wp.array2d(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    cursors: wp.array2d(dtype=wp.int32),
):
    """Prefix sums over tiles, then threads: offsets[t] = where tile t's list starts (offsets
    has one more entry, the total); cursors[s, t] = where thread s's pairs for tile t start."""
    total = int(0)
    for t in range(counts.shape[1]):
        offsets[t] = total
        for s in range(counts.shape[0]):
            cursors[s, t] = total
            total += counts[s, t]
    offsets[counts.shape[1]] = total


@wp.kernel(module="unique", module_options={**MODULE_OPTIONS, "max_unroll": 1})
def count_tiles(
    order: wp.array(dtype=wp.int32),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    colors: wp.array2d(dtype=float),
    tiles_x: int,
    tiles_y: int,
    k0: int,
    k1: int,
    slot: int,
    j0: int,
    j1: int,
    splats: wp.array(dtype=pair_vec),
    n_tiles_of: wp.array(dtype=wp.int32),
    tile_of: wp.array(dtype=wp.int32),
    counts: wp.array2d(dtype=wp.int32),
    n_pairs: wp.array(dtype=wp.int32),
):
    """One thread's range [k0, k1) of the depth order, as a single task, so counts[slot] is
    its own. For each k: gathers Gaussian order[k] into splats[k] (its first four colour
    channels), finds the tiles its ellipse reaches, appends them to tile_of[j0:j1] (as long
    as there is room), n_tiles_of[k] = how many, and counts each tile's pairs in counts[slot].
    n_pairs[slot] = the pairs found, which may exceed j1 − j0: then the caller retries.

    16 Gaussians at a time: their ellipses are set up in vector lanes (the roots, divisions
    and log; 30 -> 12 ns a Gaussian), then each one's tiles are walked in turn."""
    j = j0
    for kb in range(k0, k1, LANES):
        mx = lanes()
        my = lanes()
        qa = lanes()
        qb = lanes()
        qc = lanes()
        op = lanes()
        for l in range(LANES):
            i = order[wp.min(kb + l, k1 - 1)]
            m = means2d[i]
            q = conics[i]
            mx[l] = m[0]
            my[l] = m[1]
            qa[l] = q[0]
            qb[l] = q[1]
            qc[l] = q[2]
            op[l] = opacities[i]
        thr = lanes()
        inv_a = lanes()
        nk = lanes()
        a_thr = lanes()
        hx = lanes()
        hy = lanes()
        yr = lanes()
        for l in range(LANES):
            t_l = ellipse_threshold(op[l])
            e = make_ellipse(wp.vec2(mx[l], my[l]), wp.vec3(qa[l], qb[l], qc[l]), t_l)
            thr[l] = t_l
            inv_a[l] = e.inv_a
            nk[l] = e.k
            a_thr[l] = e.a_thr
            hx[l] = e.hx
            hy[l] = e.hy
            yr[l] = e.yr
        for l in range(wp.min(LANES, k1 - kb)):
            k = kb + l
            i = order[k]
            v = pair_vec(mx[l], my[l], qa[l], qb[l], qc[l], thr[l], op[l], hy[l],
                         0.0, 0.0, 0.0, 0.0)
            for c in range(wp.min(colors.shape[1], 4)):
                v[8 + c] = colors[i, c]
            splats[k] = v
            e = Ellipse()
            e.mx = mx[l]
            e.my = my[l]
            e.b = qb[l]
            e.inv_a = inv_a[l]
            e.k = nk[l]
            e.a_thr = a_thr[l]
            e.hx = hx[l]
            e.hy = hy[l]
            e.yr = yr[l]
            ty0, ty1 = tile_range(e.my, -e.hy, e.hy, tiles_y)
            bx0, bx1 = tile_range(e.mx, -e.hx, e.hx, tiles_x)
            jk = j
            for ty in range(ty0, ty1 + 1):
                tx0 = bx0
                tx1 = bx1
                # a band's chord can only drop tiles when the box spans several of each
                if ty0 != ty1 and bx0 != bx1:
                    y = float(ty * TILE) - e.my
                    lo, hi = band_span(e, y + 0.5, y + 15.5)
                    tx0, tx1 = tile_range(e.mx, lo, hi, tiles_x)
                    if lo > hi:
                        tx1 = tx0 - 1
                for tx in range(tx0, tx1 + 1):
                    t = ty * tiles_x + tx
                    if j < j1:
                        tile_of[j] = t
                    j += 1
                    counts[slot, t] = counts[slot, t] + 1
            n_tiles_of[k] = j - jk
    n_pairs[slot] = j - j0


@wp.kernel
def emit_pairs(
    order: wp.array(dtype=wp.int32),
    splats: wp.array(dtype=pair_vec),
    n_tiles_of: wp.array(dtype=wp.int32),
    tile_of: wp.array(dtype=wp.int32),
    k0: int,
    k1: int,
    slot: int,
    j0: int,
    base: int,
    cursors: wp.array2d(dtype=wp.int32),
    flatten_ids: wp.array(dtype=wp.int32),
    pairs: wp.array(dtype=pair_vec),
):
    """The same range again: each pair recorded by `count_tiles` goes to its tile's cursor
    (which starts at this range's place in the tile's list) as base + order[k] and the
    Gaussian itself."""
    j = j0
    for k in range(k0, k1):
        v = splats[k]
        g = base + order[k]
        for _ in range(n_tiles_of[k]):
            t = tile_of[j]
            j += 1
            c = cursors[slot, t]
            cursors[slot, t] = c + 1
            flatten_ids[c] = g
            pairs[c] = v


def bin_gaussians(means2d, conics, opacities, colors, radii, depths, width, height, base=0):
    """Per-tile, front-to-back Gaussian lists for one camera.

    Args (numpy, one camera): means2d [N,2], conics [N,3], opacities [N], colors [N, D] (the
    first four channels travel in the lists), radii [N,2] int32, depths [N]; base is added to
    the ids written (gsplat flattens camera c's ids to c·N + i).

    Returns (tile_offsets [tiles_y·tiles_x + 1] int32, flatten_ids [pairs] int32, and each
    entry's Gaussian as a `pair_vec` [pairs, 12]).

    Steps: 1. radix-sort the kept Gaussians by depth (float keys: exact; stable: equal depths
    keep index order), dropped ones last; 2. each thread takes a range of that order, gathers
    its Gaussians into it, and records the tiles each one reaches and how many pairs every
    tile gets; 3. prefix sums give every (thread, tile) its place in the tile lists; 4. each
    thread writes its pairs there, in depth order. A counting sort: no per-pair sort at all,
    and the ellipse-tile tests run once.
    """
    N = means2d.shape[0]
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    n_tiles = tiles_x * tiles_y
    offsets = np.zeros(n_tiles + 1, np.int32)
    if N == 0:
        return offsets, np.empty(0, np.int32), np.empty((0, PAIR), np.float32)
    # 1. (radix sort wants room for twice the keys)
    keys = np.empty(2 * N, np.float32)
    order = np.empty(2 * N, np.int32)
    kept = np.empty(1, np.int32)
    wp.launch(depth_keys, 1, inputs=[view(radii, dtype=wp.vec2i), view(depths), N],
              outputs=[view(keys), view(order), view(kept)], device=DEVICE)
    m = int(kept[0])
    if m == 0:
        return offsets, np.empty(0, np.int32), np.empty((0, PAIR), np.float32)
    wp.utils.radix_sort_pairs(wp.array(keys, copy=False), wp.array(order, copy=False), N)
    order = order[:m]
    # 2.
    n_threads = _warp.NUM_THREADS if m >= _warp.PARALLEL_MIN else 1
    cuts = [m * j // n_threads for j in range(n_threads + 1)]
    splats = np.empty((m, PAIR), np.float32)
    n_tiles_of = np.empty(m, np.int32)
    n_pairs = np.zeros(n_threads, np.int32)
    counts = np.zeros((n_threads, n_tiles), np.int32)
    w_order, w_splats, w_n_tiles_of = view(order), view(splats, dtype=pair_vec), view(n_tiles_of)
    w_counts = view(counts)
    gathered = [w_order, view(means2d, dtype=wp.vec2), view(conics, dtype=wp.vec3),
                view(opacities), view(colors), tiles_x, tiles_y]
    # room for each thread's tile ids: most Gaussians reach 1-4 tiles; a scene with more
    # counts them once, then again with room for all
    room = [PAIRS_GUESS * (cuts[j + 1] - cuts[j]) for j in range(n_threads)]
    for _attempt in range(2):
        firsts = [sum(room[:j]) for j in range(n_threads + 1)]
        tile_of = np.empty(firsts[-1], np.int32)
        w_tile_of, w_n_pairs = view(tile_of), view(n_pairs)

        def count(slot):
            wp.launch(count_tiles, 1,
                      inputs=[*gathered, cuts[slot], cuts[slot + 1], slot, firsts[slot],
                              firsts[slot + 1]],
                      outputs=[w_splats, w_n_tiles_of, w_tile_of, w_counts, w_n_pairs],
                      device=DEVICE)

        on_all_threads(count, n_threads)
        found = n_pairs.tolist()
        if all(f <= r for f, r in zip(found, room)):
            break
        room = found
        counts[:] = 0
    # 3.
    cursors = np.empty((n_threads, n_tiles), np.int32)
    wp.launch(tile_starts, 1, inputs=[w_counts], outputs=[view(offsets), view(cursors)],
              device=DEVICE)
    flatten_ids = np.empty(int(offsets[-1]), np.int32)
    pairs = np.empty((len(flatten_ids), PAIR), np.float32)
    # 4.
    emitted = [w_order, w_splats, w_n_tiles_of, w_tile_of]
    outs = [view(cursors), view(flatten_ids), view(pairs, dtype=pair_vec)]

    def emit(slot):
        wp.launch(emit_pairs, 1,
                  inputs=[*emitted, cuts[slot], cuts[slot + 1], slot, firsts[slot], base],
                  outputs=outs, device=DEVICE)

    on_all_threads(emit, n_threads)
    return offsets, flatten_ids, pairs
