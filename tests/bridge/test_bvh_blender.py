"""Blender's own BVH importer reproduces our joint positions, and a BVH that Blender's own
exporter writes of Blender's own Rigify metarig reads as the metarig moved (skips without a
Blender Python: $MOTION2AVATAR_BLENDER_PYTHON, or bpy importable here)."""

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


# In Blender: Rigify's human metarig (159 bones: face, fingers, heels), its spine, legs, arms and
# head turned smoothly over 40 frames and the hips moved, exported by Blender's BVH exporter;
# the bone heads of every frame saved, in our axes.
EXPORT = r"""
import sys, json, bpy, addon_utils, numpy as np
out_bvh, out_npy, names = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
bpy.ops.wm.read_factory_settings(use_empty=True)
addon_utils.enable("rigify", default_set=True)
bpy.ops.object.armature_human_metarig_add()
arm, scene = bpy.context.object, bpy.context.scene
T = 40
scene.frame_start, scene.frame_end = 1, T
bpy.ops.object.mode_set(mode="POSE")
rng = np.random.default_rng(0)
moving = ["spine", "spine.001", "spine.002", "spine.003", "spine.004", "spine.006", "thigh.L", "shin.L", "foot.L",
          "thigh.R", "shin.R", "foot.R", "shoulder.L", "upper_arm.L", "forearm.L", "hand.L", "upper_arm.R",
          "forearm.R", "hand.R"]
knots = {b: rng.normal(0, 0.35, (3, 3)) for b in moving}
for f in range(1, T + 1):
    s = (f - 1) / (T - 1)
    for b in moving:
        pb = arm.pose.bones[b]
        pb.rotation_mode = "XYZ"
        k = knots[b]
        pb.rotation_euler = tuple(k[0] * (1 - s) ** 2 + 2 * k[1] * s * (1 - s) + k[2] * s * s)
        pb.keyframe_insert("rotation_euler", frame=f)
    arm.pose.bones["spine"].location = (0.0, 0.1 * s, 0.0)
    arm.pose.bones["spine"].keyframe_insert("location", frame=f)
heads = []
for f in range(1, T + 1):
    scene.frame_set(f)
    heads.append([tuple(arm.matrix_world @ arm.pose.bones[n].head) for n in names])
bpy.ops.object.mode_set(mode="OBJECT")
bpy.ops.export_anim.bvh(filepath=out_bvh, frame_start=1, frame_end=T)
h = np.array(heads)
np.save(out_npy, np.stack([h[..., 0], h[..., 2], -h[..., 1]], -1))
"""


def test_blenders_exporter_on_a_rigify_metarig_reads_as_it_moved(tmp_path):
    from bridge.formats import load_motion

    exe = _blender_python()
    bones = {(1, 4): ("thigh.L", "shin.L"), (4, 7): ("shin.L", "foot.L"), (2, 5): ("thigh.R", "shin.R"),
             (5, 8): ("shin.R", "foot.R"), (16, 18): ("upper_arm.L", "forearm.L"), (18, 20): ("forearm.L", "hand.L"),
             (17, 19): ("upper_arm.R", "forearm.R"), (19, 21): ("forearm.R", "hand.R"), (0, 12): ("spine", "spine.004"),
             (12, 15): ("spine.004", "spine.006")}
    names = sorted({n for pair in bones.values() for n in pair})
    r = subprocess.run([exe, "-c", EXPORT, str(tmp_path / "rig.bvh"), str(tmp_path / "h.npy"), json.dumps(names)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    heads = np.load(tmp_path / "h.npy")
    m = load_motion(tmp_path / "rig.bvh")  # Blender writes Z up: inferred
    assert m.conventions["up"] == "z" and m.conventions["skeleton"].startswith("rigify skeleton") and m.fps == 24.0
    J = m.joints()
    np.testing.assert_allclose(J[:, 0], heads[:, names.index("spine")], atol=1e-5)
    err = []
    for (a, b), (na, nb) in bones.items():
        f, s = heads[:, names.index(nb)] - heads[:, names.index(na)], J[:, b] - J[:, a]
        cos = (f * s).sum(-1) / (np.linalg.norm(f, axis=-1) * np.linalg.norm(s, axis=-1))
        err.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    err = np.stack(err)
    assert err.mean() <= 2.0 and np.percentile(err, 99) <= 8.0, (err.mean(), np.percentile(err, 99))
