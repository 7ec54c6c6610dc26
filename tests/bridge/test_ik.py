"""IK: FK'd random poses come back; MDM's real output is fitted within the issue's bounds."""

import numpy as np
import pytest

from bridge.ik import estimate_rest_skeleton, joints_to_smpl
from bridge.rotations import axis_angle_to_matrix
from bridge.skeleton import NEUTRAL_REST_JOINTS, PARENTS, forward_kinematics

from motion_fixtures import random_motion_joints


def bone_direction_error_deg(P, Q):
    out = []
    for j in range(1, P.shape[1]):
        a, b = P[:, j] - P[:, PARENTS[j]], Q[:, j] - Q[:, PARENTS[j]]
        c = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return np.stack(out, 1)


def test_rest_pose_gives_zero_rotations():
    m = joints_to_smpl(NEUTRAL_REST_JOINTS[None, :22], fps=20)
    assert np.abs(m.poses).max() < 1e-9
    np.testing.assert_allclose(m.trans, 0, atol=1e-12)


@pytest.mark.parametrize("J", [22, 24])
def test_fk_of_random_poses_is_reproduced(J):
    poses, trans, joints = random_motion_joints(T=60, seed=J)
    m = joints_to_smpl(joints[:, :J], fps=30, rest_joints=NEUTRAL_REST_JOINTS)
    back = m.joints()[:, :J]
    # positions are explained exactly on the true skeleton ...
    np.testing.assert_allclose(back, joints[:, :J], atol=1e-9)
    # ... and so are the global rotations of the joints with several children
    G, _ = forward_kinematics(axis_angle_to_matrix(m.poses), NEUTRAL_REST_JOINTS)
    G_true, _ = forward_kinematics(axis_angle_to_matrix(poses), NEUTRAL_REST_JOINTS)
    np.testing.assert_allclose(G[:, [0, 9]], G_true[:, [0, 9]], atol=1e-9)


def test_estimated_skeleton_uses_median_bone_lengths():
    _, _, joints = random_motion_joints(T=30, seed=3)
    scaled = joints * 1.1  # a taller person
    rest = estimate_rest_skeleton(scaled[:, :22])
    knee_to_ankle = np.linalg.norm(rest[7] - rest[4])
    np.testing.assert_allclose(knee_to_ankle, 1.1 * np.linalg.norm(NEUTRAL_REST_JOINTS[7] - NEUTRAL_REST_JOINTS[4]), rtol=1e-9)
    m = joints_to_smpl(scaled[:, :22], fps=20)
    np.testing.assert_allclose(m.rest_joints, rest)
    assert np.abs(m.joints()[:, :22] - scaled[:, :22]).max() < 1e-6


def rotation_jumps_deg(poses):
    R = axis_angle_to_matrix(poses)
    rel = np.einsum("tjki,tjkl->tjil", R[:-1], R[1:])
    return np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


@pytest.mark.parametrize("seed", range(6))
def test_no_flips_in_hinge_limbs(seed):
    # Large random hip and shoulder twists with knees and elbows straightening and bending
    # again: the true motion turns by < 10 degrees a frame; the twist must not flip.
    _, _, joints = random_motion_joints(T=120, seed=seed, scale=0.8)
    m = joints_to_smpl(joints[:, :22], fps=30)
    hinges = [1, 2, 4, 5, 16, 17, 18, 19]
    assert rotation_jumps_deg(m.poses[:, hinges]).max() < 25


@pytest.mark.xfail(strict=True, reason="known limitation: swing-only joints (ankles, neck) take the "
                   "smallest rotation onto their bone, which turns fast as the bone nears the opposite "
                   "of its rest direction; see bridge/ik.py")
def test_no_flips_in_swing_joints_at_extreme_poses():
    _, _, joints = random_motion_joints(T=120, seed=0, scale=1.0)
    m = joints_to_smpl(joints[:, :22], fps=30)
    assert rotation_jumps_deg(m.poses[:, [7, 8, 12]]).max() < 30


def test_refinement_does_not_increase_error():
    _, _, joints = random_motion_joints(T=30, seed=7)
    noisy = joints[:, :22] + np.random.default_rng(0).normal(0, 0.01, joints[:, :22].shape)
    plain = joints_to_smpl(noisy, fps=20)
    refined = joints_to_smpl(noisy, fps=20, refine=True, refine_iters=50)
    err = lambda m: np.linalg.norm(m.joints()[:, :22] - noisy, axis=-1).mean()
    assert err(refined) <= err(plain) + 1e-6


def test_bad_input():
    with pytest.raises(ValueError, match="22 or 24 joints"):
        joints_to_smpl(np.zeros((5, 21, 3)), fps=20)
    bad = np.zeros((5, 22, 3))
    bad[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        joints_to_smpl(bad, fps=20)


def test_real_mdm_output_within_bounds(shared_fixture):
    from bridge.safe_pickle import load_npy

    d = load_npy(shared_fixture)
    errs, dirs = [], []
    for i in range(0, 30, 7):
        P = d["motion"][i].transpose(2, 0, 1)[: d["lengths"][i]].astype(np.float64)
        Q = joints_to_smpl(P, fps=20).joints()[:, :22]
        errs.append(np.linalg.norm(Q - P, axis=-1).mean())
        dirs.append(bone_direction_error_deg(P, Q).ravel())
    assert np.mean(errs) < 0.015  # MPJPE under 1.5 cm with the input's median bone lengths
    assert np.concatenate(dirs).mean() < 1.0
