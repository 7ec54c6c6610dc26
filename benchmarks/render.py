"""End-to-end rendering speed, and the demo's wall time.

Prints JSON lines:
- render: a 300-frame procedural walk (10 s at 30 fps) at 512² on the default avatar (40,000
  Gaussians), front camera, to .mp4 (H.264) and to .webm (VP9): frames per second end to end
  (avatar build, camera path and writer included) and the split between posing, rasterizing
  and encoding;
- render_fitted (with `--avatar A.pt`): MDM's throw (`../shared/fixtures`, sample 0) at 512²
  on a fitted avatar, to .mp4;
- demo: wall time of `motion2avatar demo` in a fresh process with an empty warp kernel cache
  (so first-run kernel compilation is included).

Run: python benchmarks/render.py [--avatar A.pt]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SHARED = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "mdm_humanml3d_results.npy"


def timed(motion, make_avatar, out, **kw):
    from avatar.render import render_motion

    t = time.perf_counter()
    avatar = make_avatar()
    timings = {}
    frames = render_motion(motion, avatar, out, size=512, fps=30.0, progress=False, timings=timings, **kw)
    wall = time.perf_counter() - t
    n = avatar.model.num_gaussians if hasattr(avatar, "model") else avatar.num_gaussians
    return {"frames": frames, "size": 512, "gaussians": n,
            "wall_s": round(wall, 2), "frames_per_s": round(frames / wall, 1),
            **{f"{k}_ms_per_frame": round(1e3 * v / frames, 2) for k, v in timings.items()}}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--avatar", help="a fitted avatar (.pt) to render MDM's throw on")
    args = ap.parse_args()
    from avatar.default_avatar import build_default_avatar
    from avatar.demo import procedural_walk
    from avatar.render import render_motion

    with tempfile.TemporaryDirectory() as tmp:
        for ext in (".mp4", ".webm"):  # compile / warm up
            render_motion(procedural_walk(seconds=0.2), build_default_avatar(), os.path.join(tmp, "w" + ext),
                          size=64, progress=False)
        for ext in (".mp4", ".webm"):
            print(json.dumps({"bench": "render", "output": ext,
                              **timed(procedural_walk(seconds=10.0, fps=30.0), build_default_avatar,
                                      os.path.join(tmp, "walk" + ext))}), flush=True)
        if args.avatar and SHARED.exists():
            from avatar.fit import FittedAvatar, load_avatar
            from bridge.formats import load_motion

            fitted = FittedAvatar(load_avatar(args.avatar))
            throw = load_motion(SHARED, sample=0, rest_joints=fitted.body.rest_joints.numpy())
            print(json.dumps({"bench": "render_fitted", "avatar": args.avatar, "output": ".mp4",
                              **timed(throw, lambda: FittedAvatar(load_avatar(args.avatar)),
                                      os.path.join(tmp, "throw.mp4"))}), flush=True)

        code = ("import warp, sys; warp.config.kernel_cache_dir = sys.argv[1]; "
                "from avatar.cli import main; sys.exit(main(['demo', '--out', sys.argv[2]]))")
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code, os.path.join(tmp, "cache"), os.path.join(tmp, "demo.webm")],
                       check=True, capture_output=True)
        print(json.dumps({"bench": "demo", "wall_s_with_kernel_compilation": round(time.perf_counter() - t, 1)}))


if __name__ == "__main__":
    main()
