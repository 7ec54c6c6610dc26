"""BVH of other tools' skeletons read as SMPL: conventions found, joint directions kept."""

import json
import logging

import numpy as np
import pytest

from bridge.formats.bvh import parse_bvh
from bridge.formats import load_motion
from bridge.motion import MotionFormatError
from bridge.skeleton_map import match

from foreign_bvh import direction_errors, write
from motion_fixtures import random_motion_joints


@pytest.fixture(scope="module")
def source():
    poses, trans, _ = random_motion_joints(T=90, seed=5, scale=0.4)
    return poses, trans


@pytest.mark.parametrize("kind, convention", [("smpl", "smpl"), ("mixamo", "mixamo"), ("cmu", "cmu"),
                                              ("rigify", "rigify")])
def test_other_skeletons_keep_their_joint_directions(tmp_path, source, kind, convention, caplog):
    path = tmp_path / f"{kind}.bvh"
    positions = write(path, kind, *source, fps=30.0)
    with caplog.at_level(logging.WARNING, logger="motion2avatar"):
        m = load_motion(path)
    assert f"{convention} skeleton" in caplog.text  # the one line naming the convention
    assert m.fps == 30.0 and m.num_frames == 90
    err = direction_errors(kind, positions, m.joints())
    assert err.mean() <= 2.0 and np.percentile(err, 99) <= 8.0, (err.mean(), np.percentile(err, 99))
    # placed where the file has it, in metres (the files are in cm or m, Y or Z up)
    file_height = positions[:, :, 1].max(1) - positions[:, :, 1].min(1)
    height = m.joints()[:, :, 1].max(1) - m.joints()[:, :, 1].min(1)
    np.testing.assert_allclose(height, file_height, rtol=0.1)


def test_smpl2bvh_rotations_are_read_as_they_were_written(tmp_path, source):
    poses, trans = source
    write(tmp_path / "s.bvh", "smpl", poses, trans, fps=20.0)
    m = load_motion(tmp_path / "s.bvh")
    from bridge.rotations import axis_angle_to_matrix

    np.testing.assert_allclose(axis_angle_to_matrix(m.poses[:, :22]), axis_angle_to_matrix(poses[:, :22]),
                               atol=1e-5)
    np.testing.assert_allclose(m.poses[:, 22:], 0.0)
    # smpl2bvh's root OFFSET is zero and its position channels are SMPL's transl (in cm here)
    np.testing.assert_allclose(m.trans + m.rest_joints[0], trans, atol=1e-5)


def _renamed(path, out, names: dict):
    text = path.read_text()
    for old, new in names.items():
        text = text.replace(f"JOINT {old}\n", f"JOINT {new}\n").replace(f"ROOT {old}\n", f"ROOT {new}\n")
    out.write_text(text)
    return out


BIPED = {"Hips": "Bip01 Pelvis", "LeftUpLeg": "Bip01 L Thigh", "LeftLeg": "Bip01 L Calf", "LeftFoot": "Bip01 L Foot",
         "LeftToe": "Bip01 L Toe0", "RightUpLeg": "Bip01 R Thigh", "RightLeg": "Bip01 R Calf",
         "RightFoot": "Bip01 R Foot", "RightToe": "Bip01 R Toe0", "Spine": "Bip01 Spine", "Spine1": "Bip01 Spine1",
         "Spine2": "Bip01 Spine2", "Neck": "Bip01 Neck", "Head": "Bip01 Head", "LeftShoulder": "Bip01 L Clavicle",
         "LeftArm": "Bip01 L UpperArm", "LeftForeArm": "Bip01 L Forearm", "LeftHand": "Bip01 L Hand",
         "RightShoulder": "Bip01 R Clavicle", "RightArm": "Bip01 R UpperArm", "RightForeArm": "Bip01 R Forearm",
         "RightHand": "Bip01 R Hand"}


def test_names_of_no_convention_map_by_fragments_and_sides(tmp_path, source):
    positions = write(tmp_path / "m.bvh", "mixamo", *source, fps=30.0)
    bvh = parse_bvh(_renamed(tmp_path / "m.bvh", tmp_path / "biped.bvh", BIPED))
    assert bvh.names[0] == "Bip01 Pelvis"  # names with spaces
    smap = match(bvh.names, bvh.parents)
    assert smap.convention == "names"
    got = {j: bvh.names[k] for j, k in smap.bones.items()}
    assert got[1] == "Bip01 L Thigh" and got[5] == "Bip01 R Calf" and got[18] == "Bip01 L Forearm"
    assert got[13] == "Bip01 L Clavicle" and got[21] == "Bip01 R Hand" and got[10] == "Bip01 L Toe0"
    m = load_motion(tmp_path / "biped.bvh")
    assert direction_errors("mixamo", positions, m.joints()).mean() <= 2.0


