"""clean: the floor, contacts, feet held by two-bone IK, jitter; on the joints' soles (the body's
mesh is tests/avatar/test_clean_body.py's)."""

from dataclasses import replace

import numpy as np
import pytest

from bridge.editing.clean import ROUGH, _runs, clean, detect_contacts, roughness, smooth
from bridge.editing.edit import mirror, trim
from bridge.editing.quality import FEET, SOLE, quality
from bridge.motion import Motion
from bridge.skeleton import NEUTRAL_REST_JOINTS, PARENTS


def march(seconds=4.0, fps=30.0, drift=0.0, lift=0.0):
    """Marching on the spot: each leg in turn raises its knee (hip and knee flexion, a half sine
    a second) while the other stands straight, the arms swinging; the standing foot is planted
    exactly (the root does not move) unless the root `drift`s forward (m/s: the planted foot
    then slides with it), and `lift` floats the whole body (m)."""
    T = round(seconds * fps)
    t = np.arange(T) / fps
    poses = np.zeros((T, 24, 3))
    for hip, knee, phase in ((1, 4, 0.0), (2, 5, np.pi)):
        a = np.maximum(np.sin(2 * np.pi * 0.5 * t + phase), 0.0) ** 2 * 0.9
        poses[:, hip, 0] = -a  # the thigh forward and up
        poses[:, knee, 0] = 2 * a  # the shin back
    poses[:, 16, 2] = -1.2 + 0.3 * np.sin(2 * np.pi * 0.5 * t)  # arms down, swinging
    poses[:, 17, 2] = 1.2 + 0.3 * np.sin(2 * np.pi * 0.5 * t)
    poses[:, 3, 1] = 0.1 * np.sin(2 * np.pi * 0.25 * t)  # a turn of the spine
    trans = np.zeros((T, 3))
    trans[:, 2] = drift * t
    trans[:, 1] = lift
    return Motion(poses=poses, trans=trans, fps=fps)


def leg_reach_ok(m):
    """Bone lengths of the posed skeleton equal the rest skeleton's (IK changes rotations only)."""
    J = m.joints()
    rest = m.skeleton
    for j in range(1, 24):
        d = np.linalg.norm(J[:, j] - J[:, PARENTS[j]], axis=-1)
        np.testing.assert_allclose(d, np.linalg.norm(rest[j] - rest[PARENTS[j]]), atol=1e-9)


def test_a_planted_march_is_left_as_it_is():
    m = march()
    c, report = clean(m)
    assert abs(report.floor - (m.joints()[:, list(FEET), 1] - SOLE).min()) < 0.005
    moved = np.linalg.norm(c.joints() - (m.joints() - [0, report.floor, 0]), axis=-1)
    assert moved.mean() < 0.01  # real mocap's bar: 1 cm
    assert quality(c, 0.0)["skating_ratio"] <= quality(m)["skating_ratio"] + 1e-9
    assert not report.smoothed
    # each foot is down while the other marches, about half the time
    for a, b in ((0, 1), (2, 3)):
        share = (report.contacts[:, a] | report.contacts[:, b]).mean()
        assert 0.35 < share < 0.8


def test_a_floating_sliding_march_is_put_on_the_floor_and_its_feet_held():
    m = march(drift=0.05, lift=0.015)  # a slow slide, as generated stances slide
    before = quality(m, floor=(march().joints()[:, list(FEET), 1] - SOLE).min())
    c, report = clean(m)
    after = quality(c, 0.0)
    assert after["sliding_mm"] <= 0.4 * before["sliding_mm"]
    assert after["floating_mm"] <= 5.0
    leg_reach_ok(c)
    J = c.joints()
    drifts = []
    for k, joint in enumerate(FEET):
        for a, b in _runs(report.held[:, k]):
            P = J[a:b, joint]
            drifts.append(np.linalg.norm(P[:, [0, 2]] - P[:, [0, 2]].mean(0), axis=-1).mean())
            fade = round(0.15 * m.fps) + 1  # eased onto the floor over a run's first and last 0.15 s
            np.testing.assert_allclose(P[fade:-fade, 1] - SOLE[k], 0.0, atol=1e-3)
    assert drifts and np.mean(drifts) <= 0.005
    step = lambda J: np.linalg.norm(np.diff(J[:, list(FEET)], axis=0), axis=-1).max()  # noqa: E731
    assert step(J) < 1.25 * step(m.joints())  # no pops: no foot moves much faster than the motion moved it
    # away from the legs, only the root moved, by what the legs could not reach
    upper = [0, 3, 6, 9, 12, 15, 16, 17, 18, 19, 20, 21]
    np.testing.assert_array_equal(c.poses[:, upper[1:]], m.poses[:, upper[1:]])
    assert np.linalg.norm(J[:, upper] - (m.joints()[:, upper] - [0, report.floor, 0]), axis=-1).mean() < 0.02


def test_given_contacts_are_the_ones_held():
    m = march(drift=0.25)
    none = np.zeros((m.num_frames, 4), bool)
    c, report = clean(m, contacts=none)
    assert not report.held.any()
    np.testing.assert_array_equal(c.poses, m.poses)  # nothing to hold, nothing rough: only the floor moved
    every = np.ones((m.num_frames, 4), bool)
    with pytest.raises(ValueError, match=r"contacts: expected shape \(120, 4\)"):
        clean(m, contacts=every[:10])


def test_jitter_is_smoothed_only_when_rougher_than_mocap_and_keeps_a_fast_peak():
    m = march()
    assert roughness(m) < ROUGH
    rng = np.random.default_rng(0)
    noisy = replace(m, poses=m.poses + rng.normal(0, 0.01, m.poses.shape) * (np.arange(24) > 0)[:, None])
    assert roughness(noisy) > ROUGH
    c, report = clean(noisy, lock=False)
    assert report.smoothed and quality(c, 0.0)["jitter"] < quality(noisy)["jitter"] / 4
    # a fast arm swing (one turn of the shoulder in 0.3 s) keeps its peak speed
    fast = march()
    t = np.arange(fast.num_frames) / fast.fps
    fast.poses[:, 16, 1] = 1.5 * np.exp(-((t - 2) / 0.1) ** 2)
    wrist = lambda mm: np.linalg.norm(np.diff(mm.joints()[:, 20], axis=0), axis=-1).max()  # noqa: E731
    assert wrist(smooth(fast)) >= 0.9 * wrist(fast)


def test_contacts_follow_edits():
    m = march()
    m.contacts = detect_contacts(m.joints() - [0, (m.joints()[:, list(FEET), 1] - SOLE).min(), 0], m.fps)
    np.testing.assert_array_equal(trim(m, 10, 50).contacts, m.contacts[10:50])
    np.testing.assert_array_equal(mirror(m).contacts, m.contacts[:, [2, 3, 0, 1]])
    half = m.resample(15.0)
    np.testing.assert_array_equal(half.contacts, m.contacts[::2])
    assert Motion(poses=m.poses, trans=m.trans, fps=30, rest_joints=NEUTRAL_REST_JOINTS,
                  contacts=m.contacts.astype(int)).contacts.dtype == bool
