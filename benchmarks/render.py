"""End-to-end rendering speed on the default avatar, and the demo's wall time.

Prints JSON lines:
- render: a 300-frame procedural walk (10 s at 30 fps) at 512² with the default avatar
  (40,000 Gaussians), front camera, written to .webm: frames per second end to end (avatar
  build, camera path and writer included) and the split between posing, rasterizing and
  encoding;
- demo: wall time of `motion2avatar demo` in a fresh process with an empty warp kernel cache
  (so first-run kernel compilation is included).

Run: python benchmarks/render.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time


def main():
    from avatar.default_avatar import build_default_avatar
    from avatar.demo import procedural_walk
    from avatar.render import render_motion

    motion = procedural_walk(seconds=10.0, fps=30.0)
    with tempfile.TemporaryDirectory() as tmp:
        render_motion(procedural_walk(seconds=0.2), build_default_avatar(), os.path.join(tmp, "w.webm"),
                      size=64, progress=False)  # compile / warm up
        t = time.perf_counter()
        avatar = build_default_avatar()
        timings = {}
        frames = render_motion(motion, avatar, os.path.join(tmp, "walk.webm"), size=512, fps=30.0,
                               progress=False, timings=timings)
        wall = time.perf_counter() - t
        print(json.dumps({"bench": "render", "frames": frames, "size": 512, "gaussians": avatar.num_gaussians,
                          "wall_s": round(wall, 2), "frames_per_s": round(frames / wall, 1),
                          **{f"{k}_ms_per_frame": round(1e3 * v / frames, 2) for k, v in timings.items()}}))

        code = ("import warp, sys; warp.config.kernel_cache_dir = sys.argv[1]; "
                "from avatar.cli import main; sys.exit(main(['demo', '--out', sys.argv[2]]))")
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code, os.path.join(tmp, "cache"), os.path.join(tmp, "demo.webm")],
                       check=True, capture_output=True)
        print(json.dumps({"bench": "demo", "wall_s_with_kernel_compilation": round(time.perf_counter() - t, 1)}))


if __name__ == "__main__":
    main()