def test_a_map_file_names_what_no_rule_finds(tmp_path, source):
    positions = write(tmp_path / "m.bvh", "mixamo", *source, fps=30.0)
    odd = {n: f"bone{k:02d}" for k, n in enumerate(BIPED)}
    path = _renamed(tmp_path / "m.bvh", tmp_path / "odd.bvh", odd)
    with pytest.raises(MotionFormatError, match=r"odd.bvh: no bone found for SMPL's left_hip, right_hip.*--map"):
        load_motion(path)
    smpl_names = {"Hips": "pelvis", "LeftUpLeg": "left_hip", "RightUpLeg": "right_hip", "LeftLeg": "left_knee",
                  "RightLeg": "right_knee", "LeftFoot": "left_ankle", "RightFoot": "right_ankle",
                  "LeftArm": "left_shoulder", "RightArm": "right_shoulder", "LeftForeArm": "left_elbow",
                  "RightForeArm": "right_elbow", "LeftHand": "left_wrist", "RightHand": "right_wrist",
                  "Neck": "neck", "Head": "head"}
    (tmp_path / "map.json").write_text(json.dumps({smpl_names[k]: odd[k] for k in smpl_names}))
    m = load_motion(path, bone_map=tmp_path / "map.json")
    err = direction_errors("mixamo", positions, m.joints())
    assert err.mean() <= 2.0 and np.percentile(err, 99) <= 8.0
    (tmp_path / "bad.json").write_text(json.dumps({"left_thumb": "bone01"}))
    with pytest.raises(MotionFormatError, match=r"--map .*'left_thumb' is not an SMPL joint name"):
        load_motion(path, bone_map=tmp_path / "bad.json")


def test_any_channel_order_and_end_sites_parse(tmp_path, source):
    """The CMU-like file has ZXY rotations and position channels on every joint, the Rigify one
    XYZ and Z up; a rotation channel order must be honoured exactly, so a file whose order is
    rewritten (channels and values permuted together) reads the same."""
    positions = write(tmp_path / "c.bvh", "cmu", *source, fps=30.0)
    bvh = parse_bvh(tmp_path / "c.bvh")
    assert all(c[3:] == ["Zrotation", "Xrotation", "Yrotation"] for c in bvh.channels)
    assert set(bvh.ends) == {bvh.names.index(n) for n in ("LeftToeBase", "RightToeBase", "Head", "LeftFingerBase",
                                                           "RightFingerBase")}
    np.testing.assert_allclose(bvh.world()[1] / 1.0, positions, atol=1e-5)


def test_malformed_bvh_is_refused_with_its_reason(tmp_path, source):
    write(tmp_path / "m.bvh", "mixamo", *source, fps=30.0)
    text = (tmp_path / "m.bvh").read_text()
    (tmp_path / "chan.bvh").write_text(text.replace("Zrotation Yrotation Xrotation", "Zrotation Yrotation Wrotation", 1))
    with pytest.raises(MotionFormatError, match=r"chan.bvh: joint 'Hips': unknown channel 'Wrotation'"):
        parse_bvh(tmp_path / "chan.bvh")
    (tmp_path / "short.bvh").write_text(text[: len(text) - 200])
    with pytest.raises(MotionFormatError, match=r"short.bvh: MOTION: expected 90 frames of 69 values"):
        parse_bvh(tmp_path / "short.bvh")


@pytest.mark.parametrize("kind", ["mixamo", "cmu", "rigify"])
def test_the_head_and_hands_turn_as_the_file_turns_them(tmp_path, source, kind):
    """Joint positions cannot show a head's turn or a hand's roll: those come from the file's
    bones, turned from the file's rest pose into SMPL's (an A-pose, a Z-up file)."""
    from bridge.rotations import axis_angle_to_matrix
    from bridge.skeleton import NEUTRAL_REST_JOINTS, forward_kinematics

    poses, trans = source
    poses = poses.copy()
    t = np.linspace(0, 1, len(poses))
    poses[:, 15] = np.stack([0.3 * np.sin(4 * t), 0.8 * np.sin(3 * t), 0.2 * t], -1)  # nods and turns
    write(tmp_path / "m.bvh", kind, poses, trans, fps=30.0)
    m = load_motion(tmp_path / "m.bvh")
    G_file = forward_kinematics(axis_angle_to_matrix(poses), NEUTRAL_REST_JOINTS)[0]
    G_read = forward_kinematics(axis_angle_to_matrix(m.poses), m.skeleton)[0]
    for j in (15, 20, 21):
        rel = np.swapaxes(G_file[:, j], -1, -2) @ G_read[:, j]
        angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
        assert angle.max() < 1.0, (j, angle.max())
