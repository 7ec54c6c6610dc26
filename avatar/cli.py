"""The ``motion2avatar`` command line.

User errors (bad arguments, unreadable or malformed inputs) exit with status 2 and a message
that names the argument or file; this is argparse's convention and the one every verb keeps.
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path


def _version() -> str:
    try:
        return version("motion2avatar")
    except PackageNotFoundError:  # running from a source tree that was not installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motion2avatar",
        description=(
            "Turn the output of text-to-motion models (MDM, MoMask, T2M-GPT, MLD, ...) into "
            "SMPL poses and render it on a 3D Gaussian avatar, on the CPU."
        ),
        epilog="Run 'motion2avatar VERB --help' for the options of one verb.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    verbs = parser.add_subparsers(dest="verb", metavar="VERB")

    info = verbs.add_parser("info", help="describe a motion file (format, frames, fps, samples, prompt)",
                            description="Describe a motion file: format, frames, fps, samples x repetitions, prompt.")
    info.add_argument("input", metavar="IN", help="motion file (.npy, .npz, .pkl, .bvh)")
    info.set_defaults(run=_info)

    conv = verbs.add_parser(
        "convert", help="convert a motion to AMASS .npz, AIST++ .pkl or .bvh",
        description="Read any supported motion (MDM results.npy, HumanML3D features, joint arrays, "
                    "6D rotations, AMASS, AIST++, BVH), solve SMPL poses where it holds only joint "
                    "positions, and write it by OUT's extension: .npz (AMASS), .pkl (AIST++), .bvh.")
    conv.add_argument("input", metavar="IN", help="motion file")
    conv.add_argument("output", metavar="OUT", help="output file: .npz, .pkl or .bvh")
    _motion_options(conv)
    conv.add_argument("--fps", type=_positive, help="resample the output to this frame rate (default: keep the input's)")
    conv.set_defaults(run=_convert)

    mesh = verbs.add_parser(
        "mesh", help="write posed body meshes of a motion (.obj, .ply, .glb, or a folder)",
        description="Pose a body with a motion and write meshes with trimesh: OUT with a mesh "
                    "extension (.obj, .ply, .glb) gets one frame (--frame, default 0); any other "
                    "OUT is a folder that gets every frame as %%06d.ply.")
    mesh.add_argument("input", metavar="MOTION", help="motion file")
    mesh.add_argument("--out", required=True, metavar="OUT", help="mesh file or folder")
    mesh.add_argument("--frame", type=int, help="frame index (default: 0 for a file, all for a folder)")
    _body_option(mesh)
    _motion_options(mesh)
    mesh.set_defaults(run=_mesh)

    render = verbs.add_parser(
        "render", help="render a motion on an avatar to .mp4, .webm or PNG frames",
        description="Render any motion this tool reads on a Gaussian avatar, on the CPU. OUT by "
                    "extension: .mp4 (mp4v), .webm (VP9, plays in browsers), .png (a contact sheet "
                    "of 8 frames), or a folder of PNG frames with alpha (add --exr for EXR frames: "
                    "linear premultiplied RGBA + Z depth).")
    render.add_argument("input", metavar="MOTION", help="motion file")
    render.add_argument("--out", required=True, metavar="OUT", help=".mp4, .webm, .png or a folder")
    render.add_argument("--avatar", default="default", metavar="default",
                        help="avatar to render (default: the built-in mannequin; fitted avatars are not supported yet)")
    _render_options(render, camera="front")
    _motion_options(render)
    render.set_defaults(run=_render)

    demo = verbs.add_parser(
        "demo", help="render a built-in walk on the default avatar",
        description="Render a built-in procedural walk (arm swing and a turn) on the default "
                    "avatar, to check the installation and see what render produces.")
    demo.add_argument("--out", default="demo.webm", metavar="OUT", help="output (default demo.webm)")
    _render_options(demo, camera="follow")
    demo.set_defaults(run=_demo)

    synth = verbs.add_parser(
        "synth", help="write a synthetic multi-view dataset (ZJU-MoCap raw layout)",
        description="Render the default body, textured and optionally clothed, from cameras on a "
                    "circle with a triangle-mesh ray caster, in ZJU-MoCap's raw layout (annots.npy, "
                    "Camera_B*/, mask_cihp/, params/, vertices/), for fitting tests and benchmarks.")
    synth.add_argument("output", metavar="OUT", help="new folder to create")
    synth.add_argument("--cameras", type=int, default=8, help="number of cameras (default 8)")
    synth.add_argument("--frames", type=int, default=60, help="number of frames (default 60)")
    synth.add_argument("--size", type=int, default=512, help="image width and height (default 512)")
    synth.add_argument("--motion", metavar="FILE", help="motion to pose the subject (default: the built-in walk)")
    synth.add_argument("--no-clothing", action="store_true", help="render the bare template surface")
    synth.set_defaults(run=_synth)
    return parser


def _render_options(p: argparse.ArgumentParser, camera: str) -> None:
    from avatar.render import CAMERAS

    p.add_argument("--size", type=int, default=512, help="image width and height in pixels (default 512)")
    p.add_argument("--fps", type=_positive, default=30.0, help="output frame rate (default 30)")
    p.add_argument("--camera", choices=CAMERAS, default=camera,
                   help=f"front/side/orbit frame the whole motion; follow tracks the root (default {camera})")
    p.add_argument("--background", default="white", metavar="COLOUR",
                   help="white, black, #rrggbb or transparent (PNG frames only) (default white)")
    p.add_argument("--exr", action="store_true", help="also write EXR frames (OUT must be a folder)")
    p.add_argument("--gaussians", type=int, default=40_000, help="Gaussians on the default avatar (default 40000)")


def _body_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--body", default="default", metavar="default|PATH",
                   help="body model: the embedded default body, or an SMPL .pkl/.npz you own")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _motion_options(p: argparse.ArgumentParser) -> None:
    from bridge.formats import FORMATS

    p.add_argument("--sample", type=int, default=0, help="sample index in an MDM results file (default 0)")
    p.add_argument("--repetition", type=int, default=0, help="repetition index in an MDM results file (default 0)")
    p.add_argument("--input-fps", type=_positive, help="frame rate of the input when the format does not fix it")
    p.add_argument("--format", choices=FORMATS, help="input format (default: detected from the content)")


def _load(args, rest_joints=None):
    from bridge.formats import load_motion

    options = {"input_fps": args.input_fps} if args.input_fps else {}
    if rest_joints is not None:  # position-only inputs are solved on this skeleton
        options["rest_joints"] = rest_joints
    return load_motion(args.input, format=args.format, sample=args.sample, repetition=args.repetition, **options)


def _info(args) -> int:
    from bridge.formats import describe

    print(json.dumps(describe(args.input), indent=2))
    return 0


def _convert(args) -> int:
    motion = _load(args)
    if args.fps:
        motion = motion.resample(args.fps)
    motion.save(args.output)
    print(f"wrote {args.output}: {motion.num_frames} frames at {motion.fps:g} fps"
          + (f" ('{motion.text}')" if motion.text else ""))
    return 0


def _body(args):
    from avatar.body import BodyModel

    return BodyModel.default() if args.body == "default" else BodyModel.from_smpl(args.body)


def _mesh(args) -> int:
    from avatar.export import save_meshes

    motion = _load(args)
    written = save_meshes(motion, _body(args), args.out, args.frame)
    where = written[0] if len(written) == 1 else f"{args.out} ({len(written)} frames)"
    print(f"wrote {where}")
    return 0


def _avatar(args):
    from avatar.default_avatar import build_default_avatar
    from bridge.motion import MotionFormatError

    if getattr(args, "avatar", "default") != "default":
        raise MotionFormatError(f"--avatar {args.avatar}: only the default avatar is supported so far")
    if args.gaussians < 1000:
        raise MotionFormatError(f"--gaussians: expected at least 1000, got {args.gaussians}")
    if args.background == "transparent" and Path(args.out).suffix:
        raise MotionFormatError("--background transparent needs PNG frames: give a folder as --out")
    return build_default_avatar(num_gaussians=args.gaussians)


def _render_to(args, motion, avatar) -> int:
    from avatar.render import render_motion

    frames = render_motion(motion, avatar, args.out, size=args.size, fps=args.fps, camera=args.camera,
                           background=args.background, exr=args.exr)
    print(f"wrote {args.out}: {frames} frames at {args.fps:g} fps, {args.size}x{args.size}")
    return 0


def _render(args) -> int:
    avatar = _avatar(args)
    return _render_to(args, _load(args, avatar.body.rest_joints.numpy()), avatar)


def _demo(args) -> int:
    from avatar.demo import procedural_walk

    code = _render_to(args, procedural_walk(seconds=4.0, fps=args.fps), _avatar(args))
    print("render your own motion with: motion2avatar render results.npy --out motion.webm --sample 0")
    return code


def _synth(args) -> int:
    from avatar.demo import procedural_walk
    from avatar.synth import write_synthetic
    from bridge.formats import load_motion

    if args.frames < 1:
        from bridge.motion import MotionFormatError
        raise MotionFormatError(f"--frames: expected at least 1, got {args.frames}")
    motion = load_motion(args.motion) if args.motion else procedural_walk(seconds=args.frames / 15.0, fps=15.0)
    out = write_synthetic(args.output, motion, cameras=args.cameras, size=args.size, frames=args.frames,
                          clothing=not args.no_clothing)
    print(f"wrote {out}: {min(args.frames, motion.num_frames)} frames x {args.cameras} cameras at {args.size}x{args.size}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from avatar.body import BodyModelError
    from bridge.motion import MotionFormatError
    from bridge.safe_pickle import UnsafePickleError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return 0
    try:
        return args.run(args)
    except (MotionFormatError, BodyModelError, UnsafePickleError, FileNotFoundError, PermissionError) as e:
        print(f"motion2avatar {args.verb}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
