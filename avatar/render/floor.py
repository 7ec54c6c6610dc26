"""The ground plane behind a rendered figure: a receding checker at the feet's level with soft
contact shadows, drawn per pixel by intersecting camera rays with the plane y = level.

The checker is box-filtered over each pixel's footprint (the analytic filtered checker of
Iñigo Quilez, "filterable procedurals"), so it does not shimmer as it recedes, and fades into
the background with distance so there is no hard horizon. The floor is a backdrop only: the
figure is composited over it, so it never hides the feet, and alpha and depth layers keep
describing the figure alone.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from splat_cpu import KERNEL_OPTIONS, exp_neg

CELL = wp.constant(0.5)  # metres per checker square
FADE = wp.constant(9.0)  # metres from the camera at which the floor has faded to 1/e
# the two squares: the background moved this far toward mid-grey
TONE_A = wp.constant(0.10)
TONE_B = wp.constant(0.22)
SHADOW_RGB = wp.constant(wp.vec3(0.1, 0.1, 0.12))
# contact shadows: (SMPL joint, radius at contact in metres, opacity at contact): the pelvis
# casts a broad soft one, the ankles and feet small dark ones
SPOTS = ((0, 0.22, 0.45), (7, 0.07, 0.5), (8, 0.07, 0.5), (10, 0.06, 0.5), (11, 0.06, 0.5))


def floor_level(joints: np.ndarray, sole: float) -> float:
    """The floor's height: the lowest any ankle or foot joint gets, plus `sole`, the rest
    body's sole below those joints (negative)."""
    return float(joints[:, [7, 8, 10, 11], 1].min()) + sole


# lane loops stay loops, for the vectoriser (as in splat_cpu.raster)
wp.set_module_options({**KERNEL_OPTIONS, "max_unroll": 1})


@wp.func
def _tri(p: float):
    h = p * 0.5
    return wp.abs(h - wp.floor(h) - 0.5)


@wp.func
def _filtered_square(x: float, w: float):
    """The mean of sign(sin(πx)) over [x - w/2, x + w/2] (x, w in cells): a box-filtered checker
    axis, so squares blend to grey where a pixel covers several."""
    return (_tri(x - 0.5 * w) - _tri(x + 0.5 * w)) * (2.0 / w)


LANES = 16  # pixels of a row composited at once: one AVX-512 vector (see `_composite`)
lane_row = wp.types.vector(length=LANES, dtype=float)


@wp.func
def _exp_neg(x: float):
    """e^(−x) for x ≥ 0, in code that vectorises: splat_cpu's exp_neg covers [0, 6], so beyond
    6 a second factor; beyond 12 it stays at e^(−12) (6e-6, nothing in 8 bits)."""
    return exp_neg(wp.min(x, 6.0)) * exp_neg(wp.min(wp.max(x - 6.0, 0.0), 6.0))


@wp.func
def _spot_falloff(e: float):
    """A contact shadow's e^(−e) within its reach (e < 9, 3 sigma), else 0."""
    return wp.where(e < 9.0, _exp_neg(e), 0.0)


@wp.func
def _floor_over(bg: float, shadow: float, tone: float, lit: float, shows: float):
    """One channel behind a pixel: the background moved toward mid-grey by the checker's tone,
    darkened toward the shadow colour where unlit, wherever the floor shows (shows 1), else
    the background (shows 0)."""
    floor = bg + (0.5 - bg) * tone
    return bg + shows * (floor * lit + shadow * (1.0 - lit) - bg)


