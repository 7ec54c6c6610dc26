"""Blender's own importers read our .glb and .fbx as our LBS poses the body (skips without bpy).

Blender runs in its own interpreter ($MOTION2AVATAR_BLENDER_PYTHON, or this one if it has bpy),
as `motion2avatar convert ... .fbx` runs it. At the first, a middle and the last frame the
evaluated mesh must match our full-weight LBS of the same body and pose (median ≤ 0.5 mm,
99th percentile ≤ 2 mm: four weights a vertex cost up to 0.75 mm there) and the bones' heads
our forward kinematics (≤ 0.1 mm); the frame count must match.
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
import torch

from avatar.body import BodyModel
from avatar.demo import procedural_walk
from avatar.export.gltf import save_animation
from bridge.skeleton import JOINT_NAMES


def _blender_python():
    """The interpreter `convert ... .fbx` would run Blender in, or a skip saying there is none."""
    from avatar.export.fbx import blender_python
    from bridge.errors import UsageError

    try:
        return blender_python()
    except UsageError as e:
        pytest.skip(str(e))


# In Blender: import FILE (glTF or FBX) at the motion's frame rate; for each key k write the
# evaluated mesh's world vertices and the bones' world heads, in our axes (Blender is Z up).
DUMP = r"""
import sys, json, bpy, numpy as np
path, out, fps, keys = sys.argv[1], sys.argv[2], float(sys.argv[3]), json.loads(sys.argv[4])
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = round(fps), round(fps) / fps
if path.endswith(".fbx"):
    bpy.ops.import_scene.fbx(filepath=path)
else:
    bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in scene.objects if o.type == "ARMATURE")
mesh = next(o for o in scene.objects if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers))
action = arm.animation_data.action
first, last = action.frame_range
names = json.loads(sys.argv[5])
verts, heads = [], []
for k in keys:
    scene.frame_set(int(round(first)) + k)
    dg = bpy.context.evaluated_depsgraph_get()
    ev = mesh.evaluated_get(dg)
    m = ev.to_mesh()
    co = np.empty(len(m.vertices) * 3)
    m.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3) @ np.array(ev.matrix_world)[:3, :3].T + np.array(ev.matrix_world)[:3, 3]
    ev.to_mesh_clear()
    verts.append(co)
    heads.append([tuple(arm.matrix_world @ arm.pose.bones[n].head) for n in names])
to_ours = lambda p: np.stack([p[..., 0], p[..., 2], -p[..., 1]], -1)
np.savez(out, verts=to_ours(np.array(verts)), heads=to_ours(np.array(heads)),
         frames=round(last - first) + 1)
"""


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    exe = _blender_python()
    body = BodyModel.default()
    m = procedural_walk(seconds=2.0, fps=30.0)
    rng = np.random.default_rng(1)
    m.poses = m.poses + rng.normal(0, 0.35, m.poses.shape)  # bends everywhere, not only a walk's
    root = tmp_path_factory.mktemp("blender")
    return exe, body, m, root


def _check(exe, body, m, path, root):
    keys = [0, m.num_frames // 2, m.num_frames - 1]
    out = root / (path.stem + ".npz")
    r = subprocess.run([exe, "-c", DUMP, str(path), str(out), repr(m.fps), json.dumps(keys), json.dumps(JOINT_NAMES)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    got = np.load(out)
    assert int(got["frames"]) == m.num_frames
    with torch.no_grad():
        ref = body.forward(torch.as_tensor(m.poses[keys]), torch.as_tensor(m.trans[keys]))
    for i, k in enumerate(keys):
        d = np.linalg.norm(got["verts"][i] - ref.vertices[i].numpy(), axis=1)
        assert np.median(d) <= 0.5e-3 and np.percentile(d, 99) <= 2e-3, (k, np.median(d), np.percentile(d, 99))
        assert np.abs(got["heads"][i] - ref.joints[i].numpy()).max() <= 1e-4, k


def test_blender_imports_our_glb_as_our_lbs(case):
    exe, body, m, root = case
    path = save_animation([("walk", m)], body, root / "walk.glb")
    _check(exe, body, m, path, root)


def test_blender_reimports_our_fbx_as_our_lbs(case, monkeypatch):
    exe, body, m, root = case
    monkeypatch.setenv("MOTION2AVATAR_BLENDER_PYTHON", exe)
    path = save_animation([("walk", m)], body, root / "walk.fbx")
    _check(exe, body, m, path, root)


def test_blender_frame_of_the_glb_is_mesh_of_that_frame(case, tmp_path):
    """A joint-position motion (an MDM results file): Blender's frame k of `convert OUT.glb` is
    `mesh --frame k`, to 0.01 mm at the median (both solve it on the body's own skeleton)."""
    import trimesh

    from avatar.cli import main

    exe, _, _, _ = case
    J = procedural_walk(seconds=1.5, fps=20.0).joints()[:, :22].astype(np.float32)
    np.save(tmp_path / "results.npy", {"motion": J.transpose(1, 2, 0)[None], "text": ["walk"],
                                       "lengths": np.array([len(J)]), "num_samples": 1, "num_repetitions": 1},
            allow_pickle=True)
    assert main(["convert", str(tmp_path / "results.npy"), str(tmp_path / "w.glb")]) == 0
    keys = [3, len(J) - 2]
    out = tmp_path / "w.npz"
    r = subprocess.run([exe, "-c", DUMP, str(tmp_path / "w.glb"), str(out), "20.0", json.dumps(keys),
                        json.dumps(JOINT_NAMES)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    got = np.load(out)
    for i, k in enumerate(keys):
        assert main(["mesh", str(tmp_path / "results.npy"), "--out", str(tmp_path / f"{k}.ply"), "--frame", str(k)]) == 0
        mesh = trimesh.load(tmp_path / f"{k}.ply", process=False).vertices
        d = np.linalg.norm(got["verts"][i] - mesh, axis=1)
        assert np.median(d) <= 1e-5 and np.percentile(d, 99) <= 2e-3, (k, np.median(d), np.percentile(d, 99))
