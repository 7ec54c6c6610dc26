"""Shared test data for the bridge tests."""

import numpy as np
from bridge.skeleton import NEUTRAL_REST_JOINTS, pose_joints


def random_motion_joints(T=40, seed=0, scale=0.5):
    """Joint positions (T, 24, 3) of smooth random SMPL poses on the neutral skeleton."""
    rng = np.random.default_rng(seed)
    knots = rng.normal(0, scale, (4, 24, 3))
    t = np.linspace(0, 1, T)[:, None, None]
    poses = knots[0] * (1 - t) ** 3 + 3 * knots[1] * t * (1 - t) ** 2 + 3 * knots[2] * t**2 * (1 - t) + knots[3] * t**3
    poses[:, [10, 11, 15, 22, 23]] = 0  # joints without children: rotation unobservable
    # knees and elbows are hinges that bend one way, as in real motion
    flex = np.abs(poses[:, [4, 5, 18, 19]].sum(-1))
    poses[:, [4, 5, 18, 19]] = 0
    poses[:, 4, 0] = flex[:, 0]
    poses[:, 5, 0] = flex[:, 1]
    poses[:, 18, 1] = -flex[:, 2]
    poses[:, 19, 1] = flex[:, 3]
    trans = np.stack([np.linspace(0, 1, T), 0.9 + 0.05 * np.sin(6 * t[:, 0, 0]), np.linspace(0, 0.5, T)], -1)
    return poses, trans, pose_joints(poses, NEUTRAL_REST_JOINTS, trans)