@wp.kernel
def _composite(premul: wp.array2d(dtype=wp.vec3), alpha: wp.array2d(dtype=float), Rt: wp.mat33, lens: wp.vec4,
               eye: wp.vec3, height: float, has_floor: int, bg: wp.vec3, spots: wp.array(dtype=wp.vec4),
               boxes: wp.array(dtype=wp.vec4i), out: wp.array2d(dtype=wp.vec3)):
    # One thread per row (warp's CPU threads cost too much to spend one a pixel), LANES pixels
    # at a time: the lane loops have a constant trip count and no branches, so clang turns
    # each step into one vector op (the per-pixel branches of a plain loop kept it scalar:
    # 8.4-11 -> 4.4-4.8 ms a 512² frame, of which 2.4 the loads and stores alone). spots: x, z, 1 / (2 r²), opacity, each only inside its pixel
    # box (first and last row, first and last column). Rt: the camera's rotation to the world,
    # lens: fx, fy, cx, cy; height: the eye's above the floor.
    i = wp.tid()
    width = out.shape[1]
    # the row's rays, d = Rt·((j + 0.5 − cx)/fx, v, 1) = u·Rt[:, 0] + row
    row = Rt * wp.vec3(0.0, (float(i) + 0.5 - lens[3]) / lens[1], 1.0)
    active = int(0)  # the spots whose boxes take in this row, as bits
    for k in range(spots.shape[0]):
        if i >= boxes[k][0] and i <= boxes[k][1]:
            active = active | (1 << k)
    for c in range(0, width, LANES):
        # the last chunk ends at the row's end, overlapping the one before when the width is no
        # multiple of LANES (it computes the same pixels again): every chunk is whole, with no
        # per-lane bounds in the lane loops
        j0 = wp.min(c, width - LANES)
        clear = lane_row()
        rx = lane_row()
        rz = lane_row()
        rw = lane_row(1.0)  # (1 where the ray misses: the checker's filter divides by it)
        fade = lane_row(-1.0)
        for l in range(LANES):
            clear[l] = 1.0 - alpha[i, j0 + l]
        if has_floor != 0:
            # where each pixel's ray meets the floor, the pixel's footprint there (in cells,
            # stretched at grazing angles) and the distance fade; fade −1: the ray misses
            for l in range(LANES):
                u = (float(j0 + l) + 0.5 - lens[2]) / lens[0]
                d = wp.vec3(u * Rt[0, 0] + row[0], u * Rt[1, 0] + row[1], u * Rt[2, 0] + row[2])
                hit = wp.where(height > 1.0e-3, wp.where(d[1] < -1.0e-4, 1.0, 0.0), 0.0)
                along = height / wp.where(hit > 0.0, -d[1], 1.0)
                norm = wp.length(d)
                reach = along * norm
                rx[l] = eye[0] + along * d[0]
                rz[l] = eye[2] + along * d[2]
                w = reach / (lens[0] * CELL) / wp.max(-d[1] / norm, 0.02)
                rw[l] = wp.where(hit > 0.0, wp.max(w, 1.0e-3), 1.0)
                fade[l] = wp.where(hit > 0.0, _exp_neg((reach / FADE) * (reach / FADE)), -1.0)
        # behind a pixel the figure covers to within 1/1024 the floor cannot show in 8 bits;
        # fade < 0: the pixel's ray misses the floor
        shows = lane_row()
        n_show = float(0.0)
        for l in range(LANES):
            shows[l] = wp.where(clear[l] > 0.0009765625, wp.where(fade[l] >= 0.0, 1.0, 0.0), 0.0)
            n_show += shows[l]
        back_r = lane_row(bg[0])
        back_g = lane_row(bg[1])
        back_b = lane_row(bg[2])
        if n_show > 0.0:
            lit = lane_row(1.0)
            for k in range(spots.shape[0]):
                if (active >> k) & 1 != 0 and j0 + LANES - 1 >= boxes[k][2] and j0 <= boxes[k][3]:
                    s = spots[k]
                    for l in range(LANES):
                        dx = rx[l] - s[0]
                        dz = rz[l] - s[1]
                        lit[l] = lit[l] * (1.0 - s[3] * _spot_falloff((dx * dx + dz * dz) * s[2]))
            for l in range(LANES):
                checker = _filtered_square(rx[l] / CELL, rw[l]) * _filtered_square(rz[l] / CELL, rw[l])
                tone = fade[l] * (0.5 * (TONE_A + TONE_B) - 0.5 * (TONE_B - TONE_A) * checker)
                back_r[l] = _floor_over(bg[0], SHADOW_RGB[0], tone, lit[l], shows[l])
                back_g[l] = _floor_over(bg[1], SHADOW_RGB[1], tone, lit[l], shows[l])
                back_b[l] = _floor_over(bg[2], SHADOW_RGB[2], tone, lit[l], shows[l])
        for l in range(LANES):
            out[i, j0 + l] = premul[i, j0 + l] + clear[l] * wp.vec3(back_r[l], back_g[l], back_b[l])


