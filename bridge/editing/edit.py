"""Edits of an SMPL motion: trim, retime, mirror, loop. Each takes a
:class:`~bridge.motion.Motion` and returns a new one; the input is not changed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from bridge.errors import UsageError
from bridge.motion import Motion, slerp
from bridge.rotations import axis_angle_to_quat, quat_to_axis_angle

__all__ = ["trim", "retime", "mirror", "loop", "parse_span", "MIRROR"]

# SMPL's left and right joints, swapped by a mirror
MIRROR = np.arange(24)
for _l, _r in ((1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21), (22, 23)):
    MIRROR[_l], MIRROR[_r] = _r, _l


def parse_span(text: str, m: Motion) -> tuple[int, int]:
    """START:END as frames (whole numbers) or seconds (with an s: 1.5s:4s), either end may be
    left out; -> (first frame, end frame exclusive). A span outside the clip is a UsageError
    that names the clip's length."""
    length = f"the clip has {m.num_frames} frames ({m.num_frames / m.fps:.2f} s at {m.fps:g} fps)"
    parts = text.split(":")
    if len(parts) != 2:
        raise UsageError(f"--trim {text}: expected START:END in frames (10:80) or seconds (1.5s:4s)")

    def frame(p, default):
        p = p.strip()
        if not p:
            return default
        try:
            return round(float(p[:-1]) * m.fps) if p.endswith("s") else int(p)
        except ValueError:
            raise UsageError(f"--trim {text}: {p!r} is neither a frame number nor seconds like 1.5s") from None

    a, b = frame(parts[0], 0), frame(parts[1], m.num_frames)
    if not 0 <= a < b <= m.num_frames:
        raise UsageError(f"--trim {text}: frames {a} to {b} are not inside the clip: {length}")
    return a, b


def trim(m: Motion, start: int, end: int) -> Motion:
    """Frames start..end-1."""
    return replace(m, poses=m.poses[start:end].copy(), trans=m.trans[start:end].copy(),
                   contacts=None if m.contacts is None else m.contacts[start:end].copy())


def retime(m: Motion, speed: float) -> Motion:
    """The clip played `speed` times faster, at the same frame rate: resampled on rotations
    (slerp) and translation (lerp)."""
    if not (np.isfinite(speed) and 0.05 <= speed <= 20):
        raise UsageError(f"--speed {speed}: expected a factor from 0.05 to 20")
    return replace(m, fps=m.fps * speed).resample(m.fps)


def mirror(m: Motion) -> Motion:
    """Left and right swapped: the world reflected in the body's sagittal plane (x -> -x,
    SMPL's left is +X). A joint's rotation R becomes S R S with S = diag(-1, 1, 1), which for
    axis-angle is (x, y, z) -> (x, -y, -z), taken from its mirror joint; the translation's x
    flips (the pelvis' mirror is itself), the rest skeleton is mirrored likewise. Mirroring
    twice gives the input back exactly."""
    poses = m.poses[:, MIRROR] * [1.0, -1.0, -1.0]
    rest = None if m.rest_joints is None else m.rest_joints[MIRROR] * [-1.0, 1.0, 1.0]
    contacts = None if m.contacts is None else m.contacts[:, [2, 3, 0, 1]]
    return replace(m, poses=poses, trans=m.trans * [-1.0, 1.0, 1.0], rest_joints=rest, contacts=contacts)


def loop(m: Motion, seconds: float = 0.5) -> Motion:
    """A seamless loop: the last `seconds` of the clip blended into its first (slerp on every
    rotation, smoothstep weights), and cut off, so that the last frame runs on into the first.
    The root's height and orientation loop with the pose; its way across the floor keeps the
    clip's own, so one cycle moves the body on as the clip did (root motion, as game engines
    play loops)."""
    B = round(seconds * m.fps)
    if B < 1 or m.num_frames < 2 * B + 1:
        raise UsageError(f"--loop: the clip ({m.num_frames} frames, {m.num_frames / m.fps:.2f} s) is too short to "
                         f"blend {seconds:g} s of its end into its start; it needs at least {2 * B + 1} frames")
    T = m.num_frames - B
    x = np.arange(B) / B
    w = (x * x * (3 - 2 * x))[:, None]
    q = axis_angle_to_quat(m.poses)
    head = slerp(q[T:], q[:B], w[:, :, None])
    poses = m.poses[:T].copy()
    poses[:B] = quat_to_axis_angle(head)
    trans = m.trans[:T].copy()
    tail = m.trans[T:] - (m.trans[T] - m.trans[0]) * [1.0, 0.0, 1.0]  # the tail moved to where the clip starts
    trans[:B] = (1 - w) * tail + w * m.trans[:B]
    contacts = None
    if m.contacts is not None:  # the blended head keeps the contacts of either end
        contacts = m.contacts[:T].copy()
        contacts[:B] |= m.contacts[T:]
    return replace(m, poses=poses, trans=trans, contacts=contacts)
