"""A motion on a user's character: limb directions against the motion's, and the command's time.

- directions: a real mocap clip (given on the command line: any motion this tool reads, e.g.
  AIST++'s .pkl or HumanML3D's features) onto the tests' Mixamo-named character (A-pose, other
  proportions, rolled bones, a centimetre skeleton under a scaled node): the angle between each
  mapped limb bone (upper and lower arms and legs, pelvis to neck, neck to head, collar to
  shoulder) of the animated character, evaluated by glTF's rules, and the same bone of the
  motion, every frame: mean, 99th percentile, max (degrees);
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

from characters import limb_errors, mixamo_character  # noqa: E402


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
