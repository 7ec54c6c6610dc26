"""Decoding HumanML3D's redundant motion features into joint positions.

HumanML3D (Guo et al., CVPR 2022) describes a motion of J joints frame by frame with
``4 + 3(J-1) + 6(J-1) + 3J + 4`` numbers: 263 for its 22 SMPL joints, 251 for KIT-ML's 21.
MDM, MoMask, T2M-GPT, MLD and StableMoFusion predict this vector. Per frame:

====================  ======  ==========================================================
slice                  size    meaning
====================  ======  ==========================================================
``[0]``                1       root yaw velocity: half the yaw angle change to the next frame
``[1:3]``              2       root X/Z velocity to the next frame, in the root's facing frame
``[3]``                1       root height (Y)
``[4 : 4+3(J-1)]``     3(J-1)  joints 1..J-1 relative to the root, in the root's facing frame
rest                           local 6D rotations, joint velocities, foot contacts (not used
                               for positions)
====================  ======  ==========================================================

:func:`features_to_joints` follows HumanML3D's ``recover_from_ric``: the facing half-angle is
the running sum of the yaw velocities of the *previous* frames (0 at frame 0), giving the
quaternion (cos a, 0, sin a, 0), i.e. a rotation by 2a about +Y; root X/Z integrate the
previous frames' velocities, each rotated back to the world by the facing of the frame it
leads into; the first frame's root sits above the origin.

KIT-ML, the other data set HumanML3D's code processes (the section at the end):
KIT-ML's 21-joint skeleton and its mapping onto SMPL's first 22 joints.

KIT-ML (Plappert et al. 2016) as HumanML3D processes it, which is what MDM, T2M-GPT and
MoMask trained on KIT output: millimetres, Y up, facing +Z, 12.5 frames/s. The joint order is
HumanML3D's ``kit_kinematic_chain`` ([0, 11, 12, 13, 14, 15], [0, 16, 17, 18, 19, 20],
[0, 1, 2, 3, 4], [3, 5, 6, 7], [3, 8, 9, 10]); which side is which comes from its
``face_joint_indx = [11, 16, 5, 8]`` (right hip, left hip, right shoulder, left shoulder) and
``fid_r = [14, 15]`` / ``fid_l = [19, 20]`` (foot contacts):

====  =========================  ====  =========================
0     root (pelvis)              11    right hip
1     lower back (BP)            12    right knee
2     thorax (BT)                13    right ankle
3     lower neck (BLN)           14    right ball of the foot
4     upper neck / head (BUN)    15    right toe tip
5-7   right shoulder, elbow,     16    left hip
      wrist                      17-20 left knee, ankle, ball, toe tip
8-10  left shoulder, elbow, wrist
====  =========================  ====  =========================

KIT has no spine2, no collars and no hands. :func:`kit_to_smpl_joints` places SMPL's spine2
and collars at fixed affine combinations of nearby KIT joints (spine2 from the lower back,
thorax and lower neck; each collar from the lower neck, that shoulder and the thorax), with
weights fitted so that SMPL's own T-pose, written as KIT joints, gets its spine2 and collars
back (to 3-7 mm); so a KIT T-pose solves to near-zero rotations. The toe tips are not used
(SMPL's foot joint is the ball of the foot).
"""

from __future__ import annotations

import numpy as np

from bridge.skeleton import NEUTRAL_REST_JOINTS

__all__ = ["features_to_joints", "feature_rotations", "feature_size", "KIT_JOINTS", "KIT_FPS", "kit_to_smpl_joints"]


def feature_size(num_joints: int) -> int:
    """Length of the HumanML3D feature vector for ``num_joints`` joints (22 -> 263, 21 -> 251)."""
    return 4 + 9 * (num_joints - 1) + 3 * num_joints + 4


_JOINTS_OF_SIZE = {feature_size(22): 22, feature_size(21): 21}


def _features(features, mean, std, name: str):
    """(float64 de-normalised features, input dtype, joint count, numpy input?)."""
    import torch  # here, not at the top: reading other formats needs no torch

    is_numpy = not isinstance(features, torch.Tensor)
    x = torch.as_tensor(np.asarray(features) if is_numpy else features)
    if x.ndim < 2 or x.shape[-1] not in _JOINTS_OF_SIZE:
        raise ValueError(f"{name}: features: expected shape (..., T, 263) or (..., T, 251), got {tuple(x.shape)}")
    f = x.to(torch.float64)
    if std is not None:
        f = f * torch.as_tensor(np.asarray(std), dtype=torch.float64)
    if mean is not None:
        f = f + torch.as_tensor(np.asarray(mean), dtype=torch.float64)
    return f, x.dtype, _JOINTS_OF_SIZE[x.shape[-1]], is_numpy


