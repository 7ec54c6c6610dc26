"""Options and helpers that several verbs share: how a motion, a body and an avatar are chosen
from the command line, and the argument types that check a value where it is parsed."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

# avatar.render.FLOORS, named here so that building the parser does not load the renderer (warp):
# every verb starts 0.6 s sooner. tests/avatar/test_cli.py holds the two equal.
FLOORS = ("checker", "none")


def render_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--size", type=int, default=512,
                   help="image width and height in pixels (a grid: each tile's) (default 512)")
    p.add_argument("--fps", type=fps, default=30.0, help="output frame rate (default 30)")
    p.add_argument("--camera", default="auto", metavar="auto|front|side|orbit|follow|CAMERA.json|DATA:N",
                   help="auto: fixed when the motion stays near its start, else a smoothed follow camera, "
                        "a standing figure at least half the frame's height; front/side/orbit frame the whole "
                        "motion; follow tracks the root; CAMERA.json: OpenCV K, R, t (README); DATA:N: camera "
                        "N of a ZJU-MoCap or ARAH folder (default auto)")
    p.add_argument("--floor", choices=FLOORS, default="checker",
                   help="checker: a receding ground plane with contact shadows behind the figure; none: the "
                        "plain background (default checker)")
    p.add_argument("--background", default="white", metavar="COLOUR",
                   help="white, black, #rrggbb, or transparent: figure-only RGBA PNG frames, no floor (OUT a "
                        "folder); a folder render is otherwise opaque RGB with the floor (default white)")
    p.add_argument("--exr", action="store_true", help="also write EXR frames (OUT must be a folder)")
    p.add_argument("--quality", type=int, metavar="CRF",
                   help="video quality as the encoder's CRF, lower is better (default 23 for .mp4, 32 for .webm)")
    p.add_argument("--gaussians", type=int,
                   help="Gaussians on the default avatar (default: 30000 at 512 pixels and above, fewer for smaller "
                        "frames or tiles, at least 7500)")


def avatar_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--avatar", default="default", metavar="default|AVATAR",
                   help="the built-in mannequin (default) or an avatar file written by 'fit'")


def body_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--body", default="default", metavar="default|PATH",
                   help="body model: the embedded default body, or an SMPL .pkl/.npz you own")


def weight(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


FPS_RANGE = (0.5, 1000.0)


def fps(text: str) -> float:
    """A frame rate: a finite number in FPS_RANGE (outside it, resampling or encoding makes no
    sense and could allocate without bound)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frame rate, got {text!r}") from None
    lo, hi = FPS_RANGE
    if not (math.isfinite(value) and lo <= value <= hi):
        raise argparse.ArgumentTypeError(f"expected a frame rate from {lo:g} to {hi:g}, got {text!r}")
    return value


def motion_options(p: argparse.ArgumentParser) -> None:
    """Which motion of a file, and how to read it (reading_options)."""
    p.add_argument("--sample", type=int, default=0,
                   help="sample index in an MDM results file, or in any file with a leading batch axis (default 0)")
    p.add_argument("--repetition", type=int, default=0, help="repetition index in an MDM results file (default 0)")
    reading_options(p)


def reading_options(p: argparse.ArgumentParser) -> None:
    """How to read a motion file where its content does not say: frame rate, format, units, up
    axis, layout of bare SMPL columns, another skeleton's bone map, normalisation statistics."""
    from bridge.formats import FORMATS

    from bridge.formats.layouts import SMPL_LAYOUTS

    p.add_argument("--input-fps", type=fps, help="frame rate of the input when the format does not fix it")
    p.add_argument("--format", choices=FORMATS, help="input format (default: detected from the content)")
    p.add_argument("--units", choices=("m", "cm", "mm", "auto"), default="auto",
                   help="units of joint positions or BVH (default auto: inferred from the skeleton's body height, "
                        "said on stderr when not metres); formats that fix their units keep them")
    p.add_argument("--up", choices=("y", "z", "auto"), default="auto",
                   help="up axis of joint positions (default auto: inferred from the pelvis-to-head direction and "
                        "the feet, said on stderr when not Y); formats that fix their axes (HumanML3D, AMASS, BVH) "
                        "keep them unless given")
    p.add_argument("--layout", choices=tuple(SMPL_LAYOUTS),
                   help="columns of a bare SMPL parameter array, where its width allows several: "
                        + "; ".join(f"{k}: {v}" for k, v in SMPL_LAYOUTS.items()) + " (default: from the content)")
    p.add_argument("--map", metavar="MAP.json",
                   help="BVH of another skeleton: which bone is which SMPL joint, as {\"left_hip\": \"BoneName\", ...} "
                        "(default: found from the bone names)")
    p.add_argument("--mean", metavar="Mean.npy", help="z-normalised HumanML3D features: the data set's mean, to "
                                                      "de-normalise them (with --std)")
    p.add_argument("--std", metavar="Std.npy", help="z-normalised HumanML3D features: the data set's standard "
                                                    "deviation (with --mean)")


