"""Training poses for synthetic captures: key poses a capture session asks a subject for, and
random poses within joint limits.

A multi-view capture of a person for avatar fitting is a short session of poses: arms overhead,
squats, steps, reaching, waving, turning. `key_and_random_poses` makes such a session as a
`Motion`: its frames alternate between the key poses (each with a small random variation)
and random poses drawn within per-joint limits, each facing a random direction. It is what
`benchmarks/fit.py`'s hard protocol trains on, so that a walk is not all the avatar sees.

Axes are SMPL's (Y up, facing +Z, the left arm along +X in the rest pose); angles in radians.
"""

from __future__ import annotations

import numpy as np

from bridge.motion import Motion
from bridge.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from bridge.skeleton import JOINT_NAMES

J = {n: i for i, n in enumerate(JOINT_NAMES)}
X, Y, Z = np.eye(3)


def _rot(axis, degrees):
    return np.asarray(axis, float) * np.radians(degrees)


# name -> {joint: axis-angle}; joints not named stay at rest
KEY_POSES = {
    "stand": {"left_shoulder": _rot(Z, -65), "right_shoulder": _rot(Z, 65)},
    "arms_overhead": {"left_shoulder": _rot(Z, 80), "right_shoulder": _rot(Z, -80),
                      "left_elbow": _rot(Z, 10), "right_elbow": _rot(Z, -10)},
    "t_pose": {},
    "squat": {"left_hip": _rot(X, -95), "right_hip": _rot(X, -95), "left_knee": _rot(X, 110),
              "right_knee": _rot(X, 110), "spine1": _rot(X, 25), "left_ankle": _rot(X, -15),
              "right_ankle": _rot(X, -15), "left_shoulder": _rot(Y, -80), "right_shoulder": _rot(Y, 80)},
    "step_left": {"left_hip": _rot(X, -35), "left_knee": _rot(X, 25), "right_hip": _rot(X, 20),
                  "right_knee": _rot(X, 10), "left_shoulder": _rot(Z, -70) + _rot(Y, 20),
                  "right_shoulder": _rot(Z, 70) + _rot(Y, 20)},
    "step_right": {"right_hip": _rot(X, -35), "right_knee": _rot(X, 25), "left_hip": _rot(X, 20),
                   "left_knee": _rot(X, 10), "left_shoulder": _rot(Z, -70) - _rot(Y, 20),
                   "right_shoulder": _rot(Z, 70) - _rot(Y, 20)},
    "reach_forward": {"left_shoulder": _rot(Y, -85), "right_shoulder": _rot(Y, 85), "spine2": _rot(X, 15)},
    "reach_down": {"spine1": _rot(X, 35), "spine2": _rot(X, 25), "left_shoulder": _rot(Z, -80) + _rot(Y, -30),
                   "right_shoulder": _rot(Z, 80) + _rot(Y, 30), "left_knee": _rot(X, 20), "right_knee": _rot(X, 20)},
    "wave_right": {"right_shoulder": _rot(Z, -60), "right_elbow": _rot(Y, 95), "left_shoulder": _rot(Z, -70)},
    "wave_left": {"left_shoulder": _rot(Z, 60), "left_elbow": _rot(Y, -95), "right_shoulder": _rot(Z, 70)},
    "twist": {"spine1": _rot(Y, 25), "spine2": _rot(Y, 20), "spine3": _rot(Y, 15), "neck": _rot(Y, 20),
              "left_shoulder": _rot(Z, -45), "right_shoulder": _rot(Z, 45), "left_elbow": _rot(Y, -60),
              "right_elbow": _rot(Y, 60)},
    "lunge": {"left_hip": _rot(X, -80), "left_knee": _rot(X, 85), "right_hip": _rot(X, 25),
              "right_knee": _rot(X, 50), "spine1": _rot(X, 10), "left_shoulder": _rot(Z, 20),
              "right_shoulder": _rot(Z, -20)},
}

# joint -> (axis, lowest, highest) in degrees for hinge joints; others: a cone of this half-angle
HINGES = {"left_knee": (X, 0, 130), "right_knee": (X, 0, 130), "left_elbow": (Y, -140, 0),
          "right_elbow": (Y, 0, 140)}
CONES = {"pelvis": 0, "left_hip": 55, "right_hip": 55, "spine1": 20, "spine2": 15, "spine3": 15,
         "left_ankle": 20, "right_ankle": 20, "left_foot": 10, "right_foot": 10, "neck": 25, "head": 20,
         "left_collar": 12, "right_collar": 12, "left_shoulder": 75, "right_shoulder": 75,
         "left_wrist": 35, "right_wrist": 35, "left_hand": 10, "right_hand": 10}
# random shoulders centre on arms half down, hips on legs slightly forward, not on the T-pose
CONE_CENTRES = {"left_shoulder": _rot(Z, -40), "right_shoulder": _rot(Z, 40),
                "left_hip": _rot(X, -20), "right_hip": _rot(X, -20)}


def _cone(rng, degrees):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    # uniform over the cone's solid angle would crowd the rim; a uniform angle is nearer a person's poses
    return axis * np.radians(degrees) * rng.uniform(0, 1)


def random_pose(rng) -> np.ndarray:
    """(24, 3) axis-angle within the joint limits above (the root left at rest)."""
    pose = np.zeros((24, 3))
    for name, deg in CONES.items():
        r = _cone(rng, deg)
        c = CONE_CENTRES.get(name)
        if c is not None:
            r = matrix_to_axis_angle(axis_angle_to_matrix(c) @ axis_angle_to_matrix(r))
        pose[J[name]] = r
    for name, (axis, lo, hi) in HINGES.items():
        pose[J[name]] = axis * np.radians(rng.uniform(lo, hi))
    return pose


def key_pose(name: str, rng, jitter_degrees: float = 8.0) -> np.ndarray:
    """(24, 3) the named key pose, each of its joints turned by up to `jitter_degrees` more."""
    pose = np.zeros((24, 3))
    for joint, r in KEY_POSES[name].items():
        pose[J[joint]] = matrix_to_axis_angle(axis_angle_to_matrix(r) @ axis_angle_to_matrix(_cone(rng, jitter_degrees)))
    return pose


def key_and_random_poses(frames: int, seed: int = 0, fps: float = 15.0) -> Motion:
    """A capture session of `frames` poses: even frames cycle through KEY_POSES, odd frames are
    random poses; every frame faces a random direction (a turn about Y). The pelvis stays at
    the origin's height of the rest pose (synth keeps the subject on its spot)."""
    rng = np.random.default_rng(seed)
    names = list(KEY_POSES)
    poses = np.zeros((frames, 24, 3))
    for t in range(frames):
        poses[t] = key_pose(names[(t // 2) % len(names)], rng) if t % 2 == 0 else random_pose(rng)
        poses[t, 0] = Y * rng.uniform(-np.pi, np.pi)
    return Motion(poses=poses, trans=np.zeros((frames, 3)), fps=fps, source_format="key poses")
