"""Tile compositing kernels: forward, and its hand-written backward.

One task per 16×16 tile; the threads' launches take tiles from a shared counter, so the
work balances itself however unevenly it is spread over the image. A tile's 256 pixels live
in fixed 16×16 local matrices (row r, lane i); the lane loop has a constant trip count and is
kept a loop (`max_unroll` 1), so clang's loop vectoriser turns each step into one 16-wide
AVX-512 op. Unrolled, as warp does by default for short loops, the 16 copies were left to the
SLP vectoriser, which kept most of them scalar (backward 4x slower). Lane code avoids
`and`/`or` (warp emits short-circuit branches) and calls (libm's expf: see `exp_neg`).

Tried and dropped: 8×2 pixel blocks instead of 16×1 rows evaluate 26 % fewer lanes on the
body-shell scene but were no faster: which half of a block row an ellipse reaches is a
data-dependent branch that mispredicts, where whole rows almost always hit.

Each Gaussian of a tile's front-to-back list is tested against the rows it can reach (its
ellipse's row span, then per row whether the chord meets the tile) before any exp is taken.
Every 32 blends each row's live pixels are recorded as bits; a row is skipped when none of
them lies in the columns of the Gaussian's box (where a figure's inside has stopped but the
background beside it has not, a third of a tile's row blends are such: compositing −7 % on
the default avatar), and the tile ends once no row has any. Each list entry carries its
Gaussian and its first four colour channels (`tiles.pair_vec`), so a tile reads its list in
sequence. Channels go through in groups of up to 4, read from and written to the callers'
[.., D] tensors in place (groups after the first gather their colours by id); the group
size is fixed when a kernel is compiled (`forward_kernel(nch)`), so RGB does not pay for a
fourth channel.

The backward walks each tile's list back to front, re-evaluating every α with the same code
as the forward, so it agrees with the forward's decisions about which blends happened; it
recovers each pixel's transmittance before a blend from the one after, and keeps the weighted
gradient of the blends behind as a running sum (see `backward_kernel`). `wp.Tape` cannot
produce this: the loop carries T from one Gaussian to the next.
"""

from __future__ import annotations

import warp as wp

from ._warp import DEVICE, MODULE_OPTIONS, exp_neg, kernel_factory, next_task
from ._constants import ALPHA_MAX, ALPHA_MIN, T_MIN, TILE
from .tiles import half_width, pair_vec

_OPTIONS = {**MODULE_OPTIONS, "max_unroll": 1}
wp.set_module_options(_OPTIONS)

tile_mat = wp.types.matrix(shape=(TILE, TILE), dtype=wp.float32)
row_vec = wp.types.vector(length=TILE, dtype=wp.float32)
row_bits_vec = wp.types.vector(length=TILE, dtype=wp.int32)
ALL_LIVE = wp.constant((1 << 16) - 1)


@wp.func
def row_hits(mx: float, q: wp.vec3, thr: float, inv_a: float, dy: float, x0: float):
    """Whether the ellipse's chord on row offset dy reaches the tile's pixel centres
    [x0 + 0.5, x0 + 15.5]. The chord is centred at mx − b·dy/a with half-width √disc / a;
    comparing squares keeps the square root and divisions off the row loop."""
    disc = dy * dy * (q[1] * q[1] - q[0] * q[2]) + q[0] * thr
    gap = wp.max(wp.abs(mx - q[1] * dy * inv_a - (x0 + 8.0)) - 7.5, 0.0)
    return disc >= 0.0 and gap * gap * q[0] * q[0] <= disc


@wp.func
def box_columns(mx: float, hx: float, x0: float):
    """The tile's columns (bit i: column i) whose pixel centres x0 + i + 0.5 the ellipse's box
    [mx − hx, mx + hx] can reach, widened to whole pixels; 0 if it reaches none."""
    lo = mx - hx - x0 - 0.5
    hi = mx + hx - x0 - 0.5
    bits = int(0)
    if hi > -1.0 and lo < 16.0:  # (so that the shifts below stay in 0..16)
        i0 = int(wp.floor(wp.max(lo, 0.0)))
        i1 = int(wp.ceil(wp.min(hi, 15.0)))
        bits = ((2 << i1) - 1) ^ ((1 << i0) - 1)
    return bits


