"""Joining clips: placement at the previous end, inertialized seams."""

import numpy as np
import pytest

from bridge.errors import UsageError
from bridge.editing.join import _heading, join
from bridge.motion import Motion

from motion_fixtures import random_motion_joints


def _clip(seed, T=50, turn=0.0, start=(0.0, 0.0)):
    poses, trans, _ = random_motion_joints(T=T, seed=seed, scale=0.3)
    poses[:, 0] = [0.0, turn, 0.0]  # upright, facing `turn` about +Y
    trans[:, [0, 2]] += start
    return Motion(poses=poses, trans=trans, fps=20.0)


def _speeds(m):
    return np.linalg.norm(np.diff(m.joints(), axis=0), axis=-1).max(1) * m.fps  # fastest joint, per step


def test_each_clip_starts_where_the_previous_one_ends():
    a, b = _clip(1), _clip(2, turn=2.0, start=(5.0, -3.0))
    j, blends = join([a, b], 0.3)
    assert j.num_frames == a.num_frames + b.num_frames
    T = a.num_frames
    np.testing.assert_allclose(j.poses[:T], a.poses)
    # turned about the vertical only, to the previous heading
    assert abs(_heading(j.poses[T, 0]) - _heading(a.poses[-1, 0])) < 1e-9
    # the pelvis goes on with the previous clip's last step: no jump
    P = j.joints()[:, 0]
    expected = P[T - 1] + (P[T - 1] - P[T - 2]) * [1, 0, 1]
    assert np.linalg.norm((P[T] - expected)[[0, 2]]) < 0.01
    assert abs(P[T, 1] - P[T - 1, 1]) < 0.01
    # after the blend window, the second clip as it was (turned and moved)
    n = round(blends[0] * 20)
    rel = j.joints()[T + n:] - j.joints()[T + n:, :1]
    own = b.joints()[n:] - b.joints()[n:, :1]
    np.testing.assert_allclose(np.linalg.norm(rel, axis=-1), np.linalg.norm(own, axis=-1), atol=1e-9)


def test_no_speed_spike_at_a_seam():
    a, b = _clip(3), _clip(4, turn=-1.0)  # poses far apart: the window grows to keep the speed
    j, blends = join([a, b], 0.3)
    assert blends[0] > 0.3
    peak = max(_speeds(a).max(), _speeds(b).max())
    T = a.num_frames
    assert _speeds(j)[T - 3:T + 8].max() <= 2 * peak


def test_short_clips_and_windows_are_named():
    a, b = _clip(5), _clip(6, T=5)
    with pytest.raises(UsageError, match=r"clip 2 has 5 frames \(0.25 s\)"):
        join([a, b], 0.3)
    with pytest.raises(UsageError, match="at least one frame"):
        join([a, a], 0.01)
