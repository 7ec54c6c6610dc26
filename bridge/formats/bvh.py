"""Reading BVH files of any humanoid skeleton (the writer, for SMPL motions, is :mod:`bridge.bvh`).

:func:`parse_bvh` reads any file: its hierarchy (names may hold spaces), End Sites, channels in
any order (position channels on any joint), and the motion. A file of this tool's own SMPL
skeleton (:func:`is_smpl_bvh`) is read rotation by rotation (:func:`smpl_rotations`); any other
skeleton gives its SMPL joints' positions (:func:`smpl_joint_positions`, through a
:class:`bridge.skeleton_map.SkeletonMap`) for the IK to solve.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from bridge.errors import MotionFormatError
from bridge.motion import quat_multiply
from bridge.rotations import quat_to_axis_angle, quat_to_matrix
from bridge.skeleton import JOINT_NAMES, NEUTRAL_REST_JOINTS, NUM_JOINTS, PARENTS, bone_offsets


@dataclass
class Bvh:
    """A BVH file's skeleton and motion, as written (its units and axes).

    Attributes:
        names, parents: the joints in file order (parents first; -1 for the root).
        offsets: (N, 3) each joint's offset from its parent.
        channels: per joint, its channel names in file order.
        values: (T, C) the MOTION section, columns in channel order.
        fps: frames per second from ``Frame Time``.
        ends: {joint index: End Site offset (3,)} for joints with an End Site.
    """

    names: list
    parents: list
    offsets: np.ndarray
    channels: list
    values: np.ndarray
    fps: float
    ends: dict
    _world: tuple | None = field(default=None, repr=False, compare=False)

    def local(self):
        """(rotations as unit quaternions w, x, y, z (T, N, 4), translations (T, N, 3)) of each
        joint relative to its parent: Euler channels composed in file order (R = R_1 R_2 R_3, as
        BVH means them); position channels replace the offset (the root's is its world
        position)."""
        T, N = len(self.values), len(self.names)
        q = np.zeros((T, N, 4))
        q[..., 0] = 1.0
        t = np.broadcast_to(self.offsets, (T, N, 3)).copy()
        col = 0
        for k, chans in enumerate(self.channels):
            for ch in chans:
                axis, kind = "XYZ".index(ch[0].upper()), ch[1:].lower()
                v = self.values[:, col]
                col += 1
                if kind == "position":
                    t[:, k, axis] = v
                else:
                    half = np.radians(v) / 2
                    e = np.zeros((T, 4))
                    e[:, 0], e[:, 1 + axis] = np.cos(half), np.sin(half)
                    q[:, k] = quat_multiply(q[:, k], e)
        return q, t

    def world(self):
        """(rotations (T, N, 3, 3), positions (T, N, 3)) of every joint in the file's world.
        Composed as quaternions: for stacks this long, numpy does a 4-vector product several
        times faster than a batched 3x3 matmul. Computed once."""
        if self._world is not None:
            return self._world
        q, t = self.local()
        Q, P = np.empty_like(q), np.empty_like(t)
        for k, p in enumerate(self.parents):
            if p < 0:
                Q[:, k], P[:, k] = q[:, k], t[:, k]
            else:
                Q[:, k] = quat_multiply(Q[:, p], q[:, k])
                P[:, k] = P[:, p] + _qrotate(Q[:, p], t[:, k])
        self._world = quat_to_matrix(Q), P
        return self._world

    def rest(self) -> np.ndarray:
        """(N, 3) joint positions with every rotation zero and the root at its offset."""
        P = np.zeros((len(self.names), 3))
        for k, p in enumerate(self.parents):
            P[k] = self.offsets[k] + (P[p] if p >= 0 else 0.0)
        return P


def _qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v (..., 3) rotated by unit quaternions q (..., 4): v + 2 w (u x v) + 2 u x (u x v)."""
    w, u = q[..., :1], q[..., 1:]
    c = np.cross(u, v)
    return v + 2 * w * c + 2 * np.cross(u, c)


