"""The flaw measures on motions whose flaws are known."""

import numpy as np

from bridge.editing.quality import SOLE, quality
from bridge.motion import Motion
from bridge.skeleton import NEUTRAL_REST_JOINTS


def _standing(T=40, fps=20.0, speed=0.0, lift=0.0):
    """The rest pose standing on a floor at 0 (soles SOLE below the feet), gliding across it at
    `speed` m/s, `lift` metres above it."""
    ground = NEUTRAL_REST_JOINTS[[7, 10, 8, 11], 1] - SOLE
    trans = np.zeros((T, 3))
    trans[:, 1] = -ground.min() + lift
    trans[:, 2] = speed * np.arange(T) / fps
    return Motion(poses=np.zeros((T, 24, 3)), trans=trans, fps=fps)


def test_a_still_body_on_the_floor_has_no_flaw():
    q = quality(_standing(), floor=0.0)
    assert q["skating_ratio"] == 0 and q["sliding_mm"] == 0 and q["penetration_mm"] == 0 and q["jitter"] == 0
    assert q["floating_mm"] < 1.0  # the lower of the feet's soles is on the floor


def test_gliding_feet_skate_and_slide():
    q = quality(_standing(speed=1.0), floor=0.0)
    assert q["skating_ratio"] > 0.85  # all pairs but the 5-frame mean's ends
    assert abs(q["sliding_mm"] - 2 * 50.0) < 5.0  # both balls, 50 mm a frame at 20 fps, weight about 1


def test_floating_and_penetration_in_millimetres():
    assert abs(quality(_standing(lift=0.03), floor=0.0)["floating_mm"] - 30.0) < 1.5
    assert abs(quality(_standing(lift=-0.02), floor=0.0)["penetration_mm"] - 20.0) < 1.5
    # the estimated floor is where the soles are, whatever the height the clip stands at
    assert abs(quality(_standing(lift=0.25))["floor_m"] - 0.25) < 0.01
