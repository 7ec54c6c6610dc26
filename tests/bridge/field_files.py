"""One file of every layout that public text-to-motion repositories commit, each written as its
writer writes it, from one SMPL motion (shared by the bridge tests and the CLI corpus test).

| name | what writes it |
| --- | --- |
| ``smpl2bvh.bvh`` | smpl2bvh (GMD, OmniControl and PriorMDM users convert with it): 22 joints, SMPL's names |
| ``momask.bvh`` | MoMask's ``joints2bvh`` (its ``template.bvh``: Mixamo names, here in cm and an A-pose) |
| ``cmu.bvh``, ``rigify.bvh`` | CMU mocap conversions; Blender's BVH exporter on a Rigify metarig |
| ``fit75.npy``, ``fit72.npy``, ``fit85.npy`` | SMPL fits saved as columns: poses, + translation, + betas |
| ``t2mgpt.npy`` | T2M-GPT's demo: joints with a batch axis, (1, T, 22, 3) |
| ``flat66.npy`` | joints flattened to (T, 66) |
| ``mdm263.npy`` | MDM's sampling output before ``recover_from_ric``: ``motion`` (N, 263, 1, T), z-normalised |
| ``wrapped_*.npy`` / ``.pkl`` | dicts wrapping an array under ``joints``, ``poses``, ``smpl_poses``, ``feats`` |
| ``dance.csv`` | a dance as CSV: a time column at 30 fps, then 24 joints x xyz, Z up |
| ``joints.txt`` | whitespace text of 22 joints x xyz, no header |
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from bridge.skeleton import NEUTRAL_REST_JOINTS, pose_joints

import foreign_bvh
from motion_fixtures import random_motion_joints
from test_humanml3d import encode

FPS = 30.0


def features(joints: np.ndarray) -> np.ndarray:
    """HumanML3D's 263-d features of joints (T, 22, 3) (test_humanml3d's encoder of its
    ``process_file``), facing from the hips and shoulders as HumanML3D takes it."""
    across = (joints[:, 2] - joints[:, 1]) + (joints[:, 17] - joints[:, 16])
    forward = np.cross([0.0, 1.0, 0.0], across)
    return encode(joints, -np.arctan2(forward[:, 0], forward[:, 2]))


def source_motion(T=40, seed=7):
    """poses (T, 24, 3), trans (T, 3) and joints (T, 24, 3) of a smooth random SMPL motion, the
    floor under its lowest joint."""
    poses, trans, joints = random_motion_joints(T=T, seed=seed, scale=0.3)
    lift = -joints[..., 1].min()
    trans = trans + [0, lift, 0]
    return poses, trans, pose_joints(poses, NEUTRAL_REST_JOINTS, trans)


def write_all(root: Path) -> dict:
    """{name: path} of every layout in the module docstring, plus Mean.npy and Std.npy: the
    statistics the z-normalised features were normalised with."""
    root = Path(root)
    rng = np.random.default_rng(0)
    poses, trans, joints = source_motion()
    T = len(poses)
    files = {}
    for name, kind in (("smpl2bvh.bvh", "smpl"), ("momask.bvh", "mixamo"), ("cmu.bvh", "cmu"),
                       ("rigify.bvh", "rigify")):
        foreign_bvh.write(root / name, kind, poses, trans, FPS)
        files[name] = root / name
    flat = poses.reshape(T, 72)
    for name, arr in (("fit72.npy", flat), ("fit75.npy", np.concatenate([flat, trans], 1)),
                      ("fit85.npy", np.concatenate([flat, trans, np.tile(rng.normal(0, 1, 10), (T, 1))], 1)),
                      ("t2mgpt.npy", joints[None, :, :22].astype(np.float32)),
                      ("flat66.npy", joints[:, :22].reshape(T, 66))):
        np.save(root / name, arr)
        files[name] = root / name
    # MDM's feature output, z-normalised with statistics of a small set of motions
    feats = [features(source_motion(seed=s)[2][:, :22]) for s in range(8)]
    stack = np.concatenate(feats)
    mean, std = stack.mean(0), stack.std(0) + 1e-3
    np.save(root / "Mean.npy", mean)
    np.save(root / "Std.npy", std)
    normed = np.stack([(f - mean) / std for f in feats[:3]]).astype(np.float32)  # (3, T-1, 263)
    np.save(root / "mdm263.npy", {"motion": normed.transpose(0, 2, 1)[:, :, None, :], "text": ["a", "b", "c"],
                                  "lengths": np.array([T - 1] * 3), "num_samples": 3, "num_repetitions": 1},
            allow_pickle=True)
    files["mdm263.npy"] = root / "mdm263.npy"
    np.save(root / "wrapped_joints.npy", {"joints": joints[:, :22], "text": "a wave"}, allow_pickle=True)
    np.save(root / "wrapped_poses.npy", {"poses": np.concatenate([flat, trans], 1)}, allow_pickle=True)
    np.save(root / "wrapped_feats.npy", {"feats": feats[0], "fps": 20}, allow_pickle=True)
    with open(root / "wrapped_smpl.pkl", "wb") as f:
        pickle.dump({"smpl_poses": flat[None]}, f)
    files.update({n: root / n for n in ("wrapped_joints.npy", "wrapped_poses.npy", "wrapped_feats.npy",
                                         "wrapped_smpl.pkl")})
    zup = joints @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T  # Y up -> Z up
    with open(root / "dance.csv", "w") as f:
        f.write("time," + ",".join(f"j{j}_{a}" for j in range(24) for a in "xyz") + "\n")
        for t in range(T):
            f.write(f"{t / FPS:.6f}," + ",".join(f"{v:.6f}" for v in zup[t].reshape(-1)) + "\n")
    np.savetxt(root / "joints.txt", joints[:, :22].reshape(T, 66), fmt="%.6f")
    files.update({"dance.csv": root / "dance.csv", "joints.txt": root / "joints.txt"})
    return files