@wp.func
def tile_origin(t: int, n_tiles: int, tiles_x: int):
    """Camera and top-left pixel (x0, y0) of tile t (tiles of all cameras numbered in turn)."""
    local = t % n_tiles
    return t // n_tiles, float((local % tiles_x) * TILE), float((local // tiles_x) * TILE)


@wp.func
def reach_rows(my: float, hy: float, y0: float):
    """First and last rows (0-15) of the tile at y0 whose pixel centres the ellipse spans
    (centre row my, half height hy)."""
    return (wp.max(int(wp.ceil(my - hy - y0 - 0.5)), 0),
            wp.min(int(wp.floor(my + hy - y0 - 0.5)), 15))


@wp.func
def unpack(p: pair_vec):
    """A tile-list entry's mean, conic, threshold, opacity and half height (see `tiles.pair_vec`)."""
    return wp.vec2(p[0], p[1]), wp.vec3(p[2], p[3], p[4]), p[5], p[6], p[7]


@wp.func
def blend_alpha(q: wp.vec3, o: float, dx: float, dy: float):
    """α of one blend, 0 where the blend is skipped (σ < 0 or α < 1/255); also returns e^(−σ)."""
    sigma = 0.5 * (q[0] * dx * dx + q[2] * dy * dy) + q[1] * dx * dy
    g = exp_neg(wp.min(wp.max(sigma, 0.0), 6.0))
    alpha = wp.min(ALPHA_MAX, o * g)
    # no `and` in lane code: warp emits it as a short-circuit branch, which stops vectorising
    alpha = wp.where(sigma >= 0.0, alpha, 0.0)
    alpha = wp.where(alpha >= ALPHA_MIN, alpha, 0.0)
    return alpha, g


@kernel_factory
def forward_kernel(nch: int):
    """The forward kernel for groups of nch (1-4) channels. nch is fixed when the kernel is
    compiled, so a 3-channel group spends nothing on a fourth."""

    @wp.kernel(module="unique", module_options=_OPTIONS)
    def raster_forward(
        tile_offsets: wp.array(dtype=wp.int32),
        flatten_ids: wp.array(dtype=wp.int32),
        pairs: wp.array(dtype=pair_vec),
        colors: wp.array2d(dtype=float),
        ch0: int,
        tiles_x: int,
        n_tiles: int,
        width: int,
        height: int,
        n_total: int,
        next_tile: wp.array(dtype=wp.int32),
        out_color: wp.array4d(dtype=float),
        out_alpha: wp.array3d(dtype=float),
        out_T: wp.array(dtype=tile_mat),
        out_last: wp.array(dtype=tile_mat),
    ):
        # tiles come from a counter shared by the threads' launches: no thread idles while
        # another still has expensive tiles
        t = next_task(next_tile)
        if t >= n_total:
            return
        cam, x0, y0 = tile_origin(t, n_tiles, tiles_x)
        start = tile_offsets[t]
        end = tile_offsets[t + 1]

        T = tile_mat(1.0)
        live = tile_mat(1.0)
        last = tile_mat(-1.0)
        c0 = tile_mat(0.0)
        c1 = tile_mat(0.0)
        c2 = tile_mat(0.0)
        c3 = tile_mat(0.0)
        # alpha as Σ wᵢ, not 1 − T: where T ≈ 1, 1 − T keeps few significant bits, and ED mode
        # divides by alpha
        acc = tile_mat(0.0)
        # per row, its pixels still live, as bits (refreshed every 32 blends: a stale bit only
        # costs blends that change nothing)
        row_bits = row_bits_vec(ALL_LIVE)
        n_rows = int(TILE)

        for k in range(start, end):
            # every 32 blends, retire rows whose pixels have all stopped (and stop the tile when
            # none is left): a per-blend check would put a cross-lane sum on the hot path
            if (k - start) % 32 == 31:
                n_rows = int(0)
                for r in range(TILE):
                    bits = int(0)
                    for i in range(TILE):
                        bits = bits | (int(live[r, i] > 0.0) << i)
                    row_bits[r] = bits
                    n_rows += int(bits != 0)
                if n_rows == 0:
                    break
            g = flatten_ids[k]
            p = pairs[k]
            m, q, thr, o, hy = unpack(p)
            col = wp.vec4(p[8], p[9], p[10], p[11])
            if ch0 != 0:  # later channel groups are not in the tile lists
                for c in range(wp.static(nch)):
                    col[c] = colors[g, ch0 + c]
            r0, r1 = reach_rows(m[1], hy, y0)
            kf = float(k - start)
            inv_a = 1.0 / q[0]
            # a row none of whose live pixels lies in the box's columns is skipped (its blends
            # would change nothing)
            cols = box_columns(m[0], half_width(q, thr), x0)
            for r in range(r0, r1 + 1):
                if row_bits[r] & cols != 0:
                    dy = y0 + float(r) + 0.5 - m[1]
                    if row_hits(m[0], q, thr, inv_a, dy, x0):
                        for i in range(TILE):
                            dx = x0 + float(i) + 0.5 - m[0]
                            alpha, gexp = blend_alpha(q, o, dx, dy)
                            Ti = T[r, i]
                            nT = Ti * (1.0 - alpha)
                            # masks as 0/1 floats (see blend_alpha)
                            on = wp.where(alpha > 0.0, live[r, i], 0.0)
                            stop = wp.where(nT <= T_MIN, on, 0.0)
                            use = on - stop
                            w = use * alpha * Ti
                            c0[r, i] = c0[r, i] + w * col[0]
                            if wp.static(nch > 1):
                                c1[r, i] = c1[r, i] + w * col[1]
                            if wp.static(nch > 2):
                                c2[r, i] = c2[r, i] + w * col[2]
                            if wp.static(nch > 3):
                                c3[r, i] = c3[r, i] + w * col[3]
                            acc[r, i] = acc[r, i] + w
                            T[r, i] = wp.where(use > 0.0, nT, Ti)
                            last[r, i] = wp.where(use > 0.0, kf, last[r, i])
                            live[r, i] = live[r, i] - stop

        for r in range(TILE):
            y = int(y0) + r
            if y < height:
                for i in range(TILE):
                    x = int(x0) + i
                    if x < width:
                        cv = wp.vec4(c0[r, i], c1[r, i], c2[r, i], c3[r, i])
                        for c in range(wp.static(nch)):
                            out_color[cam, y, x, ch0 + c] = cv[c]
                        out_alpha[cam, y, x] = acc[r, i]
        # what the backward needs, in tile order: whole-tile stores, not pixel scatters
        out_T[t] = T
        out_last[t] = last

    return raster_forward