def load_options(args) -> dict:
    """The reading options of motion_options' flags, as bridge.formats.load_motion takes them
    (flags not given are left out)."""
    options = dict(format=args.format, sample=getattr(args, "sample", None), repetition=getattr(args, "repetition", None),
                   units=args.units, up=args.up, input_fps=args.input_fps, layout=args.layout, bone_map=args.map,
                   mean=args.mean, std=args.std)
    return {k: v for k, v in options.items() if v is not None}


def load(args, rest_joints=None, on_body=None):
    """The motion args name, position-only inputs solved on `rest_joints`; cleaned when args
    ask for it (--clean), on `on_body` (its skeleton and mesh) or without one on the motion's
    own skeleton."""
    from bridge.formats import load_motion

    options = load_options(args)
    if rest_joints is not None:  # position-only inputs are solved on this skeleton
        options["rest_joints"] = rest_joints
    m = load_motion(args.input, **options)
    if getattr(args, "clean", False):
        m = cleaned(m, on_body, args)
    return m


def clean_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--clean", action="store_true",
                   help="repair the motion first as the clean verb does, with its defaults: the floor found and put "
                        "at 0, feet held where they touch it, the body kept above it, jitter smoothed when rougher "
                        "than real mocap")


def cleaned(m, body, args=None):
    """`m` cleaned on `body` (avatar.body.motion.clean_on_body), or with None on its own
    skeleton and the joints' soles (bridge.editing.clean.clean: what an AMASS or AIST++ file
    keeps, which carries no body), with the clean verb's flags where args has them, its
    defaults otherwise; says what it found in one line."""
    import logging

    from avatar.body.motion import clean_on_body
    from bridge.editing.clean import clean

    flags = dict(floor=getattr(args, "floor_height", None), find_floor=not getattr(args, "keep_floor", False),
                 lock=not getattr(args, "no_lock", False), ground=not getattr(args, "no_ground", False),
                 smoothing=getattr(args, "smooth", None) or "auto")
    m, report = clean(m, contacts=m.contacts, **flags) if body is None else clean_on_body(
        m, body, contacts=m.contacts, **flags)
    where = f"{m.text!r}: " if m.text else ""
    logging.getLogger("motion2avatar").warning(f"{where}{report.describe()}")
    return m


def body(args):
    from avatar.body.model import BodyModel

    where = getattr(args, "body", "default")
    return BodyModel.default() if where == "default" else BodyModel.from_smpl(where)


# Conservative memory per Gaussian: rendering (the avatar, its posed copy, the rasterizer's
# buffers and tile lists) and fitting (parameters, Adam's moments and autograd's intermediates,
# for up to 3x the count after densification).
RENDER_BYTES_PER_GAUSSIAN = 2_000
FIT_BYTES_PER_GAUSSIAN = 3 * 8_000


def _available_memory() -> int | None:
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not on this platform: no check
        return None


def check_memory(flag: str, count: int, per_item: int) -> None:
    from bridge.errors import UsageError

    need, have = count * per_item, _available_memory()
    if have is not None and need > have:
        raise UsageError(f"{flag} {count}: needs about {need / 2**30:.1f} GiB, but {have / 2**30:.1f} GiB of "
                         "memory is available")


def avatar(args):
    from avatar.model.default import build_default_avatar, default_gaussians
    from bridge.motion import MotionFormatError

    if getattr(args, "avatar", "default") != "default":
        from avatar.fit.train import FittedAvatar, load_avatar

        return FittedAvatar(load_avatar(args.avatar))
    if args.gaussians is None:
        args.gaussians = default_gaussians(args.size)
    if args.gaussians < 1000:
        raise MotionFormatError(f"--gaussians: expected at least 1000, got {args.gaussians}")
    check_memory("--gaussians", args.gaussians, RENDER_BYTES_PER_GAUSSIAN)
    if getattr(args, "background", None) == "transparent" and Path(args.out).suffix:
        raise MotionFormatError("--background transparent needs PNG frames: give a folder as --out")
    return build_default_avatar(num_gaussians=args.gaussians)
