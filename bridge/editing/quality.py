"""How flawed a motion is: the measures published for generated motions' feet and floor, and
jitter, so that a user sees what a clip suffers from (``motion2avatar info --quality``).

Heights are measured from a floor: given, or estimated (:func:`floor_height`) as a robust low
percentile of the feet's lowest point, not the single lowest frame. The feet are SMPL's ankles
and balls of the feet (joints 7, 8, 10, 11); their soles lie :data:`SOLE` below them at rest.
Without a body mesh the lowest point of a frame is taken at the feet's soles.
"""

from __future__ import annotations

import numpy as np

from bridge.motion import Motion

__all__ = ["FEET", "SOLE", "floor_height", "quality"]

FEET = (7, 10, 8, 11)  # left ankle, left ball of the foot, right ankle, right ball of the foot
# How far the sole lies below those joints at rest (metres): the default body's, from its
# lowest vertex (avatar/body/assets), for a skeleton without a body.
SOLE = np.array([0.071, 0.024, 0.071, 0.024])


def floor_height(joints: np.ndarray, sole=SOLE) -> float:
    """The floor under joints (T, 24, 3): the 5th percentile over frames of the feet's lowest
    sole, robust to the odd frame that dips through."""
    low = (joints[:, list(FEET), 1] - np.asarray(sole)).min(1)
    return float(np.percentile(low, 5))


def quality(m: Motion, floor: float | None = None, sole=SOLE) -> dict:
    """The flaws of a motion, as published:

    - ``skating_ratio`` (GMD, OmniControl): the share of frame pairs in which a ball of a foot
      (joints 10, 11) is below 5 cm in both frames and moves faster than 0.5 m/s across the
      floor, in the frame and in a 5-frame mean. Heights are those of the joints above the
      floor plus their sole height at rest, as in those papers' HumanML3D joints (floor at the
      lowest foot joint);
    - ``sliding_mm`` (MANN): the mean over frames of each ball's step across the floor weighted
      by 2 - 2^(h / 2.5 cm) where that is positive (h: its sole's height), in millimetres;
    - ``penetration_mm`` / ``floating_mm`` (PhysDiff): the mean depth of the lowest sole below
      the floor over all frames, and its mean height above it over the frames where a sole is
      within 5 cm of the floor and slower than 0.5 m/s (standing);
    - ``jitter``: the mean jerk of all joints, m/s^3 (its scale grows with speed: compare a clip
      with others of its kind);
    - ``floor_m``: the floor's height used.
    """
    from scipy.ndimage import uniform_filter1d  # scipy's start-up only when measuring

    J = m.joints()
    sole = np.asarray(sole, dtype=np.float64)
    level = floor_height(J, sole) if floor is None else float(floor)
    soles = J[:, list(FEET), 1] - sole - level  # (T, 4): each sole's height above the floor
    balls = J[:, [10, 11]]
    h = soles[:, [1, 3]]  # 0 with the foot flat, as GMD's HumanML3D joints have it (floor at the lowest foot joint)
    step = np.linalg.norm(np.diff(balls[..., [0, 2]], axis=0), axis=-1)  # (T-1, 2)
    v = step * m.fps
    mean = uniform_filter1d(v, 5, axis=0, mode="constant")  # GMD's 5-frame mean, zero beyond the ends
    skating = ((h[1:] < 0.05) & (h[:-1] < 0.05) & (v > 0.5) & (mean > 0.5)).any(1)
    w = np.clip(2 - 2 ** (soles[1:, [1, 3]] / 0.025), 0, 1)
    low = soles.min(1)
    speed = np.zeros(soles.shape)
    if len(J) > 1:
        speed[1:] = np.linalg.norm(np.diff(J[:, list(FEET)][..., [0, 2]], axis=0), axis=-1) * m.fps
    standing = ((soles < 0.05) & (speed < 0.5)).any(1)
    jerk = np.linalg.norm(np.diff(J, n=3, axis=0), axis=-1).mean() * m.fps**3 if len(J) > 3 else 0.0
    return {"skating_ratio": round(float(skating.mean()), 4) if len(skating) else 0.0,
            "sliding_mm": round(float((step * w).sum(1).mean() * 1000), 3) if len(step) else 0.0,
            "penetration_mm": round(float(np.maximum(-low, 0).mean() * 1000), 3),
            "floating_mm": round(float(np.maximum(low[standing], 0).mean() * 1000), 3) if standing.any() else 0.0,
            "jitter": round(float(jerk), 1), "floor_m": round(level, 4)}
