"""The files public text-to-motion repositories commit, one of every layout, each written as its
writer writes it (tests/bridge/field_files.py): `info`, `render` and `convert` read them all."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "bridge"))  # the bridge tests' writers

from avatar.cli import main  # noqa: E402
from bridge.formats import load_motion  # noqa: E402
from field_files import write_all  # noqa: E402

NAMES = ["smpl2bvh.bvh", "momask.bvh", "cmu.bvh", "rigify.bvh", "fit72.npy", "fit75.npy", "fit85.npy", "t2mgpt.npy",
         "flat66.npy", "mdm263.npy", "wrapped_joints.npy", "wrapped_poses.npy", "wrapped_feats.npy",
         "wrapped_smpl.pkl", "dance.csv", "joints.txt"]
STATS = {"mdm263.npy"}  # z-normalised: read with the statistics they were normalised with


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("field")
    files = write_all(root)
    assert sorted(files) == sorted(NAMES)
    return root


def _stats(root, name):
    return ["--mean", str(root / "Mean.npy"), "--std", str(root / "Std.npy")] if name in STATS else []


@pytest.mark.parametrize("name", NAMES)
def test_info_reads_it(corpus, name, capsys):
    assert main(["info", str(corpus / name), *_stats(corpus, name)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] > 10 and info["units"] in ("m", "cm")


@pytest.mark.parametrize("name", NAMES)
def test_convert_reads_it(corpus, name, tmp_path):
    assert main(["convert", str(corpus / name), str(tmp_path / "out.npz"), *_stats(corpus, name)]) == 0
    assert load_motion(tmp_path / "out.npz").num_frames > 10


@pytest.mark.parametrize("name", NAMES)
def test_render_reads_it(corpus, name, tmp_path):
    assert main(["render", str(corpus / name), "--out", str(tmp_path / "out.png"), "--size", "64",
                 *_stats(corpus, name)]) == 0
    assert (tmp_path / "out.png").stat().st_size > 0


def test_the_same_motion_whatever_the_layout(corpus):
    """Every layout of the one source motion gives its joint directions back (positions are
    solved on each file's own skeleton; rotations keep SMPL's)."""
    ref = load_motion(corpus / "fit75.npy").joints()
    bones = [(1, 4), (4, 7), (2, 5), (5, 8), (16, 18), (18, 20), (17, 19), (19, 21)]

    def directions(J):
        d = np.stack([J[:, b] - J[:, a] for a, b in bones], 1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    for name in ("smpl2bvh.bvh", "momask.bvh", "cmu.bvh", "rigify.bvh", "fit72.npy", "fit85.npy", "t2mgpt.npy",
                 "flat66.npy", "wrapped_joints.npy", "wrapped_poses.npy", "wrapped_smpl.pkl", "dance.csv",
                 "joints.txt"):
        J = load_motion(corpus / name).joints()
        angle = np.degrees(np.arccos(np.clip((directions(J) * directions(ref)).sum(-1), -1, 1)))
        assert angle.mean() < 1.0, (name, angle.mean())


def test_normalised_features_are_refused_without_statistics(corpus, capsys, tmp_path):
    assert main(["render", str(corpus / "mdm263.npy"), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "z-normalised" in err and "--mean Mean.npy --std Std.npy" in err
    assert not (tmp_path / "x.png").exists()
    assert main(["info", str(corpus / "mdm263.npy")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["normalised"] is True and info["samples"] == 3
    # with the statistics: the motion the features were made from (sample 1 of the 3)
    m = load_motion(corpus / "mdm263.npy", sample=1, mean=corpus / "Mean.npy", std=corpus / "Std.npy")
    assert m.text == "b" and m.num_frames == 39


def test_a_layout_the_content_cannot_settle_names_the_choices(tmp_path, capsys):
    rng = np.random.default_rng(0)
    np.save(tmp_path / "odd.npy", rng.normal(0, 8, (30, 72)))  # no skeleton, and rotations beyond 2 pi
    assert main(["info", str(tmp_path / "odd.npy")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--layout (poses, joints)" in err
    assert main(["info", str(tmp_path / "odd.npy"), "--layout", "poses", "--up", "y"]) == 0
    assert json.loads(capsys.readouterr().out)["because"] == "given by --layout"
    betas = np.concatenate([rng.normal(0, 0.2, (30, 75)), rng.normal(0, 1, (30, 10))], 1)  # "betas" that vary
    np.save(tmp_path / "b.npy", betas)
    assert main(["info", str(tmp_path / "b.npy")]) == 2
    assert "columns 75-84 change over the frames" in capsys.readouterr().err


def test_a_batch_is_a_set_of_samples(tmp_path, capsys):
    from field_files import source_motion

    joints = np.stack([source_motion(seed=s)[2][:, :22] for s in range(3)])  # (3, T, 22, 3)
    np.save(tmp_path / "batch.npy", joints)
    assert main(["info", str(tmp_path / "batch.npy")]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 3
    for s in range(3):
        m = load_motion(tmp_path / "batch.npy", sample=s)
        np.testing.assert_allclose(m.joints()[:, :22], joints[s], atol=2e-3)
    assert main(["render", str(tmp_path / "batch.npy"), "--sample", "3", "--out", str(tmp_path / "x.png")]) == 2
    assert "sample 3 out of range: the file has 3 samples" in capsys.readouterr().err
