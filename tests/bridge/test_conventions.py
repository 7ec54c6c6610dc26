"""Joint files that are almost right — other units, Z up, far from the origin, degenerate —
read as the same motion, or refused with one clear line; never a confident wrong motion."""

import logging

import numpy as np
import pytest

from bridge.formats import describe, load_motion
from bridge.motion import MotionFormatError
from bridge.skeleton import UP_TO_Y, body_height, infer_units, infer_up

from motion_fixtures import random_motion_joints

Z_UP = UP_TO_Y["z"]  # rows @ Z_UP: Y-up points written Z up, as (x, -z, y)


@pytest.fixture(scope="module")
def joints():
    return random_motion_joints(T=30, seed=3, scale=0.3)[2][:, :22]


def _save(tmp_path, name, arr):
    path = tmp_path / name
    np.save(path, arr)
    return path


@pytest.mark.parametrize("name, transform, note", [
    ("mm", lambda J: J * 1000.0, "millimetres"),
    ("cm", lambda J: J * 100.0, "centimetres"),
    ("zup", lambda J: J @ Z_UP, "Z up"),
    ("mm_zup_float32", lambda J: (J @ Z_UP * 1000.0).astype(np.float32), "millimetres and read as Z up"),
])
def test_units_and_up_axis_are_inferred_and_said(tmp_path, joints, caplog, name, transform, note):
    ref = load_motion(_save(tmp_path, "m.npy", joints))
    with caplog.at_level(logging.WARNING, logger="motion2avatar"):
        m = load_motion(_save(tmp_path, f"{name}.npy", transform(joints)))
    assert len(caplog.records) == 1 and note in caplog.records[0].getMessage()
    assert "body height" in caplog.records[0].getMessage()
    tol = 1e-3 if name.endswith("float32") else 1e-6
    np.testing.assert_allclose(m.joints(), ref.joints(), atol=tol)
    info = describe(tmp_path / f"{name}.npy")
    assert info["units"] == ("m" if name == "zup" else name[:2]) and info["up"] == ("y" if name in ("mm", "cm") else "z")
    assert info["body_height_m"] == pytest.approx(body_height(joints), abs=2e-3)


def test_metres_y_up_say_nothing(tmp_path, joints, caplog):
    with caplog.at_level(logging.WARNING, logger="motion2avatar"):
        load_motion(_save(tmp_path, "m.npy", joints))
    assert caplog.records == []


def test_given_units_and_axes_override_the_inference(tmp_path, joints):
    # a giant in metres is still read as the user says
    path = _save(tmp_path, "cm.npy", joints * 100.0)
    m = load_motion(path, units="mm", up="y")
    np.testing.assert_allclose(m.joints()[:, :22], joints / 10.0, atol=1e-6)
    assert m.conventions["units"] == "mm"


def test_formats_that_fix_their_axes_keep_them(tmp_path, joints):
    from bridge.motion import Motion

    rng = np.random.default_rng(0)
    m = Motion(poses=0.2 * rng.standard_normal((5, 24, 3)), trans=rng.standard_normal((5, 3)), fps=30.0)
    m.save(tmp_path / "m.npz")  # AMASS, Z up
    np.testing.assert_allclose(load_motion(tmp_path / "m.npz").joints(), m.joints(), atol=1e-9)
    m.save(tmp_path / "m.pkl")  # AIST++: units fixed by its scaling
    with pytest.raises(MotionFormatError, match="aistpp fixes its units: --units does not apply"):
        load_motion(tmp_path / "m.pkl", units="mm")


def test_far_from_the_origin_keeps_its_placement_and_precision(tmp_path, joints):
    ref = load_motion(_save(tmp_path, "m.npy", joints))
    far = load_motion(_save(tmp_path, "far.npy", joints + np.array([1e7, 0.0, -3e6])))
    np.testing.assert_allclose(far.poses, ref.poses, atol=1e-6)
    np.testing.assert_allclose(far.trans - ref.trans, np.tile([1e7, 0.0, -3e6], (len(joints), 1)), atol=1e-6)


@pytest.mark.parametrize("name, make, words", [
    ("origin", lambda J: np.zeros_like(J), "zero length"),
    ("integers", lambda J: J.astype(np.int32), "zero length"),
    ("one_coincident_frame", lambda J: np.where(np.arange(len(J))[:, None, None] == 7, J[:, :1], J),
     "frame 7"),
    ("scrambled", lambda J: J[:, np.random.default_rng(0).permutation(22)], "no unit"),
    ("stretched_arms", lambda J: np.concatenate([J[:, :16], J[:, 16:] * 8.0], 1), "unlike a person"),
])
def test_degenerate_skeletons_get_one_line_naming_frames_and_joints(tmp_path, joints, name, make, words):
    with pytest.raises(MotionFormatError) as e:
        load_motion(_save(tmp_path, f"{name}.npy", make(joints)))
    msg = str(e.value)
    assert words in msg and f"{name}.npy" in msg and "\n" not in msg
    assert not any(w in msg for w in ("SVD", "converge", "linalg", "np.int64"))
    if "zero length" in msg:
        assert "-" in msg.split(":")[-1]  # names the bones' joints, e.g. pelvis-left_hip


def test_no_human_unit_names_the_measured_height(tmp_path, joints):
    with pytest.raises(MotionFormatError, match=r"measures .* no unit \(m, cm, mm\)"):
        load_motion(_save(tmp_path, "km.npy", joints * 1e-3))


def test_non_finite_values_are_placed_in_plain_numbers(tmp_path, joints):
    bad = joints.copy()
    bad[10, 3, 0] = np.nan
    with pytest.raises(MotionFormatError, match=r"found nan at frame 10, joint 3, coordinate 0$"):
        load_motion(_save(tmp_path, "nan.npy", bad))


def test_bvh_units_are_inferred_from_its_skeleton(tmp_path, joints, caplog):
    m = load_motion(_save(tmp_path, "m.npy", joints))
    m.save(tmp_path / "m.bvh")
    text = (tmp_path / "m.bvh").read_text().splitlines()
    scaled = []  # the same file in centimetres: OFFSETs and the root's positions times 100
    motion_at = text.index("MOTION")
    for i, line in enumerate(text):
        parts = line.split()
        if parts[:1] == ["OFFSET"]:
            line = line[: line.index("OFFSET")] + "OFFSET " + " ".join(f"{100 * float(v):.6f}" for v in parts[1:])
        elif i > motion_at + 2:
            line = " ".join(f"{100 * float(v):.6f}" if k < 3 else v for k, v in enumerate(parts))
        scaled.append(line)
    (tmp_path / "cm.bvh").write_text("\n".join(scaled) + "\n")
    with caplog.at_level(logging.WARNING, logger="motion2avatar"):
        cm = load_motion(tmp_path / "cm.bvh")
    assert "centimetres" in caplog.records[0].getMessage()
    np.testing.assert_allclose(cm.joints(), load_motion(tmp_path / "m.bvh").joints(), atol=1e-5)


def test_inference_on_lying_and_upside_down_skeletons(joints):
    assert infer_up(joints) == "y" and infer_up(joints @ Z_UP) == "z" and infer_up(joints @ UP_TO_Y["-y"]) == "-y"
    assert infer_units(joints)[0] == "m" and infer_units(joints * 1000)[0] == "mm"
