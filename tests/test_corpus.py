"""A corpus of malformed inputs and absurd flags for every verb.

Each case runs the CLI in this process (an unexpected exception is a traceback and fails the
test) and asserts: exit status 2 with one line on stderr naming the problem, or, where the
mutation leaves a valid file (a flipped byte inside the numbers), exit 0; nothing left beside
the outputs (no temporaries, no partial outputs); the input files unchanged, byte for byte.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from avatar.cli import main
from bridge.skeleton import NEUTRAL_REST_JOINTS

T = 4


def _joints():
    return NEUTRAL_REST_JOINTS[None, :22] + np.linspace(0, 0.1, T)[:, None, None] * [0, 0, 1]


def _write_inputs(root: Path) -> dict:
    """One valid file per reader, built by the project's own code or from its layouts."""
    from bridge.formats import save_motion
    from bridge.motion import Motion

    files = {}
    np.save(root / "joints.npy", _joints())
    files["joints"] = root / "joints.npy"
    motion = np.stack([_joints().transpose(1, 2, 0).astype(np.float32)] * 2)
    np.save(root / "results.npy", {"motion": motion, "text": ["walk", "walk"], "lengths": np.array([T, T]),
                                   "num_samples": 2, "num_repetitions": 1}, allow_pickle=True)
    files["mdm"] = root / "results.npy"
    rng = np.random.default_rng(0)
    m = Motion(poses=0.2 * rng.standard_normal((T, 24, 3)), trans=0.1 * rng.standard_normal((T, 3)), fps=30.0)
    for key, name in (("amass", "m.npz"), ("aistpp", "m.pkl"), ("bvh", "m.bvh")):
        save_motion(m, root / name)
        files[key] = root / name
    np.save(root / "feats.npy", np.zeros((T, 263), np.float32))
    files["humanml3d"] = root / "feats.npy"
    with open(root / "edge.pkl", "wb") as f:
        pickle.dump({"smpl_poses": m.poses.reshape(T, 72), "smpl_trans": m.trans, "full_pose": np.zeros((T, 24, 3))}, f)
    files["edge"] = root / "edge.pkl"
    np.save(root / "fine.npy", np.zeros((T, 315)))
    files["finedance"] = root / "fine.npy"
    np.save(root / "six.npy", np.zeros((1, 25, 6, T), np.float32))
    files["rot6d"] = root / "six.npy"
    return files


