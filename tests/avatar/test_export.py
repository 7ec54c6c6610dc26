"""avatar.export and the `mesh` verb: ARAH / 3DGS-Avatar per-frame files and posed meshes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar.body.model import BodyModel
from avatar.cli import main
from avatar.export import save_arah_sequence, save_meshes
from bridge.errors import UsageError
from bridge.motion import Motion


@pytest.fixture(scope="module")
def body():
    return BodyModel.default()


def motion(T=4, seed=0):
    rng = np.random.default_rng(seed)
    return Motion(poses=rng.normal(0, 0.3, (T, 24, 3)), trans=rng.normal(0, 0.5, (T, 3)), fps=30.0)


def test_arah_sequence_layout_and_consistency(tmp_path, body):
    m = motion()
    written = save_arah_sequence(m, body, tmp_path / "seq")
    assert [p.name for p in written] == [f"{t:06d}.npz" for t in range(4)]
    with np.load(tmp_path / "seq" / "models" / "000002.npz") as z:
        shapes = {k: z[k].shape for k in z.files}
        assert shapes == {
            "root_orient": (3,), "pose_body": (63,), "pose_hand": (6,), "trans": (3,),
            "betas": (10,), "minimal_shape": (13718, 3), "Jtr_posed": (24, 3),
            "bone_transforms": (24, 4, 4),
        }
        np.testing.assert_allclose(np.concatenate([z["root_orient"], z["pose_body"], z["pose_hand"]]),
                                   m.poses[2].ravel(), atol=1e-6)
        # what ARAH does with the file: skin minimal_shape by bone_transforms, add trans
        T = np.einsum("vj,jab->vab", body.arrays["weights"], z["bone_transforms"])
        verts = np.einsum("vab,vb->va", T[:, :3, :3], z["minimal_shape"]) + T[:, :3, 3] + z["trans"]
        ours = body.forward(torch.from_numpy(m.poses[2:3]).float(), torch.from_numpy(z["trans"][None])).vertices[0]
        np.testing.assert_allclose(verts, ours.numpy(), atol=1e-5)
        np.testing.assert_allclose(z["Jtr_posed"][0], body.arrays["rest_joints"][0] + z["trans"], atol=1e-5)
    assert not list((tmp_path / "seq" / "models").glob(".*"))  # no temporary files left


def test_meshes_one_frame_and_folder(tmp_path, body):
    import trimesh

    m = motion(T=3)
    (path,) = save_meshes(m, body, tmp_path / "frame.obj", frame=1)
    mesh = trimesh.load(path, process=False)
    assert mesh.vertices.shape == (13718, 3) and mesh.faces.shape == (27420, 3)
    ours = body.forward(torch.from_numpy(m.poses[1:2]).float(), torch.from_numpy(m.trans[1:2]).float())
    np.testing.assert_allclose(mesh.vertices, ours.vertices[0].numpy(), atol=1e-5)
    written = save_meshes(m, body, tmp_path / "frames")
    assert [p.name for p in written] == ["000000.ply", "000001.ply", "000002.ply"]
    (glb,) = save_meshes(m, body, tmp_path / "f.glb")
    assert glb.stat().st_size > 100_000
    with pytest.raises(UsageError, match="frames 0..2"):
        save_meshes(m, body, tmp_path / "x.ply", frame=3)
    with pytest.raises(UsageError, match="unknown mesh extension '.stl'"):
        save_meshes(m, body, tmp_path / "x.stl")


def test_mesh_verb(tmp_path, capsys):
    m = motion(T=2)
    m.save(tmp_path / "m.npz")
    assert main(["mesh", str(tmp_path / "m.npz"), "--out", str(tmp_path / "pose.ply"), "--frame", "1"]) == 0
    assert "pose.ply" in capsys.readouterr().out
    assert (tmp_path / "pose.ply").stat().st_size > 100_000
    assert main(["mesh", str(tmp_path / "m.npz"), "--out", str(tmp_path / "nope" / "p.obj")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["mesh", str(tmp_path / "m.npz"), "--out", str(tmp_path / "p.ply"),
                 "--body", str(tmp_path / "missing.pkl")]) == 2
    assert "missing.pkl: no such file" in capsys.readouterr().err
