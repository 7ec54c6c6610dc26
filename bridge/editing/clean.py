"""Cleaning a generated motion: a body on the floor, feet that stay planted, less jitter.

On SMPL motions (:class:`bridge.motion.Motion`) and their forward kinematics, in metres, Y up.
The feet are SMPL's ankles (7, 8) and balls of the feet (10, 11); ``sole`` is how far below
each of those joints the sole lies at rest (:data:`bridge.editing.quality.SOLE`, or the body's
own: :func:`avatar.body.motion.sole_heights`). The steps of :func:`clean`, each optional:

1. Floor: the 5th percentile over frames of the body's lowest point (a mesh's, given as
   `lowest`) or of the feet's soles (:func:`bridge.editing.quality.floor_height`), robust to
   the odd frame that dips through; or given. The motion is moved so that the floor is at 0.
2. Contacts (:func:`detect_contacts`): per foot joint, near the floor and not fast, with
   hysteresis and a minimum duration; or given (HumanML3D's channels 259-262). Found before
   smoothing, which would blur a planted foot into a slow slide.
3. Jitter (:func:`smooth`): a zero-lag Savitzky-Golay filter (a local cubic fit over 0.25 s)
   on every joint's rotation (unit quaternions made continuous in sign, renormalised) and on
   the root, when the motion is rougher than real mocap (:func:`roughness`); a cubic follows
   a fast motion's peak where an average would flatten it. Before the feet are locked, so
   that it cannot move a locked foot.
4. Feet (:func:`lock_feet`): each contact run pins its joint to one point on the floor (a run
   that slides farther than a leg could follow is split, :func:`split_slides`), the legs are
   solved by analytic two-bone IK on the skeleton (rotations only: bone lengths stay the
   skeleton's), the correction is carried from one contact to the next through the swing,
   and the root moves, by as little as needed, only where a leg cannot reach.
5. The body on the floor: with `lowest`, the body is raised wherever its lowest point would
   be below the floor (eased over 0.1 s), so that no vertex goes through it.

Measured with :func:`bridge.editing.quality.quality` on MDM's outputs and real mocap:
benchmarks/clean.py.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from bridge.editing.quality import FEET, SOLE, floor_height
from bridge.ik import rotation_between
from bridge.motion import Motion
from bridge.rotations import axis_angle_to_matrix, axis_angle_to_quat, matrix_to_axis_angle, quat_to_axis_angle
from bridge.skeleton import NUM_JOINTS, PARENTS, forward_kinematics

__all__ = ["CleanReport", "clean", "detect_contacts", "split_slides", "held_positions", "lock_feet", "reach_shift",
           "two_bone_ik", "ground_lift", "eased", "smooth", "roughness", "ROUGH"]

LEGS = ((1, 4, 7), (2, 5, 8))  # hip, knee, ankle
# Contacts: (enter height, stay height, enter speed, stay speed) of a sole above the floor (m)
# and across it (m/s), for the ankles and for the balls of the feet. A foot that slides slower
# than the stay speed is held: that is the generated slide a contact must catch. The stay speed
# is GMD's skating threshold: faster than that a low foot is a step (real mocap's swing foot,
# low as it passes, moves faster), or a slide of the kind real dancers make.
ANKLE_CONTACT = BALL_CONTACT = (0.03, 0.05, 0.3, 0.5)
# Pins: a contact run holds its joint within SPLIT m of where it began; a foot that slides
# farther steps (is let go) for STEP s to a new pin, lifted by at most LIFT m.
SPLIT, STEP, LIFT = 0.10, 0.15, 0.06
# Roughness (root-relative joint acceleration over speed, per frame at 20 fps) above which the
# motion is smoothed: real mocap measures 0.41 (HumanML3D) and 0.47 (an AIST++ dance), MDM's
# outputs 0.32-0.63 (benchmarks/clean.py).
ROUGH = 0.6


def _runs(mask: np.ndarray):
    """(start, end) of the runs of True in a 1-D mask, end exclusive."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _hysteresis(h: np.ndarray, v: np.ndarray, enter_h, stay_h, enter_v, stay_v) -> np.ndarray:
    on, out = False, np.zeros(len(h), bool)
    for t in range(len(h)):
        on = (h[t] < stay_h and v[t] < stay_v) if on else (h[t] < enter_h and v[t] < enter_v)
        out[t] = on
    return out