@kernel_factory
def backward_kernel(nch: int, absgrad: bool = False):
    """The backward kernel for groups of nch (1-4) channels, as `forward_kernel`; with
    `absgrad` it also sums each pixel's |dL/d means2d| per component (AbsGS), which costs two
    more sums in the pixel loop and so is compiled only when asked for."""

    @wp.kernel(module="unique", module_options=_OPTIONS)
    def raster_backward(
        tile_offsets: wp.array(dtype=wp.int32),
        flatten_ids: wp.array(dtype=wp.int32),
        pairs: wp.array(dtype=pair_vec),
        colors: wp.array2d(dtype=float),
        ch0: int,
        tiles_x: int,
        n_tiles: int,
        width: int,
        height: int,
        n_total: int,
        next_tile: wp.array(dtype=wp.int32),
        out_T: wp.array(dtype=tile_mat),
        out_last: wp.array(dtype=tile_mat),
        v_color: wp.array4d(dtype=float),
        v_alpha: wp.array3d(dtype=float),
        alpha_weight: float,
        v_means2d: wp.array(dtype=wp.vec2),
        v_conics: wp.array(dtype=wp.vec3),
        v_opacities: wp.array(dtype=float),
        v_colors: wp.array2d(dtype=float),
        v_means2d_abs: wp.array(dtype=wp.vec2),
    ):
        """Gradients of one tile, walking its list back to front.

        A pixel's loss depends on its colour C = Σ wⱼcⱼ (no background here) and alpha
        A = 1 − T_final = Σ wⱼ, with wⱼ = αⱼTⱼ; with g = dL/dC and ga = dL/dA, each blend's weight
        has the gradient uⱼ = g·cⱼ + ga, and
            dL/dcᵢ = wᵢ g,   dL/dαᵢ = Tᵢuᵢ − (Σⱼ₍ⱼ₎ᵢ₎ wⱼuⱼ) / (1 − αᵢ).
        Walking back to front, the sum over the blends behind is a running scalar, and
        Tᵢ = Tᵢ₊₁/(1 − αᵢ) from T_final (α ≤ 0.99 keeps the division safe). Forming uⱼ first
        matters: in ED mode g·cⱼ and ga are both ~ depth/alpha and cancel, and cancelling them
        per blend keeps float32 gradients as accurate as torch autograd's (1e-4); subtracting
        whole sums instead lost 1e-2.

        Channels ch0 .. ch0 + nch − 1 of the colours; the alpha gradient is counted with weight
        alpha_weight (1 in the first channel group, 0 in the others). The gradients accumulate
        in this thread's own buffers.
        """
        t = next_task(next_tile)
        if t >= n_total:
            return
        cam, x0, y0 = tile_origin(t, n_tiles, tiles_x)
        start = tile_offsets[t]

        T = out_T[t]
        stored_last = out_last[t]
        S = tile_mat(0.0)
        # pixels outside the image keep −1: no blend of theirs is walked back
        last = tile_mat(-1.0)
        g0 = tile_mat(0.0)
        g1 = tile_mat(0.0)
        g2 = tile_mat(0.0)
        g3 = tile_mat(0.0)
        ga = tile_mat(0.0)
        end = start
        for r in range(TILE):
            y = int(y0) + r
            if y < height:
                for i in range(TILE):
                    x = int(x0) + i
                    if x < width:
                        last[r, i] = stored_last[r, i]
                        end = wp.max(end, start + int(stored_last[r, i]) + 1)
                        g0[r, i] = v_color[cam, y, x, ch0]
                        if wp.static(nch > 1):
                            g1[r, i] = v_color[cam, y, x, ch0 + 1]
                        if wp.static(nch > 2):
                            g2[r, i] = v_color[cam, y, x, ch0 + 2]
                        if wp.static(nch > 3):
                            g3[r, i] = v_color[cam, y, x, ch0 + 3]
                        ga[r, i] = alpha_weight * v_alpha[cam, y, x]

        # the last blend of each row: rows whose pixels all stopped before a Gaussian skip it
        row_end = row_vec(-1.0)
        for r in range(TILE):
            for i in range(TILE):
                row_end[r] = wp.max(row_end[r], last[r, i])

        for kk in range(end - start):
            k = end - 1 - kk
            g = flatten_ids[k]
            p = pairs[k]
            m, q, thr, o, hy = unpack(p)
            col = wp.vec4(p[8], p[9], p[10], p[11])
            if ch0 != 0:  # later channel groups are not in the tile lists
                for c in range(wp.static(nch)):
                    col[c] = colors[g, ch0 + c]
            r0, r1 = reach_rows(m[1], hy, y0)
            kf = float(k - start)
            inv_a = 1.0 / q[0]
            # per-lane partial sums, reduced once per Gaussian: keeps the lane loop elementwise.
            # dσ/d(mean, conic) are products of a lane's dx and a row's dy, and dx is the same
            # on every row, so the lanes keep three moments of v_σ over the rows (Σ v, Σ v·dy,
            # Σ v·dy²) and the dx factors are applied once per Gaussian at the end.
            a_p0 = row_vec(0.0)
            a_p1 = row_vec(0.0)
            a_p2 = row_vec(0.0)
            a_o = row_vec(0.0)
            a_c0 = row_vec(0.0)
            a_c1 = row_vec(0.0)
            a_c2 = row_vec(0.0)
            a_c3 = row_vec(0.0)
            a_ax = row_vec(0.0)
            a_ay = row_vec(0.0)
            touched = int(0)
            for r in range(r0, r1 + 1):
                dy = y0 + float(r) + 0.5 - m[1]
                dy2 = dy * dy
                if kf <= row_end[r] and row_hits(m[0], q, thr, inv_a, dy, x0):
                    touched = 1
                    for i in range(TILE):
                        dx = x0 + float(i) + 0.5 - m[0]
                        alpha, gexp = blend_alpha(q, o, dx, dy)
                        alpha = wp.where(kf <= last[r, i], alpha, 0.0)
                        ra = 1.0 / (1.0 - alpha)
                        Tb = T[r, i] * ra
                        w = alpha * Tb
                        a_c0[i] = a_c0[i] + w * g0[r, i]
                        u = col[0] * g0[r, i] + ga[r, i]
                        if wp.static(nch > 1):
                            a_c1[i] = a_c1[i] + w * g1[r, i]
                            u = u + col[1] * g1[r, i]
                        if wp.static(nch > 2):
                            a_c2[i] = a_c2[i] + w * g2[r, i]
                            u = u + col[2] * g2[r, i]
                        if wp.static(nch > 3):
                            a_c3[i] = a_c3[i] + w * g3[r, i]
                            u = u + col[3] * g3[r, i]
                        v_al = Tb * u - S[r, i] * ra
                        # α = o·e^(−σ) unless clamped at 0.99; none at all if skipped
                        v_al = wp.where(alpha > 0.0, v_al, 0.0)
                        v_al = wp.where(o * gexp < ALPHA_MAX, v_al, 0.0)
                        a_o[i] = a_o[i] + gexp * v_al
                        v_sig = -alpha * v_al
                        a_p0[i] = a_p0[i] + v_sig
                        a_p1[i] = a_p1[i] + v_sig * dy
                        a_p2[i] = a_p2[i] + v_sig * dy2
                        if wp.static(absgrad):
                            a_ax[i] = a_ax[i] + wp.abs(v_sig * (q[0] * dx + q[1] * dy))
                            a_ay[i] = a_ay[i] + wp.abs(v_sig * (q[1] * dx + q[2] * dy))
                        S[r, i] = S[r, i] + w * u
                        T[r, i] = Tb
            # a Gaussian none of whose rows passed the tests has nothing to add
            if touched != 0:
                ones = row_vec(1.0)
                lane_dx = row_vec(0.0)
                for i in range(TILE):
                    lane_dx[i] = x0 + float(i) + 0.5 - m[0]
                s_vx = wp.dot(a_p0, lane_dx)  # Σ v_σ dx
                s_vy = wp.dot(a_p1, ones)  # Σ v_σ dy
                s_vxx = wp.dot(a_p0, wp.cw_mul(lane_dx, lane_dx))
                s_vxy = wp.dot(a_p1, lane_dx)
                s_vyy = wp.dot(a_p2, ones)
                # σ = ½(a dx² + c dy²) + b dx dy with dx = px − mx: dσ/dmx = −(a dx + b dy), ...
                v_means2d[g] = v_means2d[g] - wp.vec2(q[0] * s_vx + q[1] * s_vy, q[1] * s_vx + q[2] * s_vy)
                v_conics[g] = v_conics[g] + wp.vec3(0.5 * s_vxx, s_vxy, 0.5 * s_vyy)
                v_opacities[g] = v_opacities[g] + wp.dot(a_o, ones)
                if wp.static(absgrad):
                    v_means2d_abs[g] = v_means2d_abs[g] + wp.vec2(wp.dot(a_ax, ones), wp.dot(a_ay, ones))
                v_col = wp.vec4(wp.dot(a_c0, ones), wp.dot(a_c1, ones), wp.dot(a_c2, ones), wp.dot(a_c3, ones))
                for c in range(wp.static(nch)):
                    v_colors[g, ch0 + c] = v_colors[g, ch0 + c] + v_col[c]

    return raster_backward