class Backdrop:
    """What a figure is composited over for one motion: the background colour, with or without
    the floor (at height `level`) and the frame's contact shadows."""

    def __init__(self, background, level: float | None):
        from splat_cpu import init_warp

        init_warp()
        self.bg = wp.vec3(*[float(c) for c in background])
        self.level = level

    def spots(self, joints: np.ndarray, view: np.ndarray, K: np.ndarray, width: int, height: int):
        """The contact shadows of one frame, each widening and fading as its joint rises above
        the floor: (n, 4) float32 x, z, 1 / (2 r²), opacity, and (n, 4) int32 pixel boxes (first
        and last row, first and last column) outside which each is below exp(-9)."""
        rows, boxes = [], []
        for j, radius, strength in SPOTS:
            h = max(float(joints[j, 1]) - self.level, 0.0)
            r = radius * (1 + h)
            x, z = float(joints[j, 0]), float(joints[j, 2])
            reach = 3 * r * math.sqrt(2)  # e = d²/(2r²) < 9 within this distance
            corners = np.array([[x + sx * reach, self.level, z + sz * reach, 1.0] for sx in (-1, 1) for sz in (-1, 1)])
            cam = (view @ corners.T)[:3]
            if (cam[2] <= 1e-3).any():  # the box reaches behind the camera: test every pixel
                box = (0, height - 1, 0, width - 1)
            else:
                uv = (K @ cam)[:2] / cam[2]
                box = (int(uv[1].min()) - 1, int(uv[1].max()) + 1, int(uv[0].min()) - 1, int(uv[0].max()) + 1)
            rows.append((x, z, 0.5 / (r * r), strength * math.exp(-3.0 * h)))
            boxes.append(box)
        return np.asarray(rows, dtype=np.float32), np.asarray(boxes, dtype=np.int32)

    def composite(self, premul: np.ndarray, alpha: np.ndarray, view: np.ndarray, K: np.ndarray,
                  joints: np.ndarray) -> np.ndarray:
        """The figure (premultiplied rgb (H, W, 3), alpha (H, W, 1), float32) over the backdrop
        seen by camera (view (4, 4), K (3, 3)) in the frame whose joints are (24, 3): rgb
        (H, W, 3) float32."""
        H, W = alpha.shape[:2]
        if W < LANES:
            raise ValueError(f"Backdrop.composite: frames at least {LANES} pixels wide, got {W}")
        R = view[:3, :3]
        eye = -R.T @ view[:3, 3]
        if self.level is not None:
            spots, boxes = self.spots(joints, view, K, W, H)
        else:
            spots, boxes = np.zeros((0, 4), np.float32), np.zeros((0, 4), np.int32)
        out = np.empty((H, W, 3), dtype=np.float32)
        wp.launch(_composite, dim=H, device="cpu",
                  inputs=[wp.array(np.ascontiguousarray(premul, dtype=np.float32), dtype=wp.vec3, device="cpu",
                                   copy=False),
                          wp.array(np.ascontiguousarray(alpha[..., 0], dtype=np.float32), dtype=float, device="cpu",
                                   copy=False),
                          wp.mat33(*R.T.reshape(-1).tolist()),
                          wp.vec4(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])),
                          wp.vec3(*eye.tolist()), float(eye[1] - (self.level or 0.0)), int(self.level is not None),
                          self.bg, wp.array(spots, dtype=wp.vec4, device="cpu"),
                          wp.array(boxes, dtype=wp.vec4i, device="cpu"),
                          wp.array(out, dtype=wp.vec3, device="cpu", copy=False)])
        return out