def parse_bvh(path) -> Bvh:
    """Read any BVH file's hierarchy and motion (see :class:`Bvh`); MotionFormatError on a file
    that is not one, naming what is wrong."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise MotionFormatError(f"{path}: not a text BVH file (byte {e.start} is not UTF-8)") from None
    head, sep, motion = text.partition("MOTION")
    tokens = head.split()
    names, parents, offsets, channels, ends = [], [], [], [], {}
    stack, i = [], 0
    try:
        if not tokens or tokens[0] != "HIERARCHY" or not sep:
            raise MotionFormatError(f"{path}: not a BVH file (no HIERARCHY and MOTION)")
        i = 1
        while i < len(tokens):
            tok = tokens[i]
            if tok in ("ROOT", "JOINT"):
                # a name may hold spaces ("Bip01 Pelvis"): everything up to the brace
                j = tokens.index("{", i + 2)
                names.append(" ".join(tokens[i + 1:j]))
                parents.append(stack[-1] if stack else -1)
                stack.append(len(names) - 1)
                i = j + 1
            elif tok == "End":
                j = tokens.index("{", i + 1)
                if tokens[j + 1] != "OFFSET" or tokens[j + 5] != "}":
                    raise MotionFormatError(f"{path}: End Site of {names[stack[-1]]!r}: expected OFFSET x y z")
                ends[stack[-1]] = np.array([float(v) for v in tokens[j + 2:j + 5]])
                i = j + 6
            elif tok == "}":
                stack.pop()
                i += 1
            elif tok == "OFFSET":
                offsets.append([float(v) for v in tokens[i + 1:i + 4]])
                i += 4
            elif tok == "CHANNELS":
                n = int(tokens[i + 1])
                chans = tokens[i + 2:i + 2 + n]
                bad = [c for c in chans if c[:1].upper() not in "XYZ" or c[1:].lower() not in ("position", "rotation")]
                if bad:
                    raise MotionFormatError(f"{path}: joint {names[-1]!r}: unknown channel {bad[0]!r}")
                channels.append(chans)
                i += 2 + n
            else:
                raise MotionFormatError(f"{path}: unexpected token {tok!r} in HIERARCHY")
        words = motion.split(None, 5)
        if words[0] != "Frames:" or words[2] != "Frame" or words[3] != "Time:":
            raise MotionFormatError(f"{path}: MOTION: expected 'Frames: N' and 'Frame Time: S'")
        n_frames, frame_time = int(words[1]), float(words[4])
        with warnings.catch_warnings():  # text that is not numbers ends the array short: counted below
            warnings.simplefilter("ignore", DeprecationWarning)
            values = np.fromstring(words[5], sep=" ") if len(words) > 5 else np.zeros(0)
    except (IndexError, ValueError) as e:
        if isinstance(e, MotionFormatError):
            raise
        raise MotionFormatError(f"{path}: malformed BVH ({e})") from None
    if not names or len(offsets) != len(names) or len(channels) != len(names):
        raise MotionFormatError(f"{path}: HIERARCHY: every joint needs an OFFSET and CHANNELS")
    n_channels = sum(len(c) for c in channels)
    if values.size != n_frames * n_channels or frame_time <= 0 or n_frames < 1:
        raise MotionFormatError(f"{path}: MOTION: expected {n_frames} frames of {n_channels} values, "
                                f"found {values.size} values (frame time {frame_time})")
    if not np.isfinite(values).all():
        raise MotionFormatError(f"{path}: MOTION: expected finite numbers, found {values[~np.isfinite(values)][0]}")
    # Frame Time is written with few decimals (0.016667): a rate that close to a whole number is it
    fps = 1.0 / frame_time
    fps = float(round(fps)) if abs(fps - round(fps)) < 1e-4 * fps else round(fps, 3)
    return Bvh(names, parents, np.array(offsets, dtype=np.float64), channels,
               values.reshape(n_frames, n_channels), fps, ends)


def is_smpl_bvh(bvh: Bvh) -> bool:
    """Whether the file is this tool's own SMPL skeleton (the 24 names and parents it writes)."""
    if sorted(bvh.names) != sorted(JOINT_NAMES):
        return False
    index = {name: JOINT_NAMES.index(name) for name in bvh.names}
    return all((p < 0) == (index[n] == 0) and (p < 0 or index[bvh.names[p]] == PARENTS[index[n]])
               for n, p in zip(bvh.names, bvh.parents))


