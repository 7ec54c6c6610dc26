"""Render one sample of MDM's results.npy on the default avatar, from Python.

    python examples/render_mdm_results.py results.npy throw.webm --sample 0

The same as `motion2avatar render results.npy --out throw.webm --sample 0`, spelled out:
load (IK on the avatar's own skeleton), build the avatar, render, write.
"""

import argparse

from avatar.model import build_default_avatar
from avatar.render import render_motion
from bridge import load_motion

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("results", help="MDM results.npy (or any motion file bridge reads)")
parser.add_argument("out", help=".mp4, .webm, .png (contact sheet) or a folder for PNG frames")
parser.add_argument("--sample", type=int, default=0)
parser.add_argument("--repetition", type=int, default=0)
args = parser.parse_args()

avatar = build_default_avatar()  # 30,000 Gaussians on the embedded default body
motion = load_motion(args.results, sample=args.sample, repetition=args.repetition,
                     rest_joints=avatar.body.arrays["rest_joints"])
print(f"{motion.num_frames} frames at {motion.fps:g} fps: {motion.text!r}")
frames = render_motion(motion, avatar, args.out, size=512, fps=30.0)  # camera="auto", floor="checker"
print(f"wrote {args.out} ({frames} frames)")
