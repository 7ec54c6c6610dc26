"""Decoding HumanML3D features, checked against an encoder of the same definition."""

import numpy as np
import pytest
import torch

from bridge.humanml3d import feature_size, features_to_joints


def yrot(angle):
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 1, 1], R[..., 2, 0], R[..., 2, 2] = c, s, 1, -s, c
    return R


def encode(joints, yaw):
    """HumanML3D's root and ric features from joints (T, 22, 3) and per-frame facing yaw (T,).

    Definition (HumanML3D's process_file): the root quaternion r_rot = (cos(yaw/2), 0,
    sin(yaw/2), 0) rotates the world into the root's facing frame; rot velocity is the half
    angle of r_rot[t+1] r_rot[t]^-1; linear velocity is root[t+1] - root[t] in frame t+1's
    facing; ric are joints minus root X/Z in the facing frame. The last frame is dropped.
    """
    T = len(joints)
    to_facing = yrot(yaw)  # R_y(yaw) applied to world vectors
    rot_vel = (yaw[1:] - yaw[:-1]) / 2
    vel = np.einsum("tij,tj->ti", to_facing[1:], joints[1:, 0] - joints[:-1, 0])
    rel = joints.copy()
    rel[..., 0] -= joints[:, :1, 0]
    rel[..., 2] -= joints[:, :1, 2]
    ric = np.einsum("tij,tkj->tki", to_facing, rel)[:, 1:].reshape(T, -1)
    rng = np.random.default_rng(1)
    rest = rng.normal(size=(T - 1, 263 - 4 - 63))  # rotations, velocities, contacts: unused
    return np.concatenate([rot_vel[:, None], vel[:, [0, 2]], joints[:-1, 0, 1:2], ric[:-1], rest], -1)


def make_motion(T=60, seed=0):
    rng = np.random.default_rng(seed)
    yaw = np.concatenate([[0.0], np.cumsum(rng.normal(0, 0.05, T - 1))])  # frame 0 faces +Z
    local = rng.normal(0, 0.3, (22, 3)) + 0.02 * rng.normal(size=(T, 22, 3))
    local[:, 0] = 0
    root = np.stack([np.cumsum(rng.normal(0, 0.02, T)), 0.9 + 0.02 * rng.normal(size=T), np.cumsum(rng.normal(0.02, 0.02, T))], -1)
    root[:, [0, 2]] -= root[0, [0, 2]]  # HumanML3D puts the first root above the origin
    joints = root[:, None] + np.einsum("tji,tkj->tki", yrot(yaw), local)  # facing -> world
    return joints, yaw


def test_decoding_matches_encoder_definition():
    joints, yaw = make_motion()
    feats = encode(joints, yaw)
    assert feats.shape == (59, 263) and feature_size(22) == 263
    out = features_to_joints(feats)
    assert out.shape == (59, 22, 3)
    np.testing.assert_allclose(out, joints[:-1], atol=1e-9)


def test_float32_within_1e5_and_denormalisation():
    joints, yaw = make_motion(T=196, seed=2)
    feats = encode(joints, yaw)
    mean, std = feats.mean(0), feats.std(0) + 1e-3
    normed = ((feats - mean) / std).astype(np.float32)
    out = features_to_joints(normed, mean=mean, std=std)
    assert out.dtype == np.float32
    assert np.abs(out - joints[:-1]).max() < 1e-5


def test_torch_and_batch():
    joints, yaw = make_motion(T=20)
    feats = torch.from_numpy(np.stack([encode(joints, yaw)] * 3))
    out = features_to_joints(feats)
    assert isinstance(out, torch.Tensor) and out.shape == (3, 19, 22, 3)
    np.testing.assert_allclose(out[1].numpy(), joints[:-1], atol=1e-9)


def test_bad_shape():
    with pytest.raises(ValueError, match=r"263"):
        features_to_joints(np.zeros((10, 262)))


def test_the_rotation_block_reads_as_columns():
    """Features written as HumanML3D writes them (quaternion_to_cont6d: the first two columns of
    each matrix, at [67:193]) give back the rotations they were made from."""
    from scipy.spatial.transform import Rotation

    from bridge.humanml3d import feature_rotations

    rng = np.random.default_rng(4)
    R = Rotation.random(5 * 21, random_state=rng).as_matrix().reshape(5, 21, 3, 3)
    feats = rng.normal(size=(5, 263))
    feats[:, 67:193] = np.concatenate([R[..., :, 0], R[..., :, 1]], -1).reshape(5, 126)
    np.testing.assert_allclose(feature_rotations(feats), R, atol=1e-12)
    # the rows convention would give the transposes: a different rotation
    assert np.abs(feature_rotations(feats) - R.transpose(0, 1, 3, 2)).max() > 0.1
