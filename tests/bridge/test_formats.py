"""Readers on files built exactly as each tool writes them; writers round-trip; bad input."""

import os
import pickle

import numpy as np
import pytest
import torch

import bridge.motion
from bridge import formats
from bridge.formats import load_motion
from bridge.motion import Motion, MotionFormatError
from bridge.rotations import axis_angle_to_rot6d
from bridge.safe_pickle import UnsafePickleError
from bridge.skeleton import NEUTRAL_REST_JOINTS

from motion_fixtures import random_motion_joints


@pytest.fixture
def motion():
    poses, trans, _ = random_motion_joints(T=25, seed=1)
    return Motion(poses=poses, trans=trans, fps=30.0)


def mdm_results(path, joints, torch_tensor=False, other=None):
    """results.npy as MDM's sample/generate.py saves it: np.save of a dict (pickled)."""
    N = 6  # 3 samples x 2 repetitions
    motion = np.zeros((N, 22, 3, 40), np.float32)
    for k in range(N):
        motion[k, :, :, : len(joints)] = (joints[:, :22] + 0.1 * k).transpose(1, 2, 0)
    d = {"motion": torch.from_numpy(motion) if torch_tensor else motion, "text": [f"prompt {k % 3}" for k in range(N)],
         "lengths": np.array([len(joints)] * N), "num_samples": 3, "num_repetitions": 2}
    if other is not None:
        d["other_motion"] = other
    np.save(path, d)


def test_mdm_results_index_and_trim(tmp_path):
    _, _, joints = random_motion_joints(T=30, seed=2)
    p = tmp_path / "results.npy"
    mdm_results(p, joints)
    m = load_motion(p, sample=2, repetition=1)  # index 1*3 + 2 = 5
    assert m.num_frames == 30 and m.fps == 20 and m.text == "prompt 2" and m.source_format == "mdm_results"
    np.testing.assert_allclose(m.joints()[:, :22], joints[:, :22] + 0.5, atol=2e-6)
    with pytest.raises(MotionFormatError, match="sample 3 out of range"):
        load_motion(p, sample=3)
    mdm_results(p, joints, torch_tensor=True)  # motion saved as a torch tensor inside the pickle
    assert load_motion(p).num_frames == 30


def test_priormdm_other_motion(tmp_path):
    _, _, joints = random_motion_joints(T=20, seed=3)
    other = np.zeros((6, 22, 3, 40), np.float32)
    other[:, :, :, :20] = (joints[:, :22] - 1).transpose(1, 2, 0)
    p = tmp_path / "results.npy"
    mdm_results(p, joints, other=other)
    m = load_motion(p, person=1)
    np.testing.assert_allclose(m.joints()[:, 0], joints[:, 0] - 1, atol=2e-6)


def test_mdm_smpl_params_and_rot6d(tmp_path, motion):
    d6 = axis_angle_to_rot6d(motion.poses).transpose(1, 2, 0)  # [24, 6, T]
    full = np.concatenate([d6, np.zeros((1, 6, motion.num_frames))], 0)
    full[24, :3] = motion.trans.T
    p = tmp_path / "sample00_rep00_smpl_params.npy"
    np.save(p, {"motion": full, "thetas": d6, "root_translation": motion.trans.T, "faces": np.zeros((3, 3), int),
                "vertices": torch.zeros(2, 3, 3), "text": "a prompt", "length": motion.num_frames})
    m = load_motion(p)
    assert m.source_format == "mdm_smpl" and m.text == "a prompt"
    np.testing.assert_allclose(m.joints(), motion.joints(), atol=1e-9)
    p2 = tmp_path / "raw.npy"
    np.save(p2, np.stack([full, full]))  # [B, 25, 6, T]
    np.testing.assert_allclose(load_motion(p2, sample=1).joints(), motion.joints(), atol=1e-9)


