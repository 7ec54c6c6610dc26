"""Write an MDM sample as an animated glTF any 3D tool plays: Blender, Unity, Unreal, three.js.

Usage: python examples/export_glb.py results.npy out.glb [--sample 0]
Same as `motion2avatar convert results.npy out.glb --sample 0`.
"""

import argparse

from avatar.body import BodyModel
from avatar.export.gltf import save_gltf
from bridge import load_motion

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("motion")
parser.add_argument("out")
parser.add_argument("--sample", type=int, default=0)
args = parser.parse_args()

body = BodyModel.default()
# position-only inputs are solved on the body's own skeleton, so the file's bones fit its mesh
motion = load_motion(args.motion, sample=args.sample, rest_joints=body.arrays["rest_joints"])
save_gltf([(motion.text or "motion", motion)], body, args.out)
print(f"wrote {args.out}: {motion.num_frames} frames at {motion.fps:g} fps")