def smpl_rotations(bvh: Bvh, path, order=None) -> dict:
    """The SMPL motion of a BVH whose joints are SMPL's, taken rotation by rotation: `order`
    (SMPL joint -> file joint, default by this tool's names). The keyword arguments of a
    `bridge.motion.Motion` (poses, trans, fps, rest_joints)."""
    if order is None:
        if not is_smpl_bvh(bvh):
            raise MotionFormatError(f"{path}: joints: expected SMPL's 24 joint names (as motion2avatar writes), "
                                    f"found {len(bvh.names)} joints starting {bvh.names[:3]}")
        order = {JOINT_NAMES.index(n): k for k, n in enumerate(bvh.names)}
    q, t = bvh.local()
    T = len(q)
    poses = np.zeros((T, NUM_JOINTS, 3))
    off = bone_offsets(NEUTRAL_REST_JOINTS).copy()
    for j, k in order.items():
        poses[:, j] = quat_to_axis_angle(q[:, k])
        off[j] = bvh.offsets[k]
    if len(order) < NUM_JOINTS:  # SMPL's hands, not in the file: the template's, scaled by the forearm
        for hand, wrist in ((22, 20), (23, 21)):
            off[hand] = bone_offsets(NEUTRAL_REST_JOINTS)[hand] * (
                np.linalg.norm(off[wrist]) / np.linalg.norm(bone_offsets(NEUTRAL_REST_JOINTS)[wrist]))
    rest = off.copy()
    for j in range(1, NUM_JOINTS):
        rest[j] = rest[PARENTS[j]] + off[j]
    root = t[:, order[0]] if any(c.endswith("position") for c in bvh.channels[order[0]]) else \
        np.broadcast_to(bvh.offsets[order[0]], (T, 3))
    return dict(poses=poses, trans=root - rest[0], fps=bvh.fps, rest_joints=rest)


def _body_axes(left, up) -> np.ndarray:
    """A rotation whose columns are a rest pose's left, up (orthogonalised) and forward."""
    x = left / np.linalg.norm(left)
    y = up - (up @ x) * x
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], 1)


# SMPL's own body axes by the same construction (its spine leans forward a few degrees)
_SMPL_AXES = _body_axes(NEUTRAL_REST_JOINTS[1] - NEUTRAL_REST_JOINTS[2], NEUTRAL_REST_JOINTS[12] - NEUTRAL_REST_JOINTS[0])


def rest_frame(bvh: Bvh, smap) -> tuple[np.ndarray, float]:
    """(the rotation taking SMPL's rest pose into the file's, and the file's pelvis-to-neck
    length): body axes from the hips (right to left) and the spine (pelvis to its top), the
    file's against SMPL's; the identity for a file in SMPL's own frame."""
    rest, b = bvh.rest(), smap.bones
    up = rest[smap.spine[-1] if smap.spine else b.get(12, b.get(9))] - rest[b[0]]
    return _body_axes(rest[b[1]] - rest[b[2]], up) @ _SMPL_AXES.T, float(np.linalg.norm(up))


