"""The SMPL skeleton: joint names, parents, a neutral rest pose, and forward kinematics.

Frame: metres, Y up, the body facing +Z, its left side towards +X (SMPL's own frame).
"""

from __future__ import annotations

import numpy as np
import torch

from bridge.rotations import axis_angle_to_matrix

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
    if isinstance(rest_joints, torch.Tensor):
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
    is_numpy = not isinstance(local_rotmats, torch.Tensor)
    R = torch.as_tensor(np.asarray(local_rotmats) if is_numpy else local_rotmats)
    # np.array copies: the neutral skeleton is read-only, which torch warns about.
    rest = rest_joints if isinstance(rest_joints, torch.Tensor) else torch.from_numpy(np.array(rest_joints))
    rest = rest.to(dtype=R.dtype, device=R.device)
    if R.shape[-3:] != (NUM_JOINTS, 3, 3):
        raise ValueError(f"forward_kinematics: local_rotmats: expected (..., 24, 3, 3), got {tuple(R.shape)}")
    if rest.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"forward_kinematics: rest_joints: expected (24, 3), got {tuple(rest.shape)}")
    offsets = bone_offsets(rest)
    G = [R[..., 0, :, :]]
    P = [offsets[..., 0, :].expand(R.shape[:-3] + (3,))]
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        G.append(G[p] @ R[..., j, :, :])
        P.append(P[p] + (G[p] @ offsets[..., j, :, None])[..., 0])
    G = torch.stack(G, -3)
    P = torch.stack(P, -2)
    if trans is not None:
        P = P + torch.as_tensor(trans, dtype=R.dtype, device=R.device)[..., None, :]
    if is_numpy:
        return G.numpy(), P.numpy()
    return G, P


def pose_joints(poses, rest_joints, trans=None):
    """Joint positions (..., 24, 3) of axis-angle poses (..., 24, 3); see :func:`forward_kinematics`."""
    return forward_kinematics(axis_angle_to_matrix(poses), rest_joints, trans)[1]