def _mutations(data: bytes, rng) -> dict:
    """name -> mutated bytes: truncations, header damage, noise."""
    n = len(data)
    out = {"empty": b"", "one_byte": data[:1], "trunc10": data[: n // 10], "trunc50": data[: n // 2],
           "trunc90": data[: n * 9 // 10], "noise": rng.integers(0, 256, n, dtype=np.uint8).tobytes(),
           "zeros": bytes(n)}
    for k, at in enumerate((0, 8, 64)):
        if at < n:
            b = bytearray(data)
            b[at] ^= 0xFF
            out[f"flip{k}"] = bytes(b)
    return out


READERS = ["joints", "mdm", "amass", "aistpp", "bvh", "humanml3d", "edge", "finedance", "rot6d"]
MUTATIONS = ["empty", "one_byte", "trunc10", "trunc50", "trunc90", "noise", "zeros", "flip0", "flip1", "flip2"]
# exit 0 allowed: mutations that may leave a valid file (a flipped byte in the data, zeros in a text file)
MAY_PASS = {"flip1", "flip2"}

FILE_CASES = [(verb, reader, mut) for verb in ("info", "convert", "render") for reader in READERS for mut in MUTATIONS
              if verb != "render" or mut in ("empty", "trunc50", "noise", "flip0")]

# absurd and misleading flags on valid inputs: (name, argv with {joints}, {mdm}, {out}, {tmp})
FLAG_CASES = [
    ("fps_zero", ["convert", "{joints}", "{out}.bvh", "--fps", "0"]),
    ("fps_neg", ["convert", "{joints}", "{out}.bvh", "--fps", "-3"]),
    ("fps_nan", ["convert", "{joints}", "{out}.bvh", "--fps", "nan"]),
    ("fps_inf", ["convert", "{joints}", "{out}.bvh", "--fps", "inf"]),
    ("fps_huge", ["convert", "{joints}", "{out}.bvh", "--fps", "1e9"]),
    ("fps_text", ["convert", "{joints}", "{out}.bvh", "--fps", "fast"]),
    ("input_fps_zero", ["convert", "{joints}", "{out}.bvh", "--input-fps", "0"]),
    ("out_ext", ["convert", "{joints}", "{out}.xyz"]),
    ("out_is_input", ["convert", "{joints}", "{joints}"]),
    ("out_is_dir", ["convert", "{joints}", "{tmp}"]),
    ("out_missing_dir", ["convert", "{joints}", "{tmp}/nope/x.bvh"]),
    ("sample_neg", ["convert", "{mdm}", "{out}.bvh", "--sample", "-1"]),
    ("sample_big", ["convert", "{mdm}", "{out}.bvh", "--sample", "99"]),
    ("rep_big", ["convert", "{mdm}", "{out}.bvh", "--repetition", "5"]),
    ("missing_input", ["info", "{tmp}/missing.npy"]),
    ("input_is_dir", ["info", "{tmp}"]),
    ("size_zero", ["render", "{joints}", "--out", "{out}.mp4", "--size", "0"]),
    ("size_neg", ["render", "{joints}", "--out", "{out}.mp4", "--size", "-5"]),
    ("size_huge", ["render", "{joints}", "--out", "{out}.mp4", "--size", "100000"]),
    ("size_text", ["render", "{joints}", "--out", "{out}.mp4", "--size", "big"]),
    ("gaussians_zero", ["render", "{joints}", "--out", "{out}.mp4", "--gaussians", "0"]),
    ("gaussians_huge", ["render", "{joints}", "--out", "{out}.mp4", "--gaussians", "1000000000000"]),
    ("quality_big", ["render", "{joints}", "--out", "{out}.mp4", "--quality", "99"]),
    ("background_bad", ["render", "{joints}", "--out", "{out}.mp4", "--background", "#12"]),
    ("transparent_video", ["render", "{joints}", "--out", "{out}.mp4", "--background", "transparent"]),
    ("exr_video", ["render", "{joints}", "--out", "{out}.mp4", "--exr"]),
    ("camera_bogus", ["render", "{joints}", "--out", "{out}.mp4", "--camera", "overhead"]),
    ("camera_missing_json", ["render", "{joints}", "--out", "{out}.mp4", "--camera", "{tmp}/none.json"]),
    ("camera_bad_json", ["render", "{joints}", "--out", "{out}.mp4", "--camera", "{tmp}/bad.json"]),
    ("camera_wrong_json", ["render", "{joints}", "--out", "{out}.mp4", "--camera", "{tmp}/wrong.json"]),
    ("camera_dataset_missing", ["render", "{joints}", "--out", "{out}.mp4", "--camera", "{tmp}:3"]),
    ("floor_bad", ["render", "{joints}", "--out", "{out}.mp4", "--floor", "grass"]),
    ("grid_on_joints", ["render", "{joints}", "--out", "{out}.mp4", "--grid"]),
    ("grid_samples_bad", ["render", "{mdm}", "--out", "{out}.mp4", "--grid", "--samples", "7"]),
    ("grid_samples_text", ["render", "{mdm}", "--out", "{out}.mp4", "--grid", "--samples", "a,b"]),
    ("samples_without_grid", ["render", "{mdm}", "--out", "{out}.mp4", "--samples", "0"]),
    ("avatar_missing", ["render", "{joints}", "--out", "{out}.mp4", "--avatar", "{tmp}/none.pt"]),
    ("avatar_is_motion", ["render", "{joints}", "--out", "{out}.mp4", "--avatar", "{joints}"]),
    ("render_out_is_input", ["render", "{joints}", "--out", "{joints}"]),
    ("mesh_bad_frame", ["mesh", "{joints}", "--out", "{out}.obj", "--frame", "99"]),
    ("mesh_bad_body", ["mesh", "{joints}", "--out", "{out}.obj", "--body", "{joints}"]),
    ("export_missing", ["export-ply", "{tmp}/none.pt", "{out}.ply"]),
    ("export_not_pt", ["export-ply", "{joints}", "{out}.ply"]),
    ("eval_missing", ["eval", "{tmp}/none.pt", "{tmp}"]),
    ("fit_not_dataset", ["fit", "{tmp}", "--out", "{out}.pt"]),
    ("fit_iters_zero", ["fit", "{tmp}", "--out", "{out}.pt", "--iters", "0"]),
    ("fit_dssim_nan", ["fit", "{tmp}", "--out", "{out}.pt", "--dssim", "nan"]),
    ("fit_frames_bad", ["fit", "{tmp}", "--out", "{out}.pt", "--frames", "a:b"]),
    ("fit_size_zero", ["fit", "{tmp}", "--out", "{out}.pt", "--size", "0"]),
    ("synth_frames_zero", ["synth", "{out}_synth", "--frames", "0"]),
    ("synth_motion_bad", ["synth", "{out}_synth", "--motion", "{tmp}/bad.json"]),
    ("batch_nothing", ["batch", "{tmp}/*.none", "--out", "{out}_batch"]),
    ("batch_workers_zero", ["batch", "{joints}", "--out", "{out}_batch", "--workers", "0"]),
    ("batch_out_file", ["batch", "{joints}", "--out", "{joints}"]),
    ("batch_exr", ["batch", "{joints}", "--out", "{out}_batch", "--exr"]),
    ("format_amass_on_joints", ["convert", "{joints}", "{out}.bvh", "--format", "amass"]),
    ("format_rot6d_on_mdm", ["convert", "{mdm}", "{out}.bvh", "--format", "rot6d"]),
    ("format_bvh_on_npy", ["convert", "{joints}", "{out}.bvh", "--format", "bvh"]),
    ("format_aistpp_on_npz", ["convert", "{amass}", "{out}.bvh", "--format", "aistpp"]),
    ("format_edge_on_mdm", ["convert", "{mdm}", "{out}.bvh", "--format", "edge"]),
    ("format_finedance_on_joints", ["convert", "{joints}", "{out}.bvh", "--format", "finedance"]),
    ("format_bailando_on_joints", ["convert", "{joints}", "{out}.bvh", "--format", "bailando"]),
    ("format_humanml3d_on_joints", ["convert", "{joints}", "{out}.bvh", "--format", "humanml3d"]),
    ("format_mdm_smpl_on_joints", ["convert", "{joints}", "{out}.bvh", "--format", "mdm_smpl"]),
]

SMALL = ["--size", "16", "--gaussians", "1000", "--fps", "5"]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    valid = root / "valid"
    valid.mkdir()
    files = _write_inputs(valid)
    rng = np.random.default_rng(1)
    mutated = {}
    for key, path in files.items():
        for name, data in _mutations(path.read_bytes(), rng).items():
            d = root / "mutated" / f"{key}_{name}"
            d.mkdir(parents=True)
            p = d / path.name
            p.write_bytes(data)
            mutated[(key, name)] = p
    (root / "bad.json").write_text("{not json")
    (root / "wrong.json").write_text(json.dumps({"K": [[1, 0], [0, 1]], "R": "x", "t": [0, 0]}))
    return root, files, mutated


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _check(argv, watch: Path, capsys, may_pass: bool, expected_outputs=()):
    before = _digest(watch)
    code = main(argv)
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip() and "%|" not in x]
    after = _digest(watch)
    new = sorted(set(after) - set(before))
    assert "Traceback" not in err
    assert {k: v for k, v in after.items() if k in before} == before, "an input changed"
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith(f"motion2avatar {argv[0]}: error: "), err
        assert new == [], f"left behind: {new}"
    else:
        assert code == 0 and may_pass, f"exit {code}: {err}"
        assert not [n for n in new if Path(n).name.startswith(".")], f"temporaries left: {new}"


@pytest.mark.parametrize("verb, reader, mutation", FILE_CASES, ids=["-".join(c) for c in FILE_CASES])
def test_malformed_files(corpus, capsys, verb, reader, mutation):
    root, _, mutated = corpus
    src = mutated[(reader, mutation)]
    out = src.parent / ("out.bvh" if verb == "convert" else "out.png")
    argv = {"info": ["info", str(src)], "convert": ["convert", str(src), str(out)],
            "render": ["render", str(src), "--out", str(out), *SMALL]}[verb]
    _check(argv, root, capsys, may_pass=mutation in MAY_PASS)


@pytest.mark.parametrize("name, argv", FLAG_CASES, ids=[c[0] for c in FLAG_CASES])
def test_absurd_flags(corpus, capsys, name, argv):
    root, files, _ = corpus
    fill = {"joints": str(files["joints"]), "mdm": str(files["mdm"]), "amass": str(files["amass"]),
            "out": str(root / f"out_{name}"), "tmp": str(root)}
    args = [a.format(**fill) for a in argv]
    if args[0] == "render" and "--size" not in args:
        args += ["--size", "16", "--fps", "5"]
    try:
        _check(args, root, capsys, may_pass=False)
    except SystemExit as e:  # argparse's own refusals: status 2 and its usage line
        assert e.code == 2
        err = capsys.readouterr().err
        assert "error:" in err and "Traceback" not in err


# joint files as real ones differ from HumanML3D's conventions: name -> (make from metre joints, exit 0?)
ALMOST_RIGHT = {
    "mm": (lambda J: J * 1000.0, True), "cm": (lambda J: J * 100.0, True),
    "zup": (lambda J: J[..., [0, 2, 1]] * [1.0, -1.0, 1.0], True), "far": (lambda J: J + 1e7, True),
    "origin": (lambda J: J * 0.0, False), "int32": (lambda J: J.astype(np.int32), False),
    "nan": (lambda J: np.where(np.arange(J.size).reshape(J.shape) == 31, np.nan, J), False),
}
ALMOST_CASES = [(verb, name) for verb in ("info", "convert", "render") for name in ALMOST_RIGHT]


@pytest.mark.parametrize("verb, name", ALMOST_CASES, ids=["-".join(c) for c in ALMOST_CASES])
def test_almost_right_joint_files(tmp_path, capsys, verb, name):
    """Other units, Z up or far from the origin: read, with at most one line saying what was
    inferred; degenerate or non-finite: one line naming the fault, never a linear-algebra or
    numpy message."""
    make, ok = ALMOST_RIGHT[name]
    J = NEUTRAL_REST_JOINTS[None, :22] + np.linspace(0, 0.3, 8)[:, None, None] * [0, 0, 1]
    src = tmp_path / f"{name}.npy"
    np.save(src, make(J))
    out = tmp_path / ("out.bvh" if verb == "convert" else "out.png")
    argv = {"info": ["info", str(src)], "convert": ["convert", str(src), str(out)],
            "render": ["render", str(src), "--out", str(out), *SMALL]}[verb]
    code = main(argv)
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip() and "%|" not in x]
    assert code == (0 if ok else 2), err
    assert len(err) <= 1 and not any(w in " ".join(err) for w in ("SVD", "converge", "np.int64", "Warning"))
    if not ok:
        assert err[0].startswith(f"motion2avatar {verb}: error: {src}: ")
    elif name in ("mm", "cm", "zup"):
        assert len(err) == 1 and "inferred" in err[0]


def test_the_corpus_is_large_enough():
    assert len(FILE_CASES) + len(FLAG_CASES) + len(ALMOST_CASES) >= 200
