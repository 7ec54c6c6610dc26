"""The SMPL skeleton: joint names, parents, a neutral rest pose, and forward kinematics.

Frame: metres, Y up, the body facing +Z, its left side towards +X (SMPL's own frame).
"""

from __future__ import annotations

import numpy as np

from bridge.rotations import axis_angle_to_matrix, is_tensor

JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
)
NUM_JOINTS = 24
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
# HumanML3D, MDM and MLD use the first 22 joints in this order (no hands).
HUMANML3D_JOINTS = 22


def _neutral_rest_joints() -> np.ndarray:
    # Joints 0-21: the SMPL neutral model's T-pose joints (J_regressor applied to v_template),
    # values as published in several open repositories that tabulate them, in metres.
    j = np.array([
        [-0.001795, -0.223333, 0.028219], [0.067725, -0.314740, 0.021404],
        [-0.069466, -0.313855, 0.023899], [-0.004328, -0.114370, 0.001523],
        [0.102001, -0.689938, 0.016908], [-0.107756, -0.696424, 0.015049],
        [0.001159, 0.020810, 0.002615], [0.088406, -1.087899, -0.026785],
        [-0.091982, -1.094839, -0.027263], [0.002616, 0.073732, 0.028040],
        [0.114764, -1.143690, 0.092503], [-0.117354, -1.142983, 0.096085],
        [-0.000162, 0.287603, -0.014817], [0.081461, 0.195482, -0.006050],
        [-0.079143, 0.192565, -0.010575], [0.004990, 0.352572, 0.036532],
        [0.172438, 0.225951, -0.014918], [-0.175155, 0.225116, -0.019719],
        [0.432050, 0.213179, -0.042374], [-0.428897, 0.211787, -0.041119],
        [0.681284, 0.222165, -0.043545], [-0.684196, 0.219560, -0.046679],
        [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
    ])
    # Joints 22-23 (hands) are not in those tables: place them 8.7 cm (SMPL's wrist-to-hand
    # distance, about a third of the forearm) beyond each wrist along its forearm.
    for hand, wrist, elbow in ((22, 20, 18), (23, 21, 19)):
        d = j[wrist] - j[elbow]
        j[hand] = j[wrist] + 0.087 * d / np.linalg.norm(d)
    return j


NEUTRAL_REST_JOINTS = _neutral_rest_joints()
NEUTRAL_REST_JOINTS.setflags(write=False)


def bone_offsets(rest_joints):
    """(..., 24, 3) offsets of each joint from its parent in the rest pose (the root's is its
    position); numpy (float64) or torch like the input."""
    if is_tensor(rest_joints):
        import torch

        rest = rest_joints
        cat = torch.cat
    else:
        rest = np.asarray(rest_joints, dtype=np.float64)
        cat = np.concatenate
    return cat([rest[..., :1, :], rest[..., 1:, :] - rest[..., list(PARENTS[1:]), :]], -2)


def forward_kinematics(local_rotmats, rest_joints, trans=None):
    """Global rotations and joint positions of posed skeletons (SMPL's kinematic chain).

    Args:
        local_rotmats: (..., 24, 3, 3) rotation of each joint relative to its parent
            (joint 0: relative to the world).
        rest_joints: (24, 3) or (..., 24, 3) rest-pose joint positions.
        trans: optional (..., 3) SMPL ``transl``; the root joint lands at rest_joints[0] + trans.
    Returns:
        (global_rotmats (..., 24, 3, 3), joints (..., 24, 3)), numpy or torch like the input.
    """
    if is_tensor(local_rotmats):
        import torch

        R, stack, expand = local_rotmats, torch.stack, torch.Tensor.expand
        # np.array copies: the neutral skeleton is read-only, which torch warns about.
        rest = rest_joints if is_tensor(rest_joints) else torch.from_numpy(np.array(rest_joints))
        rest = rest.to(dtype=R.dtype, device=R.device)
        trans = None if trans is None else torch.as_tensor(trans, dtype=R.dtype, device=R.device)
    else:
        R, stack, expand = np.asarray(local_rotmats), np.stack, np.broadcast_to
        rest = np.asarray(rest_joints.detach().cpu().numpy() if is_tensor(rest_joints) else rest_joints, dtype=R.dtype)
        trans = None if trans is None else np.asarray(trans, dtype=R.dtype)
    if R.shape[-3:] != (NUM_JOINTS, 3, 3):
        raise ValueError(f"forward_kinematics: local_rotmats: expected (..., 24, 3, 3), got {tuple(R.shape)}")
    if rest.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"forward_kinematics: rest_joints: expected (24, 3), got {tuple(rest.shape)}")
    offsets = bone_offsets(rest)
    G = [R[..., 0, :, :]]
    P = [expand(offsets[..., 0, :], R.shape[:-3] + (3,))]
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        G.append(G[p] @ R[..., j, :, :])
        P.append(P[p] + (G[p] @ offsets[..., j, :, None])[..., 0])
    G = stack(G, -3)
    P = stack(P, -2)
    if trans is not None:
        P = P + trans[..., None, :]
    return G, P


