"""A built-in motion for `motion2avatar demo`: a procedural walk with arm swing and a turn."""

from __future__ import annotations

import numpy as np

from bridge.motion import Motion
from bridge.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from bridge.skeleton import JOINT_NAMES

J = {name: i for i, name in enumerate(JOINT_NAMES)}


def procedural_walk(seconds: float = 4.0, fps: float = 30.0, step_hz: float = 0.9,
                    speed: float = 1.1) -> Motion:
    """A walk of `seconds` at `speed` m/s: legs and arms swing in opposition at `step_hz`
    strides per second, knees bend in swing, the pelvis bobs, and the walker turns 90° to
    its left over the middle third. SMPL poses in the T-pose convention (arms lowered)."""
    T = max(int(round(seconds * fps)), 2)
    t = np.arange(T) / fps
    phase = 2 * np.pi * step_hz * t
    poses = np.zeros((T, 24, 3))

    def rot(joint, axis, angle):
        poses[:, J[joint]] = np.asarray(axis, float)[None] * np.asarray(angle)[:, None]

    swing = 0.45 * np.sin(phase)
    rot("left_hip", (1, 0, 0), -swing)
    rot("right_hip", (1, 0, 0), swing)
    # the knee bends while its leg swings forward
    rot("left_knee", (1, 0, 0), 0.9 * np.clip(np.sin(phase + np.pi / 2), 0, None) ** 2 + 0.05)
    rot("right_knee", (1, 0, 0), 0.9 * np.clip(np.sin(phase - np.pi / 2), 0, None) ** 2 + 0.05)
    rot("left_ankle", (1, 0, 0), 0.15 * np.sin(phase))
    rot("right_ankle", (1, 0, 0), -0.15 * np.sin(phase))
    # arms down from the T-pose, swinging against the legs, elbows a little bent
    arm = 0.35 * np.sin(phase)
    left_down = axis_angle_to_matrix(np.array([0.0, 0.0, -1.25]))
    right_down = axis_angle_to_matrix(np.array([0.0, 0.0, 1.25]))
    for side, down, sign in (("left", left_down, 1.0), ("right", right_down, -1.0)):
        fwd = axis_angle_to_matrix(np.stack([sign * arm, np.zeros(T), np.zeros(T)], 1))
        poses[:, J[f"{side}_shoulder"]] = matrix_to_axis_angle(fwd @ down)
        rot(f"{side}_elbow", (0, -sign, 0), 0.35 + 0.15 * np.sin(phase + sign * np.pi / 2))
    rot("spine1", (0, 1, 0), 0.08 * np.sin(phase))
    # turn left through the middle third; heading integrates into the path
    s = np.clip((t / t[-1] - 1 / 3) * 3, 0, 1)
    yaw = (np.pi / 2) * (3 * s ** 2 - 2 * s ** 3)
    poses[:, 0] = np.stack([np.zeros(T), yaw, np.zeros(T)], 1)
    heading = np.stack([np.sin(yaw), np.zeros(T), np.cos(yaw)], 1)
    trans = np.cumsum(heading * speed / fps, axis=0)
    trans[:, 1] = 0.02 * np.cos(2 * phase)
    return Motion(poses=poses, trans=trans, fps=fps, source_format="procedural walk",
                  text="a person walks forward, swinging their arms, and turns left")


def walk_about(seconds: float = 10.0, fps: float = 30.0) -> Motion:
    """The procedural walk with a wandering heading (it swings ±70° and drifts), so the root
    travels several metres in x and z: the case where framing the whole trajectory makes the
    figure small."""
    m = procedural_walk(seconds=seconds, fps=fps)
    t = np.arange(m.num_frames) / fps
    yaw = 1.2 * np.sin(2 * np.pi * t / 7.0) + 0.3 * t
    poses = m.poses.copy()
    poses[:, 0] = np.stack([np.zeros_like(yaw), yaw, np.zeros_like(yaw)], 1)
    heading = np.stack([np.sin(yaw), np.zeros_like(yaw), np.cos(yaw)], 1)
    trans = np.cumsum(heading * 1.1 / fps, 0)
    trans[:, 1] = m.trans[:, 1]
    return Motion(poses=poses, trans=trans, fps=fps, source_format="procedural walk",
                  text="a person walks about, turning this way and that")