def detect_contacts(J: np.ndarray, fps: float, sole=SOLE, *, ankle=ANKLE_CONTACT, ball=BALL_CONTACT,
                    min_seconds: float = 0.1) -> np.ndarray:
    """Contacts (T, 4) of FEET for joints (T, 24, 3) over a floor at 0: a joint is down from a
    frame where its sole is within the enter height of the floor and moves slower than the
    enter speed (across the floor), until it rises above the stay height or moves faster than
    the stay speed (`ankle`, `ball`: those four numbers). A ball of the foot is down too while
    its ankle is and it is within its stay height (a flat foot). Runs shorter than
    `min_seconds` are dropped."""
    h = J[:, list(FEET), 1] - np.asarray(sole)
    v = np.zeros(h.shape)
    if len(J) > 1:
        step = np.linalg.norm(np.diff(J[:, list(FEET)][..., [0, 2]], axis=0), axis=-1) * fps
        v[1:-1] = 0.5 * (step[1:] + step[:-1])
        v[0], v[-1] = step[0], step[-1]
    contact = np.stack([_hysteresis(h[:, k], v[:, k], *(ankle if k % 2 == 0 else ball)) for k in range(4)], 1)
    for a, b in ((0, 1), (2, 3)):
        contact[:, b] |= contact[:, a] & (h[:, b] < ball[1])
    return _drop_short(contact, max(1, round(min_seconds * fps)))


def _drop_short(contact: np.ndarray, frames: int) -> np.ndarray:
    contact = contact.copy()
    for k in range(contact.shape[1]):
        for s, e in _runs(contact[:, k]):
            if e - s < frames:
                contact[s:e, k] = False
    return contact


def split_slides(contact: np.ndarray, J: np.ndarray, fps: float, reach: float = SPLIT) -> np.ndarray:
    """Contacts (T, 4) whose runs each stay within `reach` (m, across the floor) of where they
    began: a foot that slides farther is let go for STEP seconds (it steps to a new pin)
    wherever it has slid that far, so that no pin is farther from the motion's foot than a leg
    can follow without moving the body."""
    contact = contact.copy()
    P = J[:, list(FEET)][..., [0, 2]]
    gap = max(1, round(STEP * fps))
    for k in range(4):
        for s, e in _runs(contact[:, k]):
            a = t = s
            while t < e:
                if np.linalg.norm(P[t, k] - P[a, k]) > reach:
                    contact[t:min(t + gap, e), k] = False
                    a = t = min(t + gap, e)
                else:
                    t += 1
    return contact


def roughness(m: Motion) -> float:
    """The mean root-relative joint acceleration over the mean speed, per frame at 20 fps: how
    much a motion shakes for how much it moves (a fast dance is not rough for being fast)."""
    r = m.resample(20.0) if m.fps != 20.0 else m
    J = r.joints()
    J = J - J[:, :1]
    if len(J) < 3:
        return 0.0
    vel = np.linalg.norm(np.diff(J, 1, axis=0), axis=-1).mean()
    return float(np.linalg.norm(np.diff(J, 2, axis=0), axis=-1).mean() / max(vel, 1e-9))