def pose_joints(poses, rest_joints, trans=None):
    """Joint positions (..., 24, 3) of axis-angle poses (..., 24, 3); see :func:`forward_kinematics`."""
    return forward_kinematics(axis_angle_to_matrix(poses), rest_joints, trans)[1]


# ------------------------------------------------------------------------------------------
# What a skeleton says of its file: units, up axis, and whether it is a human one at all.
# Joint positions in SMPL order (22 or 24 joints); only differences of joints are used, so
# none of this depends on where the capture volume was.

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
HEIGHT_RANGE = (0.8, 2.5)  # metres: the standing heights of people, children to the tallest
_SPINE = (0, 3, 6, 9, 12, 15)  # pelvis .. head
_LEGS = ((1, 4, 7), (2, 5, 8))  # hip, knee, ankle
_BONES = tuple((PARENTS[j], j) for j in range(1, HUMANML3D_JOINTS))


def bone_lengths(joints) -> np.ndarray:
    """(T, 21) lengths of the bones of joints 1..21 (to their parents) of joints (T, 22|24, 3)."""
    P = np.asarray(joints, dtype=np.float64)
    parent, child = np.array(_BONES).T
    return np.linalg.norm(P[:, child] - P[:, parent], axis=-1)


def _height_units(L: np.ndarray) -> np.ndarray:
    """Per frame, from bone lengths (T, 21): the pelvis-to-head chain plus the mean hip-to-ankle
    chain. Bone lengths only, so the same in any pose and any axes."""
    spine = L[:, [c - 1 for c in _SPINE[1:]]].sum(1)
    legs = L[:, [c - 1 for c in _LEGS[0][1:]]].sum(1) + L[:, [c - 1 for c in _LEGS[1][1:]]].sum(1)
    return spine + 0.5 * legs


# the neutral SMPL body is 1.70 m tall (crown to sole); its chain above is shorter than that
_HEIGHT_PER_CHAIN = 1.70 / float(_height_units(bone_lengths(NEUTRAL_REST_JOINTS[None]))[0])


def body_height(joints, lengths=None) -> float:
    """A standing body height estimated from joint positions (T, 22|24, 3), in the joints' own
    units: the median over frames of a pose-independent chain of bones, scaled so that SMPL's
    neutral skeleton measures 1.70. `lengths`: their `bone_lengths`, if already computed."""
    L = bone_lengths(joints) if lengths is None else lengths
    return float(np.median(_height_units(L))) * _HEIGHT_PER_CHAIN


def infer_units(joints, lengths=None) -> tuple[str, float]:
    """The unit (a key of UNITS) in which the joints (T, 22|24, 3) describe a human, and the body
    height in metres it gives. A height no unit makes human raises ValueError naming it."""
    h = body_height(joints, lengths)
    lo, hi = HEIGHT_RANGE
    fits = [(abs(np.log(h * s / 1.7)), u) for u, s in UNITS.items() if lo <= h * s <= hi]
    if not fits:
        raise ValueError(f"the skeleton measures {h:.4g} in the file's units (body height from its bones): no unit "
                         f"(m, cm, mm) makes that a person's {lo:g}-{hi:g} m; pass --units if the file says otherwise")
    unit = min(fits)[1]
    return unit, h * UNITS[unit]