def leaf_rotations(bvh: Bvh, smap) -> dict:
    """{SMPL joint: world rotations (T, 3, 3) in the file's axes} of the joints whose turn about
    their own bone no joint position shows, taken from their bones: the head (its nod and
    turn) and the wrists (a hand's roll). A bone's world rotation from the file's rest times
    the rotation that takes SMPL's rest onto the file's: the body's (:func:`rest_frame`), then
    the smallest one from SMPL's incoming bone (neck to head, elbow to wrist) onto the file's,
    so that an A-pose's lowered arm is not counted as a bent wrist."""
    from bridge.rotations import axis_angle_to_matrix

    frame, _ = rest_frame(bvh, smap)
    G, _ = bvh.world()
    rest, b = bvh.rest(), smap.bones
    out = {}
    for j, p in ((15, 12), (20, 18), (21, 19)):
        parent = b.get(p, smap.spine[-1] if smap.spine and p == 12 else None)
        if j not in b or parent is None:
            continue
        d_file = rest[b[j]] - rest[parent]
        d_smpl = frame @ (NEUTRAL_REST_JOINTS[j] - NEUTRAL_REST_JOINTS[p])
        axis = np.cross(d_smpl, d_file)
        angle = np.arctan2(np.linalg.norm(axis), d_smpl @ d_file)
        turn = axis_angle_to_matrix(axis / max(np.linalg.norm(axis), 1e-300) * angle)
        out[j] = G[:, b[j]] @ (turn @ frame)
    return out


def smpl_joint_positions(bvh: Bvh, smap) -> np.ndarray:
    """SMPL-order joint positions (T, 22 or 24, 3) of a BVH of another skeleton, in the file's
    units and axes, by its :class:`~bridge.skeleton_map.SkeletonMap`: 24 joints where the map
    names both hands.

    Mapped joints sit at their bones' heads. The others are placed from their neighbours:
    spine1..3 (and the neck, for a skeleton without one) along the spine chain at SMPL's
    fractions (:func:`~bridge.skeleton_map.spine_points`); a collar half-way from spine3 to its
    shoulder; a foot at the ankle's End Site, or else carried by the ankle bone's rotation at
    SMPL's ankle-to-foot offset turned into the file's rest frame; likewise the head on the neck.
    """
    from bridge.skeleton_map import spine_points

    G, P = bvh.world()
    T = len(P)
    b = smap.bones
    hands = 22 in b and 23 in b
    out = np.full((T, NUM_JOINTS if hands else 22, 3), np.nan)
    for j, k in b.items():
        if j < out.shape[1]:
            out[:, j] = P[:, k]
    if smap.spine:
        inner = spine_points(P[:, list(smap.spine)], smap.spine_top)
        for n, j in enumerate((3, 6, 9, 12)[:inner.shape[1]]):
            out[:, j] = inner[:, n]
    frame, size = rest_frame(bvh, smap)
    scale = size / np.linalg.norm(NEUTRAL_REST_JOINTS[12] - NEUTRAL_REST_JOINTS[0])
    up = size  # a length, to compare End Site offsets with

    def carried(j, parent, bone):  # SMPL's rest offset of j from `parent`, turned as `bone` turns
        offset = frame @ (NEUTRAL_REST_JOINTS[j] - NEUTRAL_REST_JOINTS[parent]) * scale
        return out[:, parent] + np.einsum("tij,j->ti", G[:, bone], offset)

    for foot, ankle in ((10, 7), (11, 8)):
        if foot not in b:
            end = bvh.ends.get(b[ankle])
            if end is not None and np.linalg.norm(end) > 1e-3 * up:
                out[:, foot] = out[:, ankle] + np.einsum("tij,j->ti", G[:, b[ankle]], end)
            else:
                out[:, foot] = carried(foot, ankle, b[ankle])
    for collar, shoulder in ((13, 16), (14, 17)):
        if collar not in b:
            out[:, collar] = 0.5 * (out[:, 9] + out[:, shoulder])
    top = smap.spine[-1] if smap.spine else b[9]
    if np.isnan(out[:, 12, 0]).any():
        out[:, 12] = carried(12, 9, top)
    if 15 not in b:
        out[:, 15] = carried(15, 12, b.get(12, top))
    return out