def smooth(m: Motion, seconds: float = 0.25) -> Motion:
    """Zero-lag Savitzky-Golay smoothing (cubic, over `seconds`) of every joint's rotation, as
    unit quaternions made continuous in sign and renormalised, and of the root's translation:
    a local cubic fit removes frame-to-frame noise but follows a fast swing's peak, which an
    average over the same window would flatten."""
    from scipy.signal import savgol_filter

    window = 2 * int(seconds * m.fps / 2) + 1
    if window < 5 or m.num_frames < window:
        return m
    q = axis_angle_to_quat(m.poses)
    flip = np.cumsum(np.concatenate([np.zeros((1, NUM_JOINTS)), (q[1:] * q[:-1]).sum(-1) < 0]), 0) % 2
    q = savgol_filter(np.where(flip[..., None] == 1, -q, q), window, 3, axis=0, mode="interp")
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return replace(m, poses=quat_to_axis_angle(q), trans=savgol_filter(m.trans, window, 3, axis=0, mode="interp"))


def eased(on: np.ndarray, fade: int) -> np.ndarray:
    """Weights (T,) of a mask's runs: 1 inside, eased in over a run's first `fade` frames and
    out over its last (smoothstep), 0 outside."""
    w = np.zeros(len(on))
    for a, b in _runs(on):
        x = np.clip(np.minimum(np.arange(1, b - a + 1), np.arange(b - a, 0, -1)) / (fade + 1), 0, 1)
        w[a:b] = x * x * (3 - 2 * x)
    return w


def held_positions(J: np.ndarray, on: np.ndarray, height: float, fade: int, carried=None) -> np.ndarray:
    """Where a joint (T, 3) is held: over each run of `on`, one point, its mean position over
    the run on the floor (`height` above 0).

    Across the floor, between runs the joint moves as the motion moves it plus an offset that
    goes linearly from the last run's to the next one's, so that the correction is spread over
    the swing and never jumps (before the first and after the last run it holds). A foot that
    so travels farther than the motion moved it is lifted, by that extra distance (at most
    LIFT m) at the middle of the swing: it steps rather than slides. In height, the pin is eased
    in over a run's first `fade` frames and out over its last, and is zero between runs, so
    that a foot that lifts rises as the motion lifts it.

    `carried`: optional (T, 3) corrections, NaN where none, that the joint takes where it is not
    held itself (an ankle carried by its held ball of the foot), as they are."""
    T = len(J)
    runs = _runs(on)
    offset = np.full((T, 3), np.nan)
    if carried is not None:
        offset[~on] = carried[~on]
    for a, b in runs:
        pin = J[a:b].mean(0)
        pin[1] = height
        offset[a:b] = pin - J[a:b]
    known = np.flatnonzero(np.isfinite(offset[:, 0]))
    if not len(known):
        return J.copy()
    out = J.copy()
    for k in (0, 2):
        out[:, k] += np.interp(np.arange(T), known, offset[known, k])
    out[:, 1] += np.nan_to_num(offset[:, 1]) * np.where(on, eased(on, fade), 0.0)
    out[~on, 1] += np.nan_to_num(offset[~on, 1])  # carried, as it is
    for (_, b), (a, _) in zip(runs[:-1], runs[1:]):
        extra = np.linalg.norm(offset[a, [0, 2]] - offset[b - 1, [0, 2]])
        out[b:a, 1] += min(LIFT, extra) * np.sin(np.pi * np.arange(1, a - b + 1) / (a - b + 1))
    return out


