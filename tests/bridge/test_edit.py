"""Edits of a motion: trim, retime, mirror, loop."""

import numpy as np
import pytest

from bridge.editing.edit import MIRROR, loop, mirror, parse_span, retime, trim
from bridge.errors import UsageError
from bridge.motion import Motion
from bridge.rotations import axis_angle_to_matrix
from bridge.skeleton import NEUTRAL_REST_JOINTS, forward_kinematics

from motion_fixtures import random_motion_joints


@pytest.fixture
def motion():
    poses, trans, _ = random_motion_joints(T=60, seed=3, scale=0.4)
    rest = NEUTRAL_REST_JOINTS + np.random.default_rng(0).normal(0, 0.01, (24, 3))  # not symmetric
    return Motion(poses=poses, trans=trans, fps=30.0, rest_joints=rest)


def test_mirror_twice_is_the_input_and_mirrors_every_joint(motion):
    twice = mirror(mirror(motion))
    np.testing.assert_allclose(twice.poses, motion.poses, atol=1e-12)
    np.testing.assert_allclose(twice.trans, motion.trans, atol=1e-12)
    np.testing.assert_allclose(twice.rest_joints, motion.rest_joints, atol=1e-12)
    once = mirror(motion)
    S = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(once.joints(), motion.joints()[:, MIRROR] @ S, atol=1e-12)
    G = forward_kinematics(axis_angle_to_matrix(motion.poses), motion.skeleton)[0]
    G_m = forward_kinematics(axis_angle_to_matrix(once.poses), once.skeleton)[0]
    np.testing.assert_allclose(G_m, S @ G[:, MIRROR] @ S, atol=1e-12)  # every rotation reflected


def test_trim_in_frames_and_seconds(motion):
    assert parse_span("10:40", motion) == (10, 40)
    assert parse_span("0.5s:1s", motion) == (15, 30)
    assert parse_span(":20", motion) == (0, 20) and parse_span("50:", motion) == (50, 60)
    t = trim(motion, 10, 40)
    np.testing.assert_array_equal(t.poses, motion.poses[10:40])
    with pytest.raises(UsageError, match=r"--trim 50:70: .*the clip has 60 frames \(2.00 s at 30 fps\)"):
        parse_span("50:70", motion)
    with pytest.raises(UsageError, match=r"'x' is neither"):
        parse_span("x:10", motion)


def test_speed_plays_faster_at_the_same_rate(motion):
    fast = retime(motion, 2.0)
    assert fast.fps == 30.0 and fast.num_frames == 30
    np.testing.assert_allclose(fast.joints()[:, :22], motion.joints()[::2, :22][:30], atol=1e-9)
    slow = retime(motion, 0.5)
    assert slow.num_frames == 119
    with pytest.raises(UsageError, match="--speed"):
        retime(motion, 0.0)


def test_loop_runs_on_from_its_last_frame_into_its_first(motion):
    looped = loop(motion, 0.5)
    assert looped.num_frames == 60 - 15
    G = forward_kinematics(axis_angle_to_matrix(looped.poses), looped.skeleton)[0]

    def step(a, b):  # the largest joint rotation between two frames, radians
        rel = np.swapaxes(G[a], -1, -2) @ G[b]
        return np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)).max()

    inner = max(step(t, t + 1) for t in range(looped.num_frames - 1))
    assert step(looped.num_frames - 1, 0) <= 2 * inner
    # the root moves on by the clip's own way across the floor, its height loops
    assert abs(looped.trans[0, 1] - motion.trans[45, 1]) < 1e-12
    with pytest.raises(UsageError, match=r"--loop: the clip \(60 frames, 2.00 s\) is too short .* 121 frames"):
        loop(motion, 2.0)
