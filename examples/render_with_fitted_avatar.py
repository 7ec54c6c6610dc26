"""Fit an avatar to multi-view frames, then render a motion on it, from Python.

    python examples/render_with_fitted_avatar.py subject/ throw.npz throw.mp4

subject/ is a dataset in ZJU-MoCap's raw layout or the 3DGS-Avatar/ARAH one (try
`motion2avatar synth subject/` for a synthetic one); throw.npz any motion bridge reads.
The same as `motion2avatar fit subject/ --out avatar.pt` then
`motion2avatar render throw.npz --avatar avatar.pt --out throw.mp4`.
"""

import argparse

from avatar.body import BodyModel
from avatar.capture import load_dataset
from avatar.fit import FittedAvatar, fit
from avatar.render import render_motion
from bridge import load_motion

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("data", help="dataset folder")
parser.add_argument("motion", help="motion file to render")
parser.add_argument("out", help=".mp4, .webm, .png (contact sheet) or a folder for PNG frames")
parser.add_argument("--iters", type=int, default=1200)
args = parser.parse_args()

body = BodyModel.default()
dataset = load_dataset(args.data, pelvis=body.arrays["rest_joints"][0], max_size=512)  # images at most 512 wide
model = fit(dataset, body, "avatar.pt", iterations=args.iters)  # the lean model; checkpoints to avatar.pt
avatar = FittedAvatar(model)
motion = load_motion(args.motion, rest_joints=body.arrays["rest_joints"])
frames = render_motion(motion, avatar, args.out, size=512, fps=30.0)  # camera="auto", floor="checker"
print(f"wrote {args.out} ({frames} frames)")
