"""End-to-end rendering speed, and the demo's wall time.

Prints JSON lines:
- render: a 300-frame procedural walk (10 s at 30 fps) at 512² on the default avatar (30,000
  Gaussians), default (auto) camera, to .mp4 (H.264) and to .webm (VP9): frames per second
  end to end (avatar build, camera path and writer included), the time a frame's drawing
  takes (posing, rasterizing) and the time spent waiting for the writer's thread (the floor
  composite and the encoding of the frame before);
- render_fitted (with `--avatar A.pt`): MDM's throw (`../shared/fixtures`, sample 0) at 512²
  on a fitted avatar, to .mp4;
- framing: the share of the frame's height the figure's alpha covers, every frame of a 10 s
  walk that wanders several metres (the travelling case), for the default camera (auto) and
  for front (the old default);
- grid: `render results.npy --grid` of the 30 motions in `../shared/fixtures`, 256² tiles, to
  .mp4, wall time in a fresh process (with `--grid`);
- demo: wall time of `motion2avatar demo` in a fresh process with an empty warp kernel cache
  (so first-run kernel compilation is included).

Run: python benchmarks/render.py [--avatar A.pt] [--grid]; thread settings as the CLI's
`render` verb has them.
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
    from avatar.render.motion import render_motion

    t = time.perf_counter()
    avatar = make_avatar()
    timings = {}
    frames = render_motion(motion, avatar, out, size=512, fps=30.0, progress=False, timings=timings, **kw)
    wall = time.perf_counter() - t
    n = avatar.model.num_gaussians if hasattr(avatar, "model") else avatar.num_gaussians
    return {"frames": frames, "size": 512, "gaussians": n,
            "wall_s": round(wall, 2), "frames_per_s": round(frames / wall, 1),
            **{f"{k}_ms_per_frame": round(1e3 * v / frames, 2) for k, v in timings.items()}}


def framing(avatar, size=256):
    """Figure height / frame height over every frame, for auto and front."""
    import numpy as np

    from avatar.demo import walk_about
    from avatar.render.motion import draw, prepare

    motion = walk_about()
    root = motion.trans[:, [0, 2]]
    out = {"bench": "framing", "clip": "10 s walk-about", "frames": motion.num_frames,
           "root_travel_m": round(float(np.linalg.norm(root - root[0], axis=1).max()), 2)}
    for camera in ("auto", "front"):
        scene = prepare(motion, avatar, size=size, fps=30.0, camera=camera, floor="none")
        heights = []
        for t in range(scene.num_frames):
            a = draw(scene, avatar, t, transparent=True)[0][..., 3]
            rows = np.nonzero((a > 0.5).any(1))[0]
            heights.append((rows[-1] - rows[0] + 1) / size if len(rows) else 0.0)
        out[camera] = {"kind": scene.path.kind, "min": round(min(heights), 3), "max": round(max(heights), 3)}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--avatar", help="a fitted avatar (.pt) to render MDM's throw on")
    ap.add_argument("--grid", action="store_true", help="also time the 30-motion grid")
    args = ap.parse_args()
    # the thread settings `motion2avatar render` runs with (OMP_WAIT_POLICY=PASSIVE, torch on
    # one thread), before torch loads: the figures are what the command gets
    from avatar.cli import THREADS
    from splat_cpu import configure_threads

    configure_threads(**THREADS["render"])
    from avatar.model.default import build_default_avatar
    from avatar.demo import procedural_walk
    from avatar.render.motion import render_motion

    with tempfile.TemporaryDirectory() as tmp:
        for ext in (".mp4", ".webm"):  # compile / warm up
            render_motion(procedural_walk(seconds=0.2), build_default_avatar(), os.path.join(tmp, "w" + ext),
                          size=64, progress=False)
        for ext, floor in ((".mp4", "checker"), (".mp4", "none"), (".webm", "checker")):
            print(json.dumps({"bench": "render", "output": ext, "floor": floor,
                              **timed(procedural_walk(seconds=10.0, fps=30.0), build_default_avatar,
                                      os.path.join(tmp, "walk" + ext), floor=floor)}), flush=True)
        print(json.dumps(framing(build_default_avatar())), flush=True)
        if args.avatar and SHARED.exists():
            from avatar.fit.train import FittedAvatar, load_avatar
            from bridge.formats import load_motion

            fitted = FittedAvatar(load_avatar(args.avatar))
            throw = load_motion(SHARED, sample=0, rest_joints=fitted.body.arrays["rest_joints"])
            print(json.dumps({"bench": "render_fitted", "avatar": args.avatar, "output": ".mp4",
                              **timed(throw, lambda: FittedAvatar(load_avatar(args.avatar)),
                                      os.path.join(tmp, "throw.mp4"))}), flush=True)

        if args.grid and SHARED.exists():
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "avatar.cli", "render", str(SHARED), "--grid", "--size", "256",
                            "--out", os.path.join(tmp, "grid.mp4")], check=True, capture_output=True)
            print(json.dumps({"bench": "grid", "motions": 30, "tile": 256, "wall_s": round(time.perf_counter() - t, 1)}),
                  flush=True)
        code = ("import warp, sys; warp.config.kernel_cache_dir = sys.argv[1]; "
                "from avatar.cli import main; sys.exit(main(['demo', '--out', sys.argv[2]]))")
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code, os.path.join(tmp, "cache"), os.path.join(tmp, "demo.webm")],
                       check=True, capture_output=True)
        print(json.dumps({"bench": "demo", "wall_s_with_kernel_compilation": round(time.perf_counter() - t, 1)}))


if __name__ == "__main__":
    main()
