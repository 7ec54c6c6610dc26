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


def sole_heights(body: BodyModel, betas=None) -> np.ndarray:
    """(4,) how far above the body's lowest point at rest (its soles, standing) each of the
    feet's joints lies (bridge.editing.quality.FEET: ankles and balls of the feet)."""
    from bridge.editing.quality import FEET

    v, J = body.rest_shape(betas)
    return (J[0, list(FEET), 1] - v[0, :, 1].min()).astype(np.float64)


def lowest_points(body: BodyModel, betas=None):
    """A function Motion -> (T,) the height of the posed body's lowest vertex in each frame, by
    linear blend skinning as renders and .glb files pose it (pose corrective shapes left out):
    every vertex's height is one row of the skinning transforms times a fixed (96, V) matrix, so
    a frame costs one matrix product."""
    v, _ = body.rest_shape(betas)
    v = v[0].astype(np.float64)
    W = body.arrays["weights"].astype(np.float64)
    homogeneous = np.concatenate([v, np.ones((len(v), 1))], 1)
    M = (W[:, :, None] * homogeneous[:, None, :]).reshape(len(v), -1).T  # (24 * 4, V)

    def lowest(motion: Motion) -> np.ndarray:
        out = np.empty(motion.num_frames)
        trans = body_trans(motion, body)
        for start in range(0, motion.num_frames, 4 * BATCH):
            frames = slice(start, start + 4 * BATCH)
            A = body.transforms(motion.poses[frames], betas).astype(np.float64)
            out[frames] = (A[:, :, 1, :].reshape(len(A), -1) @ M).min(1) + trans[frames, 1]
        return out

    return lowest


def clean_on_body(motion: Motion, body: BodyModel, betas=None, **options):
    """bridge.editing.clean.clean on this body: on its skeleton (the pelvis kept where the
    motion puts it), its soles, and its mesh for the floor and for the body above it."""
    from dataclasses import replace

    from bridge.editing.clean import clean

    on_body = replace(motion, trans=body_trans(motion, body),
                      rest_joints=np.asarray(body.rest_shape(betas)[1][0], dtype=np.float64))
    return clean(on_body, sole=sole_heights(body, betas), lowest=lowest_points(body, betas), **options)
