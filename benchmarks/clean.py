"""clean's targets: MDM's results in ../shared (when present) and real mocap given as arguments.

    python benchmarks/clean.py [REAL_MOCAP ...] [--sheet BEFORE_AFTER.png]

Prints one JSON object per line: per MDM motion, the set's summary, one per real mocap file,
and the whole command's time on the 30 MDM samples. Measures (bridge.editing.quality): skating
ratio, weighted sliding, and on the default body's mesh the lowest vertex below the floor and
the floating of the lowest vertex over the frames a foot is held; the drift of each held joint
from its run's mean across the floor; the joints away from the legs moved (beside the floor's
shift, which moves everything alike and is reported apart).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from avatar.body import BodyModel
from avatar.body.motion import body_trans, clean_on_body, lowest_points, sole_heights
from bridge.editing.clean import _runs
from bridge.editing.quality import FEET, quality
from bridge.formats import load_motion, mdm_layout

MDM = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "mdm_humanml3d_results.npy"
AWAY = [0, 3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]  # not hips, knees, ankles, feet


def measure(m, body):
    sole, lowest = sole_heights(body), lowest_points(body)
    m = replace(m, trans=body_trans(m, body), rest_joints=body.arrays["rest_joints"])
    t = time.perf_counter()
    c, report = clean_on_body(m, body, contacts=m.contacts)
    seconds = time.perf_counter() - t
    before, after = quality(m, None, sole), quality(c, 0.0, sole)
    J0, J1 = m.joints() - [0, report.floor, 0], c.joints()
    drift = [np.linalg.norm(J1[a:b, j][:, [0, 2]] - J1[a:b, j][:, [0, 2]].mean(0), axis=-1).mean()
             for k, j in enumerate(FEET) for a, b in _runs(report.held[:, k])]
    low = lowest(c)
    held = report.held.any(1)
    return c, {
        "skating": [before["skating_ratio"], after["skating_ratio"]],
        "sliding_mm": [before["sliding_mm"], after["sliding_mm"]],
        "drift_mm": round(1000 * float(np.mean(drift)), 2) if drift else None,
        "below_floor_mm": round(-1000 * min(float(low.min()), 0.0), 3),
        "floating_held_mm": round(1000 * float(low[held].mean()), 2) if held.any() else None,
        "moved_away_mm": round(1000 * float(np.linalg.norm(J1[:, AWAY] - J0[:, AWAY], axis=-1).mean()), 2),
        "moved_all_mm": round(1000 * float(np.linalg.norm(J1 - J0, axis=-1).mean()), 2),
        "floor_shift_mm": round(1000 * report.floor, 1), "smoothed": report.smoothed,
        "seconds": round(seconds, 3), "report": report.describe()}


def sheet(m, c, body, out):
    """Before (top) and after (bottom): 6 frames of one motion on the checker floor, from the side."""
    from avatar.model.default import build_default_avatar
    from avatar.render.motion import render_motion

    avatar = build_default_avatar(num_gaussians=20000)
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for k, motion in enumerate((replace(m, trans=m.trans - [0, float(np.percentile(lowest_points(body)(m), 5)), 0]), c)):
            png = Path(tmp) / f"{k}.png"
            render_motion(motion, avatar, png, size=256, fps=motion.fps, camera="side", progress=False)
            import cv2

            rows.append(cv2.imread(str(png)))
        cv2.imwrite(str(out), np.concatenate(rows, 0))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("real", nargs="*", help="real mocap files (AIST++ .pkl, HumanML3D .npy, AMASS .npz, BVH)")
    p.add_argument("--sheet", help="write a before/after contact sheet of MDM sample 0 here (.png)")
    args = p.parse_args()
    logging.getLogger("motion2avatar").setLevel(logging.ERROR)
    body = BodyModel.default()
    if MDM.exists():
        samples, reps, _ = mdm_layout(MDM)
        rows = []
        for r in range(reps):
            for s in range(samples):
                m = load_motion(MDM, sample=s, repetition=r, rest_joints=body.arrays["rest_joints"])
                c, row = measure(m, body)
                if args.sheet and not rows:
                    sheet(replace(m, trans=body_trans(m, body), rest_joints=body.arrays["rest_joints"]), c, body,
                          args.sheet)
                rows.append(row)
                print(json.dumps({"mdm": f"sample {s}, repetition {r}", **row}))
        sk, sl = np.array([r["skating"] for r in rows]), np.array([r["sliding_mm"] for r in rows])
        print(json.dumps({
            "mdm_set": len(rows),
            "skating_mean": [round(float(x), 4) for x in sk.mean(0)],
            "skating_raised_on": int((sk[:, 1] > sk[:, 0] + 1e-9).sum()),
            "sliding_mm_mean": [round(float(x), 3) for x in sl.mean(0)],
            "sliding_reduction": round(float(1 - sl[:, 1].mean() / sl[:, 0].mean()), 3),
            "drift_mm_mean": round(float(np.mean([r["drift_mm"] for r in rows if r["drift_mm"] is not None])), 2),
            "below_floor_mm_max": max(r["below_floor_mm"] for r in rows),
            "floating_held_mm_mean": round(float(np.mean([r["floating_held_mm"] for r in rows
                                                           if r["floating_held_mm"] is not None])), 2),
            "moved_away_mm_mean": round(float(np.mean([r["moved_away_mm"] for r in rows])), 2),
            "smoothed": sum(r["smoothed"] for r in rows)}))
        with tempfile.TemporaryDirectory() as tmp:
            times = []
            for _ in range(3):
                t = time.perf_counter()
                subprocess.run([sys.executable, "-m", "avatar.cli", "clean", str(MDM), str(Path(tmp) / f"{_}.glb"),
                                "--all"], check=True, capture_output=True)
                times.append(time.perf_counter() - t)
        print(json.dumps({"command": "clean results.npy OUT.glb --all (30 samples)",
                          "seconds": [round(x, 2) for x in times]}))
    for path in args.real:
        _, row = measure(load_motion(path), body)
        print(json.dumps({"real": Path(path).name, **row}))


if __name__ == "__main__":
    main()