def test_joint_arrays(tmp_path):
    _, _, joints = random_motion_joints(T=20, seed=4)
    p = tmp_path / "new_joints.npy"
    np.save(p, joints[:, :22].astype(np.float32))
    m = load_motion(p, input_fps=25)
    assert m.source_format == "joints" and m.fps == 25
    assert np.abs(m.joints()[:, :22] - joints[:, :22]).max() < 1e-5


def smpl_to_kit_mm(joints):
    """KIT-ML's 21 joints (T, 21, 3) in millimetres from SMPL joints (T, 24, 3) in metres:
    the inverse of bridge.humanml3d's map, toe tips 5 cm ahead of the ball of each foot."""
    smpl_of_kit = [0, 3, 9, 12, 15, 17, 19, 21, 16, 18, 20, 2, 5, 8, 11, 11, 1, 4, 7, 10, 10]
    K = joints[:, smpl_of_kit].copy()
    for toe, ball, ankle in ((15, 11, 8), (20, 10, 7)):
        ahead = joints[:, ball] - joints[:, ankle]
        K[:, toe] += 0.05 * ahead / np.linalg.norm(ahead, axis=-1, keepdims=True)
    return 1000.0 * K


def test_kit_ml_results_millimetres_and_sides(tmp_path):
    _, _, joints = random_motion_joints(T=30, seed=6)
    kit = smpl_to_kit_mm(joints)
    N = 2
    motion = np.zeros((N, 21, 3, 40), np.float32)
    motion[:, :, :, :30] = kit.transpose(1, 2, 0)
    p = tmp_path / "results.npy"
    np.save(p, {"motion": motion, "text": ["a", "b"], "lengths": np.array([30, 30]), "num_samples": 2,
                "num_repetitions": 1})
    assert formats.describe(p)["fps"] == 12.5
    m = load_motion(p, sample=1)
    assert m.fps == 12.5 and m.num_frames == 30
    # The joints KIT observes come back in metres on the same sides: SMPL's left hip, knee,
    # ankle, shoulder, elbow and wrist on KIT's 16, 17, 18, 8, 9, 10.
    Q = m.joints()
    observed = [0, 1, 2, 4, 5, 7, 8, 10, 11, 12, 15, 16, 17, 18, 19, 20, 21]
    err = np.linalg.norm(Q[:, observed] - joints[:, observed], axis=-1)
    assert err[:, :9].max() < 1e-6  # pelvis and legs: exact (a rigid pelvis triangle)
    assert err.mean() < 0.01 and err.max() < 0.05  # upper body: collars are not observed
    # KIT's own joint arrays (HumanML3D new_joints for KIT) read the same way
    np.save(tmp_path / "kit_joints.npy", kit.astype(np.float32))
    m2 = load_motion(tmp_path / "kit_joints.npy")
    assert m2.fps == 12.5
    np.testing.assert_allclose(m2.joints()[:, observed], Q[:, observed], atol=1e-4)


def test_kit_ml_t_pose_faces_forward():
    from bridge.humanml3d import kit_to_smpl_joints
    from bridge.ik import joints_to_smpl

    kit = smpl_to_kit_mm(NEUTRAL_REST_JOINTS[None])
    m = joints_to_smpl(kit_to_smpl_joints(kit), fps=12.5)
    # a side swap would turn the pelvis half a turn or mirror the legs
    assert np.degrees(np.linalg.norm(m.poses[0, 0])) < 5
    assert np.degrees(np.linalg.norm(m.poses[0, [1, 2, 4, 5, 16, 17, 18, 19]], axis=-1)).max() < 5


def test_humanml3d_feature_file(tmp_path):
    from test_humanml3d import encode, make_motion

    joints, yaw = make_motion(T=30, seed=3)
    feats = encode(joints, yaw)
    mean, std = feats.mean(0), feats.std(0) + 1e-3
    np.save(tmp_path / "mean.npy", mean)
    np.save(tmp_path / "std.npy", std)
    np.save(tmp_path / "sample.npy", ((feats - mean) / std).astype(np.float32))  # a model's normalised output
    m = load_motion(tmp_path / "sample.npy", mean=tmp_path / "mean.npy", std=tmp_path / "std.npy")
    assert m.source_format == "humanml3d" and m.num_frames == 29 and m.fps == 20
    # IK puts the pelvis exactly on the decoded root track
    np.testing.assert_allclose(m.joints()[:, 0], joints[:-1, 0], atol=1e-5)


