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
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["features_to_joints", "feature_size"]


def feature_size(num_joints: int) -> int:
    """Length of the HumanML3D feature vector for ``num_joints`` joints (22 -> 263, 21 -> 251)."""
    return 4 + 9 * (num_joints - 1) + 3 * num_joints + 4


_JOINTS_OF_SIZE = {feature_size(22): 22, feature_size(21): 21}


def features_to_joints(features, *, mean=None, std=None):
    """HumanML3D features (..., T, 263) or KIT-ML (..., T, 251) -> joints (..., T, J, 3).

    ``mean`` / ``std`` (shape (D,)) undo the datasets' normalisation first
    (``features * std + mean``), for models whose raw output is still normalised.
    Accepts numpy or torch, returns the same kind and dtype; computed in float64.
    """
    is_numpy = not isinstance(features, torch.Tensor)
    x = torch.as_tensor(np.asarray(features) if is_numpy else features)
    if x.ndim < 2 or x.shape[-1] not in _JOINTS_OF_SIZE:
        raise ValueError(f"features_to_joints: features: expected shape (..., T, 263) or (..., T, 251), "
                         f"got {tuple(x.shape)}")
    dtype = x.dtype
    f = x.to(torch.float64)
    if std is not None:
        f = f * torch.as_tensor(np.asarray(std), dtype=torch.float64)
    if mean is not None:
        f = f + torch.as_tensor(np.asarray(mean), dtype=torch.float64)
    J = _JOINTS_OF_SIZE[x.shape[-1]]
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
