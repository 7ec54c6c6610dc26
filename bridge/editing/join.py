"""Joining clips: each starts where the previous one ends, and the seam is blended by
inertialization.

1. Placement. The next clip is turned about the vertical axis only, so that its first root
   heading is the previous clip's last, and moved across the floor so that its first pelvis
   stands where the previous clip's pelvis would be one frame after its end (the last step
   carried on); its height stays its own, as both stand on one floor.
2. Inertialization (Bollo, "Inertialization: High-Performance Animation Transitions in Gears
   of War", GDC 2016): at the seam, the offset between the previous clip's last pose and the
   next clip's first (each joint's rotation, and the pelvis' height) is added to the next clip
   and decays to zero over the blend window, with zero slope at both ends, so no pose jumps and
   no motion is added beyond the two clips' own.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from bridge.errors import UsageError
from bridge.motion import Motion, quat_multiply
from bridge.rotations import axis_angle_to_matrix, axis_angle_to_quat, matrix_to_axis_angle, quat_to_axis_angle

__all__ = ["join"]


def _heading(root_aa: np.ndarray) -> np.ndarray:
    """Yaw (radians about +Y) of the body's forward (+Z at rest) under root rotations (..., 3)."""
    f = axis_angle_to_matrix(root_aa)[..., :, 2]
    return np.arctan2(f[..., 0], f[..., 2])


def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _place(prev: Motion, nxt: Motion) -> Motion:
    """`nxt` turned and moved to start where `prev` ends (step 1)."""
    turn = float(_heading(prev.poses[-1, 0]) - _heading(nxt.poses[0, 0]))
    R = _yaw(turn)
    poses = nxt.poses.copy()
    poses[:, 0] = matrix_to_axis_angle(R @ axis_angle_to_matrix(nxt.poses[:, 0]))
    J0 = prev.skeleton[0]
    pelvis = nxt.trans + nxt.skeleton[0]  # the pelvis in the world, on nxt's own skeleton
    step = (prev.trans[-1] - prev.trans[-2]) if prev.num_frames > 1 else np.zeros(3)
    start = prev.trans[-1] + J0 + step * [1.0, 0.0, 1.0]
    moved = (pelvis - pelvis[0]) @ R.T + [start[0], pelvis[0, 1], start[2]]
    return replace(nxt, poses=poses, trans=moved - J0, rest_joints=prev.rest_joints)


def _seam(out: Motion, nxt: Motion, n: int) -> Motion:
    """`out` followed by the placed `nxt`, its first `n` frames inertialized (step 2)."""
    x = np.arange(n) / n
    decay = 0.5 * (1 + np.cos(np.pi * x))  # 1 -> 0, zero slope at both ends
    q_prev, q_next = axis_angle_to_quat(out.poses[-1]), axis_angle_to_quat(nxt.poses[:n])
    offset = quat_multiply(q_prev, q_next[0] * [1.0, -1.0, -1.0, -1.0])  # takes nxt's first pose onto prev's last
    offset = offset * np.where(offset[..., :1] < 0, -1.0, 1.0)
    partial = axis_angle_to_quat(quat_to_axis_angle(offset)[None] * decay[:, None, None])
    poses = nxt.poses.copy()
    poses[:n] = quat_to_axis_angle(quat_multiply(partial, q_next))
    trans = nxt.trans.copy()
    trans[:n, 1] += (out.trans[-1, 1] - nxt.trans[0, 1]) * decay
    contacts = None if out.contacts is None or nxt.contacts is None else np.concatenate([out.contacts, nxt.contacts])
    return replace(out, poses=np.concatenate([out.poses, poses]), trans=np.concatenate([out.trans, trans]),
                   contacts=contacts, text=" / ".join(t for t in (out.text, nxt.text) if t))


def _fastest(m: Motion, frames=slice(None)) -> float:
    """The fastest any joint moves, m/s, over `frames` of `m` (only those frames posed)."""
    J = replace(m, poses=m.poses[frames], trans=m.trans[frames], contacts=None).joints()
    return float(np.linalg.norm(np.diff(J, axis=0), axis=-1).max() * m.fps) if len(J) > 1 else 0.0


def join(clips: list[Motion], blend_seconds: float = 0.3) -> tuple[Motion, list[float]]:
    """One motion of `clips` one after another (module docstring), at the first clip's frame
    rate and on its skeleton, and the blend used at each seam (seconds). A seam whose poses
    differ so much that `blend_seconds` would move a joint faster than twice the clips' own
    fastest gets a longer window, up to the clip's length. A clip no longer than the window,
    or a window below one frame, is a UsageError naming the clip and its length."""
    if len(clips) < 2:
        raise UsageError("join: expected at least two clips")
    out = clips[0]
    fps = out.fps
    n0 = round(blend_seconds * fps)
    if n0 < 1:
        raise UsageError(f"--blend {blend_seconds:g}: expected at least one frame ({1 / fps:.3f} s at {fps:g} fps)")
    used = []
    for k, clip in enumerate(clips[1:], 1):
        clip = clip.resample(fps)
        if clip.num_frames <= n0:
            raise UsageError(f"--blend {blend_seconds:g}: clip {k + 1} has {clip.num_frames} frames "
                             f"({clip.num_frames / fps:.2f} s), no more than the blend window of {n0}")
        nxt = _place(out, clip)
        limit = 2 * max(_fastest(clips[k - 1].resample(fps)), _fastest(clip))
        T, n = out.num_frames, n0
        while True:
            joined = _seam(out, nxt, n)
            if _fastest(joined, slice(max(T - 2, 0), T + n + 2)) <= limit or n >= clip.num_frames - 1:
                break
            n = min(clip.num_frames - 1, max(n + 1, round(n * 1.25)))
        out = joined
        used.append(n / fps)
    return out, used