def lock_feet(m: Motion, contacts: np.ndarray, *, sole=SOLE) -> Motion:
    """Hold each foot where its contacts (T, 4) of FEET put it, on a floor at 0, by analytic
    two-bone IK on the skeleton (only rotations change: bone lengths stay the skeleton's).

    Each contact run of an ankle or a ball of the foot holds it at one point (:func:`held_positions`):
    its mean position over the run, on the floor (its sole's height above 0); between runs the
    correction moves linearly from one run's to the next's while the foot is in the air. With
    the heel up and the ball down, the ankle goes where the ball's pin puts it, the foot as it
    is; with both down, the ankle's pin goes round the ball's to the foot's own length (a foot
    pivots on its ball). The leg reaches the ankle's target with the knee in its current bend
    plane (law of cosines), the thigh and shin turned by the smallest rotations onto their new
    directions; the foot keeps its world orientation, turned by the smallest rotation that
    points it at the ball's target. Where a target is out of the leg's reach the root moves
    towards it by the shortfall, the smallest shift that brings both feet within reach
    (smoothed over time, then any rest added as it is), and no more."""
    sole = np.asarray(sole, dtype=np.float64)
    R = axis_angle_to_matrix(m.poses)
    rest = m.skeleton
    G, J = forward_kinematics(R, rest, m.trans)
    legs = []
    for side, (hip, knee, ankle) in enumerate(LEGS):
        toe = FEET[2 * side + 1]
        fade = max(1, round(0.15 * m.fps))
        toe_target = held_positions(J[:, toe], contacts[:, 2 * side + 1], sole[2 * side + 1], fade)
        # the heel up, the toe down: the ankle goes where the toe's pin puts it, the foot as it is
        carried = np.where(contacts[:, 2 * side + 1, None], toe_target - J[:, toe], np.nan)
        target = held_positions(J[:, ankle], contacts[:, 2 * side], sole[2 * side], fade, carried)
        # both down: the ball of the foot holds its pin, and the ankle's goes round it to the
        # foot's own length (a foot pivots on its ball), so that the foot turned onto the toe's
        # pin puts the toe exactly there, neither into the floor nor off its pin
        both = contacts[:, 2 * side] & contacts[:, 2 * side + 1]
        L = np.linalg.norm(rest[toe] - rest[ankle])
        dy = toe_target[:, 1] - target[:, 1]
        flat = np.sqrt(np.maximum(L * L - dy * dy, 0.0))
        across = target[:, [0, 2]] - toe_target[:, [0, 2]]
        n = np.linalg.norm(across, axis=-1, keepdims=True)
        ok = both & (n[:, 0] > 1e-9)
        target[np.ix_(ok, [0, 2])] = toe_target[np.ix_(ok, [0, 2])] + across[ok] / n[ok] * flat[ok, None]
        legs.append((hip, knee, ankle, toe, target, toe_target))
    # 1. The root: moved only where a leg cannot reach its target, by the smallest shift.
    reaches = [np.linalg.norm(rest[knee] - rest[hip]) + np.linalg.norm(rest[ankle] - rest[knee])
               for hip, knee, ankle, *_ in legs]
    targets = [leg[4] for leg in legs]
    shift = reach_shift([J[:, leg[0]] for leg in legs], targets, reaches)
    if np.abs(shift).max() > 0:
        from scipy.ndimage import gaussian_filter1d

        m = replace(m, trans=m.trans + gaussian_filter1d(shift, max(0.05 * m.fps, 1.0), axis=0, mode="nearest"))
        G, J = forward_kinematics(R, rest, m.trans)
        rest_of_it = reach_shift([J[:, leg[0]] for leg in legs], targets, reaches)  # what smoothing left short
        if np.abs(rest_of_it).max() > 0:
            m = replace(m, trans=m.trans + rest_of_it * 1.001)
            G, J = forward_kinematics(R, rest, m.trans)
    poses = m.poses.copy()
    # 2. Each leg by two-bone IK; the foot as it was in the world, turned to point at the toe's target.
    for hip, knee, ankle, toe, target, toe_target in legs:
        turn_hip, turn_knee, K_new = two_bone_ik(J[:, hip], J[:, knee], J[:, ankle], target)
        G_hip = turn_hip @ G[:, hip]
        G_knee = turn_knee @ turn_hip @ G[:, knee]
        A_new = K_new + np.einsum("tij,j->ti", G_knee, rest[ankle] - rest[knee])
        G_ankle = rotation_between(J[:, toe] - J[:, ankle], toe_target - A_new) @ G[:, ankle]
        parent = G[:, PARENTS[hip]]
        poses[:, hip] = matrix_to_axis_angle(np.swapaxes(parent, -1, -2) @ G_hip)
        poses[:, knee] = matrix_to_axis_angle(np.swapaxes(G_hip, -1, -2) @ G_knee)
        poses[:, ankle] = matrix_to_axis_angle(np.swapaxes(G_knee, -1, -2) @ G_ankle)
    return replace(m, poses=poses)


