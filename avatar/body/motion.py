"""A motion on a body: the SMPL translation that keeps the motion's pelvis in place, and the
posed body frame by frame in bounded memory."""

from __future__ import annotations

import numpy as np

from avatar.body.model import BodyModel
from bridge.motion import Motion

BATCH = 64  # frames posed at once: bounds memory on long motions


def body_trans(motion: Motion, body: BodyModel) -> np.ndarray:
    """The motion's SMPL `transl` for this body: SMPL puts the root at rest_joints[0] + trans,
    so when the motion was solved on another skeleton, shift by the difference of the rest
    pelvises to keep the pelvis where the motion puts it."""
    trans = np.asarray(motion.trans, dtype=np.float64)
    if motion.rest_joints is not None:
        trans = trans + np.asarray(motion.rest_joints)[0] - body.arrays["rest_joints"][0].astype(np.float64)
    return trans


def pose_motion(motion: Motion, body: BodyModel, frames=None, betas=None):
    """Yield (frame index, BodyOutput of one frame batch) for the motion's frames (all by
    default), BATCH frames at a time, without `trans` applied; also yields the trans used."""
    import torch  # posing runs in torch; body_trans needs none

    frames = np.arange(motion.num_frames) if frames is None else np.asarray(frames)
    trans = body_trans(motion, body)
    poses = np.asarray(motion.poses, dtype=np.float32)
    with torch.no_grad():
        for start in range(0, len(frames), BATCH):
            idx = frames[start:start + BATCH]
            b = None if betas is None else torch.as_tensor(betas, dtype=torch.float32).expand(len(idx), -1)
            yield idx, body.forward(torch.from_numpy(poses[idx]), None, b), trans[idx]
