"""KIT-ML's 21-joint skeleton and its mapping onto SMPL's first 22 joints.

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

__all__ = ["KIT_JOINTS", "KIT_FPS", "kit_to_smpl_joints"]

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