def reach_shift(hips: list, targets: list, reaches: list, margin: float = 0.999) -> np.ndarray:
    """The smallest shift (T, 3) of a body that brings each leg's target (T, 3) within `margin`
    times its reach (m) of its hip (T, 3): projections onto each leg's ball of reach in turn,
    which converge to the nearest point of their intersection."""
    shift = np.zeros_like(np.asarray(hips[0], dtype=np.float64))
    for _ in range(8):
        for hip, target, reach in zip(hips, targets, reaches):
            d = target - (hip + shift)
            n = np.linalg.norm(d, axis=-1, keepdims=True)
            shift += d * (np.maximum(n - margin * reach, 0.0) / np.maximum(n, 1e-12))
    return shift


def two_bone_ik(H: np.ndarray, K: np.ndarray, A: np.ndarray, target: np.ndarray):
    """Analytic two-bone IK of legs (or arms) posed with hip H, knee K and ankle A (T, 3):
    (turn_hip, turn_knee (T, 3, 3), new knee (T, 3)). The thigh turns by turn_hip about H and
    then the shin by turn_knee about the new knee (world rotations, to be pre-multiplied onto
    the bones' own) so that the ankle reaches `target`, clamped into the leg's reach; the knee
    stays in its current bend plane, at the angle the law of cosines gives. Only rotations:
    the bones keep their lengths."""
    a = np.linalg.norm(K - H, axis=-1)
    b = np.linalg.norm(A - K, axis=-1)
    d = np.clip(np.linalg.norm(target - H, axis=-1), np.abs(a - b) + 1e-6, a + b - 1e-6)
    u = (target - H) / np.maximum(np.linalg.norm(target - H, axis=-1, keepdims=True), 1e-12)
    bend = (K - H) - ((K - H) * u).sum(-1, keepdims=True) * u  # towards the current knee
    straight = np.linalg.norm(bend, axis=-1) < 1e-9
    bend = np.where(straight[:, None], np.cross(u, [1.0, 0.0, 0.0]), bend)
    v = bend / np.linalg.norm(bend, axis=-1, keepdims=True)
    cos_hip = np.clip((a * a + d * d - b * b) / (2 * a * d), -1, 1)
    K_new = H + a[:, None] * (cos_hip[:, None] * u + np.sqrt(1 - cos_hip**2)[:, None] * v)
    turn_hip = rotation_between(K - H, K_new - H)
    turn_knee = rotation_between(np.einsum("tij,tj->ti", turn_hip, A - K), target - K_new)
    return turn_hip, turn_knee, K_new


@dataclass
class CleanReport:
    """What :func:`clean` found and did."""

    floor: float  # the floor's height in the input, metres
    contacts: np.ndarray  # (T, 4) of FEET, found or given
    held: np.ndarray  # (T, 4) the frames each joint was held at a pin (contacts split where they slide)
    smoothed: bool
    roughness: float
    raised: float = 0.0  # the most the body was raised to keep it above the floor, metres

    def describe(self) -> str:
        """One line: the floor, contacts found per foot and their share of the frames, and
        whatever else was done."""
        parts = []
        for side, (a, b) in (("left", (0, 1)), ("right", (2, 3))):
            down = self.contacts[:, a] | self.contacts[:, b]
            parts.append(f"{side} foot {len(_runs(down))} ({100 * down.mean():.0f}% of frames)")
        return (f"floor at {self.floor:+.3f} m; contacts: {', '.join(parts)}"
                + (f"; smoothed (roughness {self.roughness:.2f} > {ROUGH})" if self.smoothed else "")
                + (f"; raised up to {1000 * self.raised:.0f} mm above the floor" if self.raised > 5e-4 else ""))