def test_unknown_option_is_an_error(tmp_path, motion):
    motion.save(tmp_path / "m.npz")
    with pytest.raises(MotionFormatError, match="refine does not apply to format amass"):
        load_motion(tmp_path / "m.npz", refine=True)


def test_amass_reader_changes_frame_about_pelvis(tmp_path, motion):
    p = tmp_path / "amass.npz"
    motion.save(p)
    with np.load(p) as z:
        assert z["poses"].shape == (25, 156) and float(z["mocap_framerate"]) == 30
        # Z up on disk: SMPL puts the pelvis at J0 + trans (J0 in the model's own frame), and
        # its height is the Z coordinate there
        np.testing.assert_allclose((z["trans"] + NEUTRAL_REST_JOINTS[0])[:, 2], motion.joints()[:, 0, 1], atol=1e-12)
    back = load_motion(p)
    np.testing.assert_allclose(back.joints(), motion.joints(), atol=1e-12)
    for cols in (72, 66):  # other AMASS layouts
        np.savez(tmp_path / f"a{cols}.npz", poses=np.zeros((4, cols)), trans=np.zeros((4, 3)), mocap_frame_rate=60)
        assert load_motion(tmp_path / f"a{cols}.npz").fps == 60


def test_aistpp_and_bvh_round_trip(tmp_path, motion):
    motion.save(tmp_path / "m.pkl")
    with open(tmp_path / "m.pkl", "rb") as f:
        d = pickle.load(f)
    np.testing.assert_allclose(d["smpl_trans"] / d["smpl_scaling"][0], motion.trans)
    back = load_motion(tmp_path / "m.pkl", input_fps=30)
    np.testing.assert_allclose(back.joints(), motion.joints(), atol=1e-12)
    motion.save(tmp_path / "m.bvh")
    back = load_motion(tmp_path / "m.bvh")
    assert back.fps == 30
    np.testing.assert_allclose(back.joints(), motion.joints(), atol=1e-5)  # 6 decimals on disk


def test_bvh_euler_is_robust_at_gimbal_lock():
    from bridge.bvh import euler_zyx_to_matrix, matrix_to_euler_zyx

    e = np.array([[0.3, np.pi / 2, -0.2], [1.0, -np.pi / 2, 0.4], [0.1, 0.2, 0.3]])
    R = euler_zyx_to_matrix(e)
    np.testing.assert_allclose(euler_zyx_to_matrix(matrix_to_euler_zyx(R)), R, atol=1e-12)


def test_resample_keeps_duration_and_endpoints(motion):
    r = motion.resample(60)
    assert r.num_frames == 49 and r.fps == 60
    np.testing.assert_allclose(r.poses[::2], motion.poses, atol=1e-12)
    np.testing.assert_allclose(r.trans[1], (motion.trans[0] + motion.trans[1]) / 2)


def test_bad_files(tmp_path):
    with pytest.raises(MotionFormatError, match="no such file"):
        load_motion(tmp_path / "missing.npy")
    np.save(tmp_path / "odd.npy", np.zeros((5, 7)))
    with pytest.raises(MotionFormatError, match=r"odd.npy: an array of shape \(5, 7\)"):
        load_motion(tmp_path / "odd.npy")
    np.save(tmp_path / "r.npy", {"motion": np.zeros((2, 22, 5))})  # a wrapped array of no known layout
    with pytest.raises(MotionFormatError, match=r"r.npy: an array of shape \(2, 22, 5\)"):
        load_motion(tmp_path / "r.npy")
    np.save(tmp_path / "k.npy", {"scores": np.zeros((2, 22, 3))})
    with pytest.raises(MotionFormatError, match=r"k.npy: a dict with keys \['scores'\] is no known motion format"):
        load_motion(tmp_path / "k.npy")
    np.savez(tmp_path / "a.npz", poses=np.full((3, 72), np.nan))
    with pytest.raises(MotionFormatError, match="a.npz: poses: expected finite"):
        load_motion(tmp_path / "a.npz")


