"""BVH for SMPL motions: the 24-joint hierarchy with offsets from the motion's rest skeleton.

Units are metres (import into Blender at scale 1). The root carries 6 channels, the others 3,
all rotations as ``Zrotation Yrotation Xrotation``, i.e. local R = Rz(a) Ry(b) Rx(c) in
degrees. The root's OFFSET is the rest pelvis and its position channels are the pelvis' world
position (``trans + rest_joints[0]``), which is how Blender's importer reads them: Blender 4.2's
importer reproduces :meth:`bridge.motion.Motion.joints` to 2e-6 m (``tests/bridge/test_bvh_blender.py``, run
when the ``bpy`` wheel is installed).
"""

from __future__ import annotations

import numpy as np

from bridge.errors import MotionFormatError
from bridge.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from bridge.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, bone_offsets

_CHILDREN = {j: [c for c in range(NUM_JOINTS) if PARENTS[c] == j] for j in range(NUM_JOINTS)}


def matrix_to_euler_zyx(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) angles (a, b, c) in radians with R = Rz(a) Ry(b) Rx(c).

    b comes from atan2(-R20, hypot(R00, R10)), never asin, so it is accurate at +-90 degrees;
    at gimbal lock (cos b ~ 0) c is set to 0 and a takes the whole in-plane rotation.
    """
    cb = np.hypot(R[..., 0, 0], R[..., 1, 0])
    b = np.arctan2(-R[..., 2, 0], cb)
    locked = cb < 1e-9
    a = np.where(locked, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    c = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    return np.stack([a, b, c], -1)


def euler_zyx_to_matrix(e: np.ndarray) -> np.ndarray:
    a, b, c = np.moveaxis(e, -1, 0)
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    return np.stack([
        np.stack([ca * cb, ca * sb * sc - sa * cc, ca * sb * cc + sa * sc], -1),
        np.stack([sa * cb, sa * sb * sc + ca * cc, sa * sb * cc - ca * sc], -1),
        np.stack([-sb, cb * sc, cb * cc], -1),
    ], -2)


def write_bvh(poses: np.ndarray, trans: np.ndarray, rest: np.ndarray, fps: float, path) -> None:
    """poses (T, 24, 3) axis-angle, trans (T, 3) SMPL transl, rest (24, 3) rest joints, at fps."""
    off = bone_offsets(rest)
    lines = ["HIERARCHY"]

    def emit(j, depth):
        pad = "  " * depth
        head = "ROOT" if j == 0 else "JOINT"
        lines.append(f"{pad}{head} {JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {off[j, 0]:.6f} {off[j, 1]:.6f} {off[j, 2]:.6f}")
        if j == 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Yrotation Xrotation")
        for c in _CHILDREN[j]:
            emit(c, depth + 1)
        if not _CHILDREN[j]:
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            tip = 0.5 * off[j]  # half the bone again along its direction: a bone tail for Blender
            lines.append(f"{pad}    OFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    order = _depth_first()
    euler = matrix_to_euler_zyx(axis_angle_to_matrix(poses))  # (T, 24, 3)
    euler = np.degrees(np.unwrap(euler, axis=0))  # continuous curves for animation tools
    root = trans + rest[0]
    lines += ["MOTION", f"Frames: {len(poses)}", f"Frame Time: {1.0 / fps:.8f}"]
    for t in range(len(poses)):
        values = [*root[t]] + [v for j in order for v in euler[t, j]]
        lines.append(" ".join(f"{v:.6f}" for v in values))
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def _depth_first():
    out = []

    def walk(j):
        out.append(j)
        for c in _CHILDREN[j]:
            walk(c)

    walk(0)
    return out


def read_bvh(path) -> dict:
    """Read a BVH whose joints carry SMPL's 24 names (as :func:`write_bvh` writes): the keyword
    arguments of a `bridge.motion.Motion` (poses, trans, fps, rest_joints)."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        tokens = data.decode("utf-8").split()
    except UnicodeDecodeError as e:
        raise MotionFormatError(f"{path}: not a text BVH file (byte {e.start} is not UTF-8)") from None
    names, parents, offsets, channels = [], [], [], []
    stack, i = [], 0
    try:
        if tokens[0] != "HIERARCHY":
            raise MotionFormatError(f"{path}: not a BVH file (no HIERARCHY)")
        i = 1
        while tokens[i] != "MOTION":
            tok = tokens[i]
            if tok in ("ROOT", "JOINT"):
                names.append(tokens[i + 1])
                parents.append(stack[-1] if stack else -1)
                i += 2
            elif tok == "End":
                depth = 0
                i += 2  # "End Site"
                while True:  # skip the End Site block
                    if tokens[i] == "{":
                        depth += 1
                    elif tokens[i] == "}":
                        depth -= 1
                        if depth == 0:
                            i += 1
                            break
                    i += 1
            elif tok == "{":
                stack.append(len(names) - 1)
                i += 1
            elif tok == "}":
                stack.pop()
                i += 1
            elif tok == "OFFSET":
                offsets.append([float(v) for v in tokens[i + 1 : i + 4]])
                i += 4
            elif tok == "CHANNELS":
                n = int(tokens[i + 1])
                channels.append(tokens[i + 2 : i + 2 + n])
                i += 2 + n
            else:
                raise MotionFormatError(f"{path}: unexpected token {tok!r} in HIERARCHY")
        n_frames = int(tokens[i + 2])
        frame_time = float(tokens[i + 5])
        values = np.array([float(v) for v in tokens[i + 6 :]])
    except (IndexError, ValueError) as e:
        if isinstance(e, MotionFormatError):
            raise
        raise MotionFormatError(f"{path}: malformed BVH ({e})") from None
    if sorted(names) != sorted(JOINT_NAMES):
        raise MotionFormatError(f"{path}: joints: expected SMPL's 24 joint names (as motion2avatar writes), "
                                f"found {len(names)} joints starting {names[:3]}")
    n_channels = sum(len(c) for c in channels)
    if values.size != n_frames * n_channels or frame_time <= 0:
        raise MotionFormatError(f"{path}: MOTION: expected {n_frames} frames of {n_channels} values, "
                                f"found {values.size} values (frame time {frame_time})")
    values = values.reshape(n_frames, n_channels)
    index = {name: JOINT_NAMES.index(name) for name in names}
    rest_off = np.zeros((NUM_JOINTS, 3))
    poses = np.zeros((n_frames, NUM_JOINTS, 3))
    root_pos = np.zeros((n_frames, 3))
    col = 0
    for k, name in enumerate(names):
        j = index[name]
        if parents[k] != -1 and index[names[parents[k]]] != PARENTS[j] or (parents[k] == -1) != (j == 0):
            raise MotionFormatError(f"{path}: joint {name}: its parent is not SMPL's")
        rest_off[j] = offsets[k]
        rot = np.zeros((n_frames, 3, 3)) + np.eye(3)
        for ch in channels[k]:
            v = values[:, col]
            col += 1
            axis = ch[0].upper()
            if ch.endswith("position"):
                root_pos[:, "XYZ".index(axis)] = v
            else:
                rot = rot @ euler_axis(axis, np.radians(v))
        poses[:, j] = matrix_to_axis_angle(rot)
    rest = rest_off.copy()
    for j in range(1, NUM_JOINTS):
        rest[j] = rest[PARENTS[j]] + rest_off[j]
    # Frame Time is written with 8 decimals: round the rate so 30 fps reads back as 30.
    fps = round(1.0 / frame_time, 3)
    return dict(poses=poses, trans=root_pos - rest[0], fps=fps, rest_joints=rest)


def euler_axis(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) by ``angle`` about world axis X, Y or Z."""
    v = np.zeros(angle.shape + (3,))
    v[..., "XYZ".index(axis)] = angle
    return axis_angle_to_matrix(v)