# world rotations taking each up axis to +Y (proper rotations: no mirroring)
UP_TO_Y = {
    "y": np.eye(3),
    "-y": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),  # half a turn about X
    "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # (x, y, z) -> (x, z, -y)
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # (x, y, z) -> (x, -z, y)
}


def infer_up(joints) -> str:
    """The up axis ("y", "-y", "z" or "-z", a key of UP_TO_Y) of joints (T, 22|24, 3): the
    axis of the mean pelvis-to-head direction; when the person is not mostly upright (lying,
    crawling), the axis along which the lowest joint of each frame (the feet, on the floor) moves
    least, signed by the head being above it. X up, which no common tool writes, raises
    ValueError."""
    P = np.asarray(joints, dtype=np.float64)
    d = P[:, 15] - P[:, 0]
    d = (d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)).mean(0)
    axis = int(np.argmax(np.abs(d)))
    if np.abs(d[axis]) < 0.6:  # not upright on average: the floor is where the feet stay
        rel = P - P[:, :1]
        spread = np.array([np.std(P[:, :, a].min(1)) / max(np.ptp(rel[:, :, a]), 1e-12) for a in range(3)])
        axis = int(np.argmin(spread))
        sign = np.sign(np.mean(P[:, 15, axis] - P[:, :, axis].min(1)))
    else:
        sign = np.sign(d[axis])
    if axis == 0:
        raise ValueError("the skeleton's up axis looks like X, which this tool does not read; pass --up y or --up z")
    return ("" if sign > 0 else "-") + "xyz"[axis]


def degenerate_bones(joints, lengths=None) -> str | None:
    """What makes joints (T, 22|24, 3) unusable as a human skeleton, as one sentence naming the
    frames and joints at fault, or None: bones of zero length (coincident joints), or bones
    whose lengths are far (5x) from a person's proportions relative to the rest (e.g. positions
    truncated to integers). `lengths`: their `bone_lengths`, if already computed."""
    names = JOINT_NAMES
    parent, child = np.array(_BONES).T
    L = bone_lengths(joints) if lengths is None else lengths  # (T, 21)
    scale = np.median(L)
    tiny = L <= 1e-6 * max(scale, 1e-300) if scale > 0 else np.ones_like(L, bool)
    if tiny.any():
        frames = np.flatnonzero(tiny.any(1))
        bones = np.flatnonzero(tiny.any(0))
        return (f"bones of zero length (coincident joints) in {_frames(frames, len(L))}: "
                + ", ".join(f"{names[_BONES[b][0]]}-{names[_BONES[b][1]]}" for b in bones[:6])
                + (f" and {len(bones) - 6} more" if len(bones) > 6 else ""))
    rest = np.linalg.norm(NEUTRAL_REST_JOINTS[child] - NEUTRAL_REST_JOINTS[parent], axis=-1)
    ratio = np.median(L, 0) / rest
    ratio = ratio / np.median(ratio)
    off = np.flatnonzero((ratio > 5) | (ratio < 0.2))
    if len(off) > 2:
        return ("a skeleton unlike a person's: bones " + ", ".join(
            f"{names[_BONES[b][0]]}-{names[_BONES[b][1]]} ({ratio[b]:.2g}x)" for b in off[:6])
            + " of their usual length relative to the others (positions rounded to integers, or another joint order?)")
    return None


def _frames(frames: np.ndarray, total: int) -> str:
    if len(frames) == total:
        return f"every frame (0-{total - 1})"
    shown = ", ".join(str(int(f)) for f in frames[:8])
    return f"frame{'s' if len(frames) > 1 else ''} {shown}" + (f" and {len(frames) - 8} more" if len(frames) > 8 else "")