def forward(tile_offsets, flatten_ids, pairs, colors, channels, tiles_x, n_tiles, width, height,
            next_tile, out_color, out_alpha, out_T, out_last):
    """One thread's share of the forward for channels (ch0, nch): tiles from the counter
    next_tile until all are done."""
    ch0, nch = channels
    n_total = tile_offsets.shape[0] - 1
    wp.launch(forward_kernel(nch), n_total,
              inputs=[tile_offsets, flatten_ids, pairs, colors, ch0, tiles_x, n_tiles, width, height,
                      n_total, next_tile],
              outputs=[out_color, out_alpha, out_T, out_last], device=DEVICE)


def backward(tile_offsets, flatten_ids, pairs, colors, channels, tiles_x, n_tiles, width, height,
             next_tile, out_T, out_last, v_color, v_alpha, alpha_weight, grads, absgrad=False):
    """One thread's share of the backward, as `forward`; grads are its own buffers
    (v_means2d, v_conics, v_opacities, v_colors, v_means2d_abs: only written with absgrad)."""
    ch0, nch = channels
    n_total = tile_offsets.shape[0] - 1
    wp.launch(backward_kernel(nch, absgrad), n_total,
              inputs=[tile_offsets, flatten_ids, pairs, colors, ch0, tiles_x, n_tiles, width, height,
                      n_total, next_tile, out_T, out_last, v_color, v_alpha, alpha_weight],
              outputs=list(grads), device=DEVICE)
