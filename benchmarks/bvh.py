"""BVH of other skeletons: joint directions after reading against the file's own, and read speed.

Real mocap is given on the command line (the project ships none): any motion this tool reads
(e.g. AIST++ `.pkl`, HumanML3D `new_joint_vecs` `.npy`), and BVH files of other skeletons.

- For every motion file and every skeleton of tests/bridge/foreign_bvh.py (smpl2bvh's, MoMask's
  Mixamo-named template in cm and an A-pose, CMU's with a 4-bone spine and ZXY channels,
  Rigify's Z up): the motion written as that BVH, read back; the angle between each limb bone
  (upper/lower arms and legs, pelvis-to-neck, neck-to-head) as the file has it and as the read
  SMPL motion has it, over every frame: mean, 99th percentile, max (degrees).
- For every BVH file given: read, and the same angles against its own forward kinematics.
- read_10k: seconds to read a 10,000-frame BVH (the first motion tiled), median of 3.

Run: python benchmarks/bvh.py MOTION [MOTION ...] [--bvh FILE ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "bridge"))

import foreign_bvh  # noqa: E402
from bridge.formats.bvh import parse_bvh  # noqa: E402
from bridge.formats import load_motion  # noqa: E402
from bridge.skeleton import NEUTRAL_REST_JOINTS  # noqa: E402
from bridge.skeleton_map import match  # noqa: E402

KINDS = ("smpl", "mixamo", "cmu", "rigify")
LIMBS = ((1, 4), (2, 5), (4, 7), (5, 8), (16, 18), (17, 19), (18, 20), (19, 21), (0, 12), (12, 15))


def stats(err: np.ndarray) -> dict:
    return {"mean_deg": round(float(err.mean()), 3), "p99_deg": round(float(np.percentile(err, 99)), 3),
            "max_deg": round(float(err.max()), 3), "frames": int(err.shape[0])}


def on_the_neutral_skeleton(path):
    """poses and trans of a motion as SMPL rotations (positions formats go through the IK)."""
    m = load_motion(path)
    return m.poses, m.trans + m.skeleton[0] - NEUTRAL_REST_JOINTS[0], m.fps


def own_bvh(path) -> dict:
    bvh = parse_bvh(path)
    smap = match(bvh.names, bvh.parents)
    _, P = bvh.world()
    m = load_motion(path)
    J = m.joints()
    b = smap.bones
    errs = []
    for a, c in LIMBS:
        if a in b and c in b:
            f = P[:, b[c]] - P[:, b[a]]
            s = J[:, c] - J[:, a]
            cos = (f * s).sum(-1) / (np.linalg.norm(f, axis=-1) * np.linalg.norm(s, axis=-1))
            errs.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return {"convention": smap.convention, **stats(np.stack(errs, 1))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("motions", nargs="+")
    ap.add_argument("--bvh", nargs="*", default=[])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.motions:
            poses, trans, fps = on_the_neutral_skeleton(path)
            for kind in KINDS:
                out = Path(tmp) / f"{kind}.bvh"
                positions = foreign_bvh.write(out, kind, poses, trans, fps)
                m = load_motion(out)
                err = foreign_bvh.direction_errors(kind, positions, m.joints())
                print(json.dumps({"bench": "bvh_directions", "motion": Path(path).name, "skeleton": kind, **stats(err)}))
        for path in args.bvh:
            print(json.dumps({"bench": "bvh_own_directions", "file": Path(path).name, **own_bvh(path)}))
        poses, trans, fps = on_the_neutral_skeleton(args.motions[0])
        reps = -(-10_000 // len(poses))
        step = trans[-1] - trans[0]
        long_trans = np.concatenate([trans + k * step for k in range(reps)])[:10_000]
        long_poses = np.concatenate([poses] * reps)[:10_000]
        for kind in ("mixamo", "cmu", "smpl"):
            out = Path(tmp) / f"long_{kind}.bvh"
            foreign_bvh.write(out, kind, long_poses, long_trans, fps)
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                load_motion(out)
                times.append(time.perf_counter() - t0)
            print(json.dumps({"bench": "read_10k", "skeleton": kind, "frames": 10_000,
                              "seconds_median": round(float(np.median(times)), 3),
                              "seconds_all": [round(t, 3) for t in times]}))


if __name__ == "__main__":
    import logging

    logging.getLogger("motion2avatar").setLevel(logging.ERROR)
    main()
