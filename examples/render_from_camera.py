"""Render a motion from a camera you place: write a camera JSON, then render through it.

    python examples/render_from_camera.py MOTION out.mp4 [--height 1.6] [--distance 3.5]

The camera stands `--distance` metres in front of the origin (+Z, where the body faces at
rest), `--height` metres up, looking at the pelvis' usual height. The JSON it writes beside
the output is what `motion2avatar render MOTION --out out.mp4 --camera camera.json` reads:
OpenCV K in pixels at the output size, R and t world to camera, in our world (Y up, metres).
"""

import argparse
import json
from pathlib import Path

from avatar.render.cameras import intrinsics, look_at
from avatar.cli import main

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("motion", help="any motion file motion2avatar reads")
parser.add_argument("out", help=".mp4, .webm, .png or a folder")
parser.add_argument("--height", type=float, default=1.6)
parser.add_argument("--distance", type=float, default=3.5)
parser.add_argument("--size", type=int, default=512)
args = parser.parse_args()

view = look_at([0.0, args.height, args.distance], [0.0, 0.9, 0.0])  # world -> camera, OpenCV axes
camera = {"K": intrinsics(args.size, args.size).tolist(), "R": view[:3, :3].tolist(), "t": view[:3, 3].tolist()}
path = Path(args.out).with_name("camera.json")
path.write_text(json.dumps(camera, indent=1))
print(f"wrote {path}")
raise SystemExit(main(["render", args.motion, "--out", args.out, "--camera", str(path), "--size", str(args.size)]))
