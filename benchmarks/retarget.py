"""A motion on a user's character: limb directions against the motion's, and the command's time.

- directions: a real mocap clip (given on the command line: any motion this tool reads, e.g.
  AIST++'s .pkl or HumanML3D's features) onto the tests' Mixamo-named character (A-pose, other
  proportions, rolled bones, a centimetre skeleton under a scaled node): the angle between each
  mapped limb bone (upper and lower arms and legs, pelvis to neck, neck to head, collar to
  shoulder) of the animated character, evaluated by glTF's rules, and the same bone of the
  motion, every frame: mean, 99th percentile, max (degrees);
- feet: on the same character and on one with other leg proportions (thighs 1.25x, shins
  0.85x), during the motion's foot contacts (bridge.editing.clean.detect_contacts on the
  motion, as the retargeting finds them): the drift of the character's ankle or ball of the
  foot from its run's mean across the floor, and its
  height above the character's floor against its height at rest (runs' middles, beyond the
  0.15 s eases), and the lowest point of that foot's mesh (the vertices its ankle and ball
  bones move most) above the floor over the same frames, in mm; the skinned mesh's lowest
  point below that floor over every frame;
- command_s: `motion2avatar convert walk.npz out.glb --character CHAR.glb`, a 10 s motion (300
  frames) onto that character with finger chains (52 bones), the whole command, best and
  median of 5.

Run: python benchmarks/retarget.py MOTION
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "avatar"))

from characters import evaluate, limb_errors, main_bones, mixamo_character, skinned_vertices  # noqa: E402


def feet(doc, binary, char, m):
    """Drift and height of the character's ankles and balls of the feet during the motion's contacts, and the mesh
    below the floor (module docstring), in mm."""
    from avatar.export.character import motion_contacts
    from bridge.editing.clean import _runs

    contacts = motion_contacts(m)
    floor = char.rest_points[:, 1].min()
    W = [evaluate(doc, binary, 0, t) for t in range(m.num_frames)]
    V = np.stack([skinned_vertices(doc, binary, w) for w in W])
    bone_of = main_bones(doc, binary)
    fade = round(0.15 * m.fps) + 1
    drift, height, sole = [], [], []
    for k, node in enumerate((8, 11, 9, 12)):  # ankles and balls of the feet: joint j is node j + 1
        A = np.array([w[node][:3, 3] for w in W])
        rest = char.world[node][1, 3] - floor
        foot = np.isin(bone_of, (8, 11) if k < 2 else (9, 12))
        for a, b in _runs(contacts[:, k]):
            flat = A[a:b][:, [0, 2]]
            drift.append(np.linalg.norm(flat - flat.mean(0), axis=-1).mean())
            if b - a > 2 * fade:
                height.extend(np.abs(A[a + fade:b - fade, 1] - floor - rest))
                sole.extend(V[a + fade:b - fade][:, foot, 1].min(1) - floor)
    below = max(0.0, floor - V[..., 1].min())
    return {"drift_mm_mean": round(1000 * float(np.mean(drift)), 2), "drift_mm_max": round(1000 * float(np.max(drift)), 2),
            "height_err_mm_mean": round(1000 * float(np.mean(height)), 2),
            "height_err_mm_p99": round(1000 * float(np.percentile(height, 99)), 2),
            "sole_above_floor_mm_mean": round(1000 * float(np.mean(sole)), 2),
            "sole_above_floor_mm_p99": round(1000 * float(np.percentile(sole, 99)), 2),
            "mesh_below_floor_mm": round(1000 * below, 2)}


def main():
    import logging

    from avatar.demo import procedural_walk
    from avatar.export.character import load_character, save_on_character
    from avatar.export.gltf import read_glb
    from bridge.formats import load_motion

    logging.getLogger("motion2avatar").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mixamo_character(tmp / "char.glb")
        m = load_motion(sys.argv[1])
        save_on_character([("clip", m)], load_character(tmp / "char.glb"), tmp / "out.glb")
        doc, binary = read_glb(tmp / "out.glb")
        err = limb_errors(doc, binary, m.joints())
        print(json.dumps({"bench": "retarget_directions", "motion": Path(sys.argv[1]).name, "frames": m.num_frames,
                          "mean_deg": round(float(np.mean(err)), 4), "p99_deg": round(float(np.percentile(err, 99)), 4),
                          "max_deg": round(float(np.max(err)), 4)}), flush=True)
        print(json.dumps({"bench": "retarget_feet", "character": "tests' Mixamo",
                          **feet(doc, binary, load_character(tmp / "char.glb"), m)}), flush=True)
        mixamo_character(tmp / "legs.glb", legs=(1.25, 0.85))
        save_on_character([("clip", m)], load_character(tmp / "legs.glb"), tmp / "legs_out.glb")
        doc, binary = read_glb(tmp / "legs_out.glb")
        err = limb_errors(doc, binary, m.joints())
        print(json.dumps({"bench": "retarget_feet", "character": "thighs 1.25x, shins 0.85x",
                          "directions_mean_deg": round(float(np.mean(err)), 4),
                          "directions_p99_deg": round(float(np.percentile(err, 99)), 4),
                          **feet(doc, binary, load_character(tmp / "legs.glb"), m)}), flush=True)
        mixamo_character(tmp / "c50.glb", fingers=5)
        procedural_walk(seconds=10.0, fps=30.0).save(tmp / "walk.npz")
        times = []
        for k in range(5):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "avatar.cli", "convert", str(tmp / "walk.npz"), str(tmp / f"o{k}.glb"),
                            "--character", str(tmp / "c50.glb")], check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
        print(json.dumps({"bench": "retarget_command", "bones": len(load_character(tmp / "c50.glb").joints),
                          "frames": 300, "command_s_best": round(min(times), 2),
                          "command_s_median": round(statistics.median(times), 2)}), flush=True)


if __name__ == "__main__":
    main()