def test_pickle_that_runs_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    with open(tmp_path / "evil.pkl", "wb") as f:
        pickle.dump({"smpl_poses": Evil()}, f)
    np.save(tmp_path / "evil.npy", {"motion": Evil()}, allow_pickle=True)
    for name in ("evil.pkl", "evil.npy"):
        with pytest.raises(UnsafePickleError, match="refusing to load global"):
            load_motion(tmp_path / name)
    assert not (tmp_path / "pwned").exists()


def test_failed_write_leaves_nothing(tmp_path, motion, monkeypatch):
    def boom(m, path):
        path.write_text("partial")
        raise RuntimeError("disk full")

    monkeypatch.setitem(bridge.motion._WRITERS, "bvh", boom)
    with pytest.raises(RuntimeError):
        motion.save(tmp_path / "x.bvh")
    assert os.listdir(tmp_path) == []


def test_outputs_get_the_usual_permissions(tmp_path, motion):
    # written under a private temporary name, published with the umask's permissions
    mask = os.umask(0o022)
    try:
        motion.save(tmp_path / "x.bvh")
    finally:
        os.umask(mask)
    assert (tmp_path / "x.bvh").stat().st_mode & 0o777 == 0o644


def test_real_mdm_file(shared_fixture):
    m = load_motion(shared_fixture, sample=0, repetition=2)
    assert m.text == "A person throws a ball" and m.fps == 20 and 0 < m.num_frames <= 196


def test_mdm_results_layout_errors_and_text(tmp_path):
    import numpy as np

    from bridge.formats import describe, load_motion
    from bridge.motion import MotionFormatError
    from bridge.skeleton import NEUTRAL_REST_JOINTS

    joints = np.repeat((NEUTRAL_REST_JOINTS[:22, :, None] + np.zeros((1, 1, 5)))[None], 4, 0).astype(np.float32)
    base = {"motion": joints, "lengths": np.array([5, 5, 4, 3]), "num_samples": 2, "num_repetitions": 2}
    path = tmp_path / "results.npy"
    np.save(path, dict(base, text="a person waves"))
    assert load_motion(path, sample=1, repetition=1).text == "a person waves"  # one string: not split
    assert describe(path)["prompts"] == ["a person waves"] * 2
    for change, message in (({"num_samples": -3}, "num_samples: expected 1..4"),
                            ({"num_samples": 3}, "is more than the 4 motions"),
                            ({"lengths": np.array([5, 5])}, r"lengths: expected shape \(4\)"),
                            ({"text": 7}, "text: expected a list of prompts")):
        np.save(path, dict(base, **change))
        with pytest.raises(MotionFormatError, match=message):
            load_motion(path)