def feature_rotations(features, *, mean=None, std=None):
    """The local joint rotations HumanML3D's features carry: (..., T, 263) -> (..., T, 21, 3, 3)
    for joints 1..21 (KIT-ML: (..., T, 251) -> (..., T, 20, 3, 3)).

    The block after the positions, ``[4+3(J-1) : 4+9(J-1)]`` ([67:193] for HumanML3D), is 6D
    in the **columns** convention: HumanML3D's ``quaternion_to_cont6d`` concatenates the first
    two columns of each matrix (unlike MDM's SMPL path, which takes rows). The rotations are
    HumanML3D's own IK of its skeleton (each bone turned from its raw rest direction), not SMPL
    poses; the positions (:func:`features_to_joints`) are what this project solves SMPL from.
    ``mean`` / ``std`` as in :func:`features_to_joints`. numpy or torch in, the same out."""
    from bridge.rotations import rot6d_to_matrix

    f, dtype, J, is_numpy = _features(features, mean, std, "feature_rotations")
    start = 4 + 3 * (J - 1)
    d6 = f[..., start:start + 6 * (J - 1)].reshape(*f.shape[:-1], J - 1, 6)
    R = rot6d_to_matrix(d6, convention="columns").to(dtype)
    return R.numpy() if is_numpy else R


def features_to_joints(features, *, mean=None, std=None):
    """HumanML3D features (..., T, 263) or KIT-ML (..., T, 251) -> joints (..., T, J, 3).

    ``mean`` / ``std`` (shape (D,)) undo the datasets' normalisation first
    (``features * std + mean``), for models whose raw output is still normalised.
    Accepts numpy or torch, returns the same kind and dtype; computed in float64.
    """
    import torch

    f, dtype, J, is_numpy = _features(features, mean, std, "features_to_joints")
    # 1. Facing angle (a rotation by 2a about +Y) from the previous frames' yaw velocities.
    a = torch.cumsum(f[..., 0], dim=-1) - f[..., 0]
    c, s = torch.cos(2 * a), torch.sin(2 * a)
    # 2. Root X/Z: the velocity stored at frame t-1 is expressed in frame t's facing; rotate it
    #    back by frame t's -2a and integrate.
    vx, vz = f[..., :-1, 1], f[..., :-1, 2]
    cp, sp = c[..., 1:], s[..., 1:]
    zero = torch.zeros_like(f[..., :1, 0])
    root_x = torch.cumsum(torch.cat([zero, cp * vx - sp * vz], -1), -1)
    root_z = torch.cumsum(torch.cat([zero, sp * vx + cp * vz], -1), -1)
    root = torch.stack([root_x, f[..., 3], root_z], -1)
    # 3. Root-relative joints in the facing frame, rotated by -2a and moved to the root's X/Z.
    local = f[..., 4 : 4 + 3 * (J - 1)].reshape(*f.shape[:-1], J - 1, 3)
    lx, ly, lz = local.unbind(-1)
    c1, s1 = c[..., None], s[..., None]
    joints = torch.stack([c1 * lx - s1 * lz + root_x[..., None], ly, s1 * lx + c1 * lz + root_z[..., None]], -1)
    out = torch.cat([root[..., None, :], joints], -2).to(dtype)
    return out.numpy() if is_numpy else out


# --------------------------------------------------------------------------------------------
# KIT-ML

KIT_JOINTS = 21
KIT_FPS = 12.5
# SMPL joint j (0..21) <- KIT joint _KIT_OF_SMPL[j]; -1 marks the joints KIT lacks.
_KIT_OF_SMPL = (0, 16, 11, 1, 17, 12, -1, 18, 13, 2, 19, 14, 3, -1, -1, 4, 8, 5, 9, 6, 10, 7)
# The KIT joints each missing SMPL joint is placed from.
_SOURCES = {6: (1, 2, 3), 13: (3, 8, 2), 14: (3, 5, 2)}


def _affine_weights():
    """Weights (summing to 1) that best rebuild each missing SMPL joint of the neutral T-pose
    from the SMPL joints its KIT sources stand for."""
    smpl_of_kit = {k: j for j, k in enumerate(_KIT_OF_SMPL) if k >= 0}
    weights = {}
    for j, sources in _SOURCES.items():
        A = np.vstack([np.stack([NEUTRAL_REST_JOINTS[smpl_of_kit[k]] for k in sources], 1), np.ones(len(sources))])
        weights[j] = np.linalg.lstsq(A, np.r_[NEUTRAL_REST_JOINTS[j], 1.0], rcond=None)[0]
    return weights


_WEIGHTS = _affine_weights()


def kit_to_smpl_joints(joints_mm) -> np.ndarray:
    """KIT-ML joints (T, 21, 3) in millimetres -> SMPL-order joints (T, 22, 3) in metres."""
    K = np.asarray(joints_mm, dtype=np.float64) / 1000.0
    if K.ndim != 3 or K.shape[1:] != (KIT_JOINTS, 3):
        raise ValueError(f"kit_to_smpl_joints: joints: expected shape (T, 21, 3), found {K.shape}")
    out = np.empty(K.shape[:1] + (22, 3))
    for j, k in enumerate(_KIT_OF_SMPL):
        out[:, j] = K[:, k] if k >= 0 else np.einsum("s,tsi->ti", _WEIGHTS[j], K[:, list(_SOURCES[j])])
    return out
