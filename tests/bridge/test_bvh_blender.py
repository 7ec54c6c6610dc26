"""Blender's own BVH importer reproduces our joint positions (skips without the `bpy` wheel)."""

import numpy as np
import pytest

from bridge.motion import Motion
from bridge.skeleton import JOINT_NAMES

from motion_fixtures import random_motion_joints

bpy = pytest.importorskip("bpy", reason="Blender's Python module (pip install bpy) is not installed")


def test_blender_import_reproduces_joint_positions(tmp_path):
    poses, trans, _ = random_motion_joints(T=12, seed=1, scale=0.8)
    m = Motion(poses=poses, trans=trans + np.array([0.3, 0.1, -0.2]), fps=30.0)
    m.save(tmp_path / "m.bvh")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # Blender is Z up: its importer maps BVH (x, y, z) to (x, -z, y) with these axes.
    bpy.ops.import_anim.bvh(filepath=str(tmp_path / "m.bvh"), global_scale=1.0, rotate_mode="NATIVE",
                            axis_forward="-Z", axis_up="Y")
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
    first = int(arm.animation_data.action.frame_range[0])
    assert int(arm.animation_data.action.frame_range[1]) - first + 1 == m.num_frames
    expected = m.joints()
    got = np.empty_like(expected)
    for t in range(m.num_frames):
        bpy.context.scene.frame_set(first + t)
        for j, name in enumerate(JOINT_NAMES):
            h = arm.matrix_world @ arm.pose.bones[name].head
            got[t, j] = (h.x, h.z, -h.y)
    np.testing.assert_allclose(got, expected, atol=1e-5)  # the file keeps 6 decimals
