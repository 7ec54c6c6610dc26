"""Animated glTF: the file's structure as the spec requires, its skinning evaluated from the file
alone against our own full-weight LBS, trimesh reading it, and the convert verb's user errors."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
import torch

from avatar.body import BodyModel
from avatar.cli import main
from avatar.demo import procedural_walk
from avatar.export.gltf import accessor, read_glb, save_gltf
from bridge.rotations import quat_to_matrix
from bridge.skeleton import JOINT_NAMES, PARENTS


@pytest.fixture(scope="module")
def body():
    return BodyModel.default()


@pytest.fixture(scope="module")
def walk():
    m = procedural_walk(seconds=1.0, fps=20.0)
    rng = np.random.default_rng(0)
    m.poses = m.poses + rng.normal(0, 0.4, m.poses.shape)  # beyond a walk: bends everywhere
    return m


@pytest.fixture(scope="module")
def glb(tmp_path_factory, body, walk):
    path = tmp_path_factory.mktemp("gltf") / "walk.glb"
    save_gltf([("walk", walk), ("still", walk.resample(10.0))], body, path)
    return path, *read_glb(path)


def test_structure_follows_the_spec(glb, body):
    _, doc, binary = glb
    assert doc["asset"]["version"] == "2.0"
    # every accessor lies inside its view, and the view inside the buffer
    for a in doc["accessors"]:
        v = doc["bufferViews"][a["bufferView"]]
        assert v.get("byteOffset", 0) + v["byteLength"] <= doc["buffers"][0]["byteLength"] == len(binary)
        assert v.get("byteOffset", 0) % 4 == 0
        arr = accessor(doc, binary, doc["accessors"].index(a))
        assert arr.nbytes <= v["byteLength"]
        if "min" in a:
            np.testing.assert_allclose(arr.min(0), a["min"], rtol=1e-6)
            np.testing.assert_allclose(arr.max(0), a["max"], rtol=1e-6)
    prim = doc["meshes"][0]["primitives"][0]
    assert "min" in doc["accessors"][prim["attributes"]["POSITION"]]  # required by the spec
    skin = doc["skins"][0]
    names = [doc["nodes"][j]["name"] for j in skin["joints"]]
    assert names == list(JOINT_NAMES)
    # skinned mesh nodes carry no transform, and are not under a transformed node
    mesh_nodes = [i for i, n in enumerate(doc["nodes"]) if "skin" in n]
    for i in mesh_nodes:
        assert not {"matrix", "translation", "rotation", "scale"} & set(doc["nodes"][i])
        assert i in doc["scenes"][0]["nodes"]
    # the joints' tree is SMPL's; inverse bind matrices invert the rest pose
    for j, jn in enumerate(skin["joints"]):
        for c in doc["nodes"][jn].get("children", []):
            assert PARENTS[skin["joints"].index(c)] == j
    ibm = accessor(doc, binary, skin["inverseBindMatrices"]).reshape(24, 4, 4).transpose(0, 2, 1)
    np.testing.assert_allclose(ibm[:, :3, 3], -body.arrays["rest_joints"], atol=1e-6)
    joints = accessor(doc, binary, prim["attributes"]["JOINTS_0"])
    weights = accessor(doc, binary, prim["attributes"]["WEIGHTS_0"])
    assert joints.max() < 24 and np.allclose(weights.sum(1), 1.0, atol=1e-6) and (weights >= 0).all()
    assert len(doc["animations"]) == 2 and doc["animations"][0]["name"] == "walk"
    for anim in doc["animations"]:
        for s in anim["samplers"]:
            t = accessor(doc, binary, s["input"])[:, 0]
            assert (np.diff(t) > 0).all() and t[0] == 0
        for ch in anim["channels"]:
            if ch["target"]["path"] == "rotation":
                q = accessor(doc, binary, anim["samplers"][ch["sampler"]]["output"])
                np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    times = accessor(doc, binary, doc["animations"][0]["samplers"][0]["input"])[:, 0]
    np.testing.assert_allclose(np.diff(times), 1 / 20.0, atol=1e-6)


def _evaluate(doc, binary, anim: int, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """Skinned vertices and joint positions at a key, from the file alone (glTF's rules)."""
    nodes = doc["nodes"]
    skin = doc["skins"][0]
    local = {}
    for i, n in enumerate(nodes):
        M = np.eye(4)
        M[:3, 3] = n.get("translation", [0, 0, 0])
        local[i] = M
    a = doc["animations"][anim]
    for ch in a["channels"]:
        out = accessor(doc, binary, a["samplers"][ch["sampler"]]["output"])[frame].astype(np.float64)
        node = ch["target"]["node"]
        if ch["target"]["path"] == "rotation":
            local[node][:3, :3] = quat_to_matrix(out[[3, 0, 1, 2]])
        else:
            local[node][:3, 3] = out
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    world = {}
    for i in range(len(nodes)):  # parents come first in our files
        world[i] = world[parent[i]] @ local[i] if i in parent else local[i]
    ibm = accessor(doc, binary, skin["inverseBindMatrices"]).reshape(24, 4, 4).transpose(0, 2, 1)
    J = np.stack([world[j] @ ibm[k] for k, j in enumerate(skin["joints"])])
    prim = doc["meshes"][0]["primitives"][0]["attributes"]
    v = accessor(doc, binary, prim["POSITION"]).astype(np.float64)
    idx, w = accessor(doc, binary, prim["JOINTS_0"]), accessor(doc, binary, prim["WEIGHTS_0"]).astype(np.float64)
    T = np.einsum("vk,vkrc->vrc", w, J[idx])
    verts = (T[:, :3, :3] @ v[..., None])[..., 0] + T[:, :3, 3]
    heads = np.stack([world[j][:3, 3] for j in skin["joints"]])
    return verts, heads


def test_skinning_from_the_file_matches_our_lbs(glb, body, walk):
    _, doc, binary = glb
    for t in (0, walk.num_frames // 2, walk.num_frames - 1):
        verts, heads = _evaluate(doc, binary, 0, t)
        with torch.no_grad():
            out = body.forward(torch.as_tensor(walk.poses[t:t + 1]), torch.as_tensor(walk.trans[t:t + 1]))
        d = np.linalg.norm(verts - out.vertices[0].numpy(), axis=1)
        assert np.median(d) <= 0.5e-3 and np.percentile(d, 99) <= 2e-3, (t, np.median(d), np.percentile(d, 99))
        np.testing.assert_allclose(heads, out.joints[0].numpy(), atol=1e-4)


def test_mesh_render_and_glb_pose_one_body(tmp_path, body):
    """A joint-position motion is solved on the body's own skeleton by every verb that outputs
    the body: `mesh --frame k`, the motion `render` draws, and frame k of the .glb agree."""
    import trimesh

    from bridge.formats import load_motion

    path = _mdm(tmp_path)
    k = 7
    assert main(["mesh", str(path), "--out", str(tmp_path / "f.ply"), "--frame", str(k)]) == 0
    mesh = trimesh.load(tmp_path / "f.ply", process=False).vertices
    m = load_motion(path, rest_joints=body.arrays["rest_joints"])  # what render and view pose
    with torch.no_grad():
        rendered = body.forward(torch.as_tensor(m.poses[k:k + 1]), torch.as_tensor(m.trans[k:k + 1])).vertices[0]
    np.testing.assert_allclose(mesh, rendered.numpy(), atol=1e-5)
    assert main(["convert", str(path), str(tmp_path / "a.glb")]) == 0
    verts, _ = _evaluate(*read_glb(tmp_path / "a.glb")[:2], 0, k)
    d = np.linalg.norm(verts - mesh, axis=1)
    assert np.median(d) <= 1e-5 and np.percentile(d, 99) <= 2e-3  # the file's 4 weights a vertex


def test_trimesh_reads_the_static_mesh(glb, body):
    import trimesh

    scene = trimesh.load(glb[0])
    mesh = next(iter(scene.geometry.values()))
    assert len(mesh.vertices) == body.num_vertices and len(mesh.faces) == body.faces.shape[0]


def _mdm(tmp_path):
    J = procedural_walk(seconds=1.0, fps=20.0).joints()[:, :22].astype(np.float32)
    motion = np.stack([J.transpose(1, 2, 0)] * 2)
    path = tmp_path / "results.npy"
    np.save(path, {"motion": motion, "text": ["walk", "stroll"], "lengths": np.array([20, 15]),
                   "num_samples": 2, "num_repetitions": 1}, allow_pickle=True)
    return path


def test_convert_writes_every_sample_with_all(tmp_path, capsys):
    src = _mdm(tmp_path)
    assert main(["convert", str(src), str(tmp_path / "all.glb"), "--all"]) == 0
    doc, binary = read_glb(tmp_path / "all.glb")
    assert [a["name"] for a in doc["animations"]] == ["walk (sample 0, repetition 0)", "stroll (sample 1, repetition 0)"]
    lengths = [accessor(doc, binary, a["samplers"][0]["input"]).shape[0] for a in doc["animations"]]
    assert lengths == [20, 15]
    assert "2 animations" in capsys.readouterr().out


@pytest.mark.parametrize("case", ["unknown_body", "sample_out_of_range", "output_exists", "read_only_folder",
                                  "betas_on_default_body", "fbx_without_blender"])
def test_convert_user_errors_leave_nothing(tmp_path, capsys, monkeypatch, case):
    src = _mdm(tmp_path)
    out = tmp_path / "out" / "m.glb"
    out.parent.mkdir()
    argv = ["convert", str(src), str(out)]
    if case == "unknown_body":
        argv += ["--body", str(tmp_path / "SMPL_NEUTRAL.pkl")]
    elif case == "sample_out_of_range":
        argv += ["--sample", "5"]
    elif case == "output_exists":
        out.write_bytes(b"mine")
    elif case == "read_only_folder":
        if __import__("os").geteuid() == 0:  # root writes into any folder of its own: use sysfs
            if not __import__("os").path.isdir("/sys/kernel"):
                pytest.skip("no read-only folder for root here")
            out = pathlib.Path("/sys/kernel/m.glb")
            argv[2] = str(out)
        else:
            out.parent.chmod(0o555)
    elif case == "betas_on_default_body":
        argv += ["--betas", "0.5,0.1"]
    elif case == "fbx_without_blender":
        import importlib.util

        monkeypatch.delenv("MOTION2AVATAR_BLENDER_PYTHON", raising=False)
        real = importlib.util.find_spec
        monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "bpy" else real(n, *a))
        argv[2] = str(out.with_suffix(".fbx"))
    before = sorted(p.name for p in out.parent.iterdir())
    assert main(argv) == 2
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(err) == 1 and err[0].startswith("motion2avatar convert: error: ")
    if case == "fbx_without_blender":
        assert "pip install 'motion2avatar[fbx]'" in err[0]
    assert sorted(p.name for p in out.parent.iterdir()) == before
    if case == "output_exists":
        assert out.read_bytes() == b"mine"


def test_batch_writes_one_glb_per_sample(tmp_path, capsys):
    src = _mdm(tmp_path)
    assert main(["batch", str(src), "--out", str(tmp_path / "out"), "--ext", ".glb", "--workers", "1"]) == 0
    files = sorted(p.name for p in (tmp_path / "out").glob("*.glb"))
    assert files == ["results_s0_r0.glb", "results_s1_r0.glb"]
    doc, binary = read_glb(tmp_path / "out" / "results_s1_r0.glb")
    assert doc["animations"][0]["name"] == "stroll"
    assert accessor(doc, binary, doc["animations"][0]["samplers"][0]["input"]).shape[0] == 15
    assert main(["batch", str(src), "--out", str(tmp_path / "g"), "--ext", ".glb", "--grid"]) == 2