def ground_lift(depth: np.ndarray, fps: float) -> np.ndarray:
    """How far (T,) to raise a body whose lowest point is `depth` (T,) below the floor (<= 0
    where it is not): that depth, eased over 0.1 s on either side, never less."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    depth = np.maximum(np.asarray(depth, dtype=np.float64), 0.0)
    if depth.max() <= 0:
        return depth
    n = max(1, round(0.1 * fps))
    return np.maximum(gaussian_filter1d(maximum_filter1d(depth, 2 * n + 1), n / 2, mode="nearest"), depth)


def _raise(m: Motion, lowest) -> tuple[Motion, float]:
    """The body raised where its lowest point is below the floor (ground_lift)."""
    up = ground_lift(-np.asarray(lowest(m), dtype=np.float64), m.fps)
    return replace(m, trans=m.trans + up[:, None] * [0.0, 1.0, 0.0]), float(up.max())


def clean(m: Motion, *, floor: float | None = None, sole=SOLE, contacts: np.ndarray | None = None,
          find_floor: bool = True, lock: bool = True, smoothing: str = "auto", lowest=None,
          ground: bool = True) -> tuple[Motion, CleanReport]:
    """The steps of the module docstring; returns the cleaned motion (its floor at 0) and a
    report.

    Args:
        floor: the floor's height in the input (default: estimated, or 0 without `find_floor`).
        sole: (4,) how far below each of FEET its sole lies at rest.
        contacts: (T, 4) given ones (a HumanML3D file's, labelled by speed alone), held where
            the joint is also near the floor (within the stay height); else found.
        smoothing: "auto" (when the motion is rougher than :data:`ROUGH`), "on" or "off".
        lowest: optional callable, Motion -> (T,) the lowest point of the posed body in each
            frame (a body mesh's): the floor is then estimated from it, and with `ground` the
            body is raised wherever it would go below the floor.
    """
    if smoothing not in ("auto", "on", "off"):
        raise ValueError(f"smoothing: expected auto, on or off, got {smoothing!r}")
    J = m.joints()
    if floor is not None:
        level = float(floor)
    elif not find_floor:
        level = 0.0
    elif lowest is not None:
        level = float(np.percentile(lowest(m), 5))
    else:
        level = floor_height(J, sole)
    m = replace(m, trans=m.trans - [0.0, level, 0.0])
    J = J - [0.0, level, 0.0]
    if contacts is None:  # before smoothing, which would blur a planted foot into a slow slide
        contacts = detect_contacts(J, m.fps, sole)
    else:  # HumanML3D labels a foot by its speed alone: one slow in the air is not on the floor
        contacts = np.asarray(contacts, dtype=bool)
        if contacts.shape != (m.num_frames, 4):
            raise ValueError(f"contacts: expected shape ({m.num_frames}, 4), got {contacts.shape}")
        low = J[:, list(FEET), 1] - np.asarray(sole) < [ANKLE_CONTACT[1], BALL_CONTACT[1]] * 2
        contacts = _drop_short(contacts & low, max(1, round(0.1 * m.fps)))
    rough = roughness(m)
    smoothed = smoothing == "on" or (smoothing == "auto" and rough > ROUGH)
    if smoothed:
        m = smooth(m)
        J = m.joints()
    held = split_slides(contacts, J, m.fps) if lock else np.zeros_like(contacts)
    if held.any():
        m = lock_feet(m, held, sole=sole)
    raised = 0.0
    if ground and lowest is not None:
        m, raised = _raise(m, lowest)
    return m, CleanReport(level, contacts, held, smoothed, rough, raised)