def test_zip_bombs_and_lying_headers_are_refused_quickly(tmp_path, monkeypatch):
    import time
    import zipfile

    import numpy as np

    import bridge.safe_pickle
    from bridge.errors import UnreadableFileError
    from bridge.formats import describe

    # an .npz whose member inflates to 256 MiB of zeros from a quarter of a MiB (the limit is
    # lowered to 64 MiB here so the test writes little; the real one is 1 GiB)
    monkeypatch.setattr(bridge.safe_pickle, "NPZ_LIMIT", 1 << 26)
    bomb = tmp_path / "bomb.npz"
    header = np.lib.format
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        with z.open("poses.npy", "w", force_zip64=True) as f:
            header.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (2 ** 25,)})
            chunk = bytes(1 << 24)
            for _ in range(2 ** 28 // len(chunk)):
                f.write(chunk)
    assert bomb.stat().st_size < 5e5
    t = time.perf_counter()
    with pytest.raises(UnreadableFileError, match="would inflate"):
        describe(bomb)
    assert time.perf_counter() - t < 1.0
    # an .npy whose header claims 10⁹ frames
    liar = tmp_path / "liar.npy"
    with open(liar, "wb") as f:
        header.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": (10 ** 9, 22, 3)})
        f.write(bytes(1000))
    with pytest.raises(UnreadableFileError, match="the header claims"):
        describe(liar)
    # truncated .npz, and random bytes named .npy
    good = tmp_path / "good.npz"
    np.savez(good, poses=np.zeros((10, 72)), trans=np.zeros((10, 3)))
    (tmp_path / "cut.npz").write_bytes(good.read_bytes()[:300])
    with pytest.raises(UnreadableFileError, match="not a readable .npz"):
        describe(tmp_path / "cut.npz")
    (tmp_path / "noise.npy").write_bytes(np.random.default_rng(0).bytes(500))
    with pytest.raises(UnreadableFileError, match="not a .npy array"):
        describe(tmp_path / "noise.npy")


def test_dance_layouts_are_told_apart_and_timed(tmp_path, motion):
    """EDGE (Z up, 30 fps, full_pose beside the SMPL parameters), Bailando (joint positions
    at 60 fps, np.save of a dict) and FineDance (52 SMPL-H joints at 30 fps, 6D or
    axis-angle) each read as their own layout, not as AIST++ at 60 fps."""
    T = motion.num_frames
    from bridge.motion import Z_UP_TO_Y_UP

    zup = formats.change_frame(motion, Z_UP_TO_Y_UP.T)
    with open(tmp_path / "edge.pkl", "wb") as f:
        pickle.dump({"smpl_poses": zup.poses.reshape(T, 72).astype(np.float32),
                     "smpl_trans": zup.trans.astype(np.float32), "full_pose": zup.joints().astype(np.float32)}, f)
    edge = load_motion(tmp_path / "edge.pkl")
    assert edge.source_format == "edge" and edge.fps == 30
    np.testing.assert_allclose(edge.joints(), motion.joints(), atol=1e-5)
    assert formats.describe(tmp_path / "edge.pkl")["layout"].startswith("EDGE")

    np.save(tmp_path / "dance.pkl.npy", {"pred_position": motion.joints().reshape(T, 72)}, allow_pickle=True)
    bailando = load_motion(tmp_path / "dance.pkl.npy")
    assert bailando.source_format == "bailando" and bailando.fps == 60
    assert np.abs(bailando.joints()[:, :22] - motion.joints()[:, :22]).max() < 0.02

    hands = np.zeros((T, 52, 3))
    hands[:, :22] = motion.poses[:, :22]
    hands[:, 22], hands[:, 37] = motion.poses[:, 22], motion.poses[:, 23]
    six = axis_angle_to_rot6d(hands).reshape(T, 312)
    np.save(tmp_path / "fine.npy", np.concatenate([motion.trans, six], 1))
    np.save(tmp_path / "fine_contacts.npy", np.concatenate([np.ones((T, 4)), motion.trans, six], 1))
    with open(tmp_path / "fine.pkl", "wb") as f:
        pickle.dump({"smpl_poses": hands.reshape(T, 156), "smpl_trans": motion.trans}, f)
    for name in ("fine.npy", "fine_contacts.npy", "fine.pkl"):
        fine = load_motion(tmp_path / name)
        assert fine.source_format == "finedance" and fine.fps == 30, name
        np.testing.assert_allclose(fine.joints(), motion.joints(), atol=1e-6)
    assert formats.describe(tmp_path / "fine.npy")["format"] == "finedance"
    with open(tmp_path / "aist.pkl", "wb") as f:  # plain AIST++ stays AIST++
        pickle.dump({"smpl_poses": motion.poses.reshape(T, 72), "smpl_trans": motion.trans,
                     "smpl_scaling": np.array([1.0])}, f)
    assert load_motion(tmp_path / "aist.pkl").fps == 60
