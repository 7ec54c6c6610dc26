"""Animated glTF export: speed, size, and Blender's importer against our LBS, one JSON line each.

- convert_s: `motion2avatar convert walk.npz walk.glb`, a 10 s motion (300 frames, rotations:
  no IK) on the default body, the whole command, best and median of 5;
- glb_bytes: that file's size;
- batch_30_s: `motion2avatar batch` of ../shared's 30 MDM motions to .glb (IK included);
- blender: vertices of Blender's import against our full-weight LBS (median, 99th percentile,
  metres) and the bone heads' largest error, at the first, middle and last frame (skipped
  without a Blender Python: $MOTION2AVATAR_BLENDER_PYTHON or bpy here);
- mesh_vs_glb_blender: a joint-position motion (../shared's MDM sample 0, through the IK):
  `mesh --frame k` against Blender's frame k of `convert OUT.glb`, vertices' median and 99th
  percentile distance (metres), at three frames.

Run: python benchmarks/export.py
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "fixtures" / "mdm_humanml3d_results.npy"


def run(argv) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "avatar.cli", *argv], check=True, capture_output=True)
    return time.perf_counter() - t


def main():
    from avatar.demo import procedural_walk

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        walk = procedural_walk(seconds=10.0, fps=30.0)
        walk.save(tmp / "walk.npz")
        times = []
        for k in range(5):
            times.append(run(["convert", str(tmp / "walk.npz"), str(tmp / f"w{k}.glb")]))
        print(json.dumps({"bench": "export", "convert_s_best": round(min(times), 2),
                          "convert_s_median": round(statistics.median(times), 2), "frames": walk.num_frames,
                          "glb_bytes": (tmp / "w0.glb").stat().st_size}), flush=True)
        if SHARED.exists():
            t = run(["batch", str(SHARED), "--out", str(tmp / "batch"), "--ext", ".glb"])
            print(json.dumps({"bench": "export", "batch_30_s": round(t, 1),
                              "files": len(list((tmp / "batch").glob("*.glb")))}), flush=True)
        exe = os.environ.get("MOTION2AVATAR_BLENDER_PYTHON")
        if exe or shutil.which("blender"):
            sys.path.insert(0, str(ROOT / "tests" / "avatar"))
            import torch

            from avatar.body import BodyModel
            from bridge.skeleton import JOINT_NAMES
            from test_gltf_blender import DUMP

            body = BodyModel.default()
            m = procedural_walk(seconds=2.0, fps=30.0)
            m.poses = m.poses + np.random.default_rng(1).normal(0, 0.35, m.poses.shape)
            from avatar.export.gltf import save_animation

            for ext in (".glb", ".fbx"):
                path = save_animation([("walk", m)], body, tmp / f"b{ext}")
                keys = [0, m.num_frames // 2, m.num_frames - 1]
                subprocess.run([exe, "-c", DUMP, str(path), str(tmp / "d.npz"), repr(m.fps), json.dumps(keys),
                                json.dumps(JOINT_NAMES)], check=True, capture_output=True)
                got = np.load(tmp / "d.npz")
                with torch.no_grad():
                    ref = body.forward(torch.as_tensor(m.poses[keys]), torch.as_tensor(m.trans[keys]))
                d = np.linalg.norm(got["verts"] - ref.vertices.numpy(), axis=-1)
                print(json.dumps({"bench": "export_blender", "format": ext,
                                  "vertex_median_m": float(np.median(d)), "vertex_p99_m": float(np.percentile(d, 99)),
                                  "bone_head_max_m": float(np.abs(got["heads"] - ref.joints.numpy()).max()),
                                  "frames": int(got["frames"])}), flush=True)
            if SHARED.exists():
                import trimesh

                run(["convert", str(SHARED), str(tmp / "mdm.glb")])
                n = int(np.asarray(__import__("bridge.safe_pickle", fromlist=["x"]).load_npy(SHARED)["lengths"])[0])
                keys = [0, n // 2, n - 1]
                subprocess.run([exe, "-c", DUMP, str(tmp / "mdm.glb"), str(tmp / "m.npz"), "20.0", json.dumps(keys),
                                json.dumps(JOINT_NAMES)], check=True, capture_output=True)
                got = np.load(tmp / "m.npz")
                for i, k in enumerate(keys):
                    run(["mesh", str(SHARED), "--out", str(tmp / f"{k}.ply"), "--frame", str(k)])
                    d = np.linalg.norm(got["verts"][i] - trimesh.load(tmp / f"{k}.ply", process=False).vertices, axis=1)
                    print(json.dumps({"bench": "mesh_vs_glb_blender", "frame": k, "vertex_median_m": float(np.median(d)),
                                      "vertex_p99_m": float(np.percentile(d, 99))}), flush=True)


if __name__ == "__main__":
    main()
