"""BVH for SMPL motions: the 24-joint hierarchy with offsets from the motion's rest skeleton.

Units are metres (import into Blender at scale 1). The root carries 6 channels, the others 3,
all rotations as ``Zrotation Yrotation Xrotation``, i.e. local R = Rz(a) Ry(b) Rx(c) in
degrees. The root's OFFSET is the rest pelvis and its position channels are the pelvis' world
position (``trans + rest_joints[0]``), which is how Blender's importer reads them: Blender 4.2's
importer reproduces :meth:`bridge.motion.Motion.joints` to 2e-6 m (``tests/bridge/test_bvh_blender.py``, run
when the ``bpy`` wheel is installed). Reading BVH of any skeleton is :mod:`bridge.formats.bvh`.
"""

from __future__ import annotations

import numpy as np

from bridge.rotations import axis_angle_to_matrix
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
