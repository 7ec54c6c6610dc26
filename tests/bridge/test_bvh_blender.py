"""Blender's own BVH importer reproduces our joint positions (skips without a Blender Python:
$MOTION2AVATAR_BLENDER_PYTHON, or bpy importable here)."""

import json
import subprocess

import numpy as np
import pytest

from bridge.motion import Motion
from bridge.skeleton import JOINT_NAMES

from motion_fixtures import random_motion_joints

# In Blender: import the BVH (Blender is Z up: its importer maps BVH (x, y, z) to (x, -z, y)
# with these axes) and write every frame's bone heads back in BVH's axes.
SCRIPT = r"""
import sys, json, bpy, numpy as np
path, out, names = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, rotate_mode="NATIVE", axis_forward="-Z", axis_up="Y")
arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
first, last = (int(v) for v in arm.animation_data.action.frame_range)
heads = []
for t in range(first, last + 1):
    bpy.context.scene.frame_set(t)
    heads.append([tuple(arm.matrix_world @ arm.pose.bones[n].head) for n in names])
h = np.array(heads)
np.save(out, np.stack([h[..., 0], h[..., 2], -h[..., 1]], -1))
"""


def _blender_python():
    """The interpreter `convert ... .fbx` would run Blender in, or a skip saying there is none."""
    from avatar.export.fbx import blender_python
    from bridge.errors import UsageError

    try:
        return blender_python()
    except UsageError as e:
        pytest.skip(str(e))


def test_blender_import_reproduces_joint_positions(tmp_path):
    exe = _blender_python()
    poses, trans, _ = random_motion_joints(T=12, seed=1, scale=0.8)
    m = Motion(poses=poses, trans=trans + np.array([0.3, 0.1, -0.2]), fps=30.0)
    m.save(tmp_path / "m.bvh")
    r = subprocess.run([exe, "-c", SCRIPT, str(tmp_path / "m.bvh"), str(tmp_path / "h.npy"), json.dumps(JOINT_NAMES)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    got = np.load(tmp_path / "h.npy")
    assert len(got) == m.num_frames
    np.testing.assert_allclose(got, m.joints(), atol=1e-5)  # the file keeps 6 decimals
