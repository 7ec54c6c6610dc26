"""Verbs that change motions: ``edit`` (trim, speed, mirror, loop), ``join`` and ``clean``."""

from __future__ import annotations

import argparse

from avatar.cli import options as opt


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a factor like 1.5, got {text!r}") from None
    if not 0.05 <= value <= 20:  # also refuses nan and inf
        raise argparse.ArgumentTypeError(f"expected a factor from 0.05 to 20, got {text!r}")
    return value


def add_verbs(verbs) -> None:
    edit = verbs.add_parser(
        "edit", help="trim, retime, mirror or loop a motion, writing what convert writes",
        description="Read any motion this tool reads, edit it (in this order: --trim, --speed, --mirror, "
                    "--loop) and write it by OUT's extension as convert does: .npz (AMASS), .pkl (AIST++), "
                    ".bvh, or an animated body: .glb, .fbx.")
    edit.add_argument("input", metavar="IN", help="motion file")
    edit.add_argument("output", metavar="OUT", help="output file: .npz, .pkl, .bvh, .glb or .fbx")
    edit.add_argument("--trim", metavar="START:END",
                      help="keep frames START..END-1 (10:80), or seconds with an s (1.5s:4s); either end may be left out")
    edit.add_argument("--speed", type=_speed, metavar="F", help="play F times faster (0.5: half speed), resampled "
                                                               "on rotations at the same frame rate")
    edit.add_argument("--mirror", action="store_true", help="swap left and right (the motion seen in a mirror)")
    edit.add_argument("--loop", type=float, nargs="?", const=0.5, metavar="SECONDS",
                      help="a seamless loop: the last SECONDS (default 0.5) blended into the start")
    opt.motion_options(edit)
    opt.body_option(edit)
    edit.set_defaults(run=cmd_edit, fps=None, betas=None, all=False)

    join = verbs.add_parser(
        "join", help="join clips one after another, each starting where the previous one ends",
        description="Join motions into one: each clip is turned about the vertical and placed where the previous "
                    "one ends, and the seam is blended by inertialization (the offset between the two poses "
                    "decays to zero over --blend seconds). Pick an MDM sample with FILE:N (results.npy:3). "
                    "OUT by extension as for convert: .npz, .pkl, .bvh, .glb, .fbx.")
    join.add_argument("clips", nargs="+", metavar="CLIP", help="two or more motion files (FILE:N for sample N), "
                                                               "then OUT")
    join.add_argument("--blend", type=float, default=0.3, metavar="SECONDS",
                      help="seconds over which each seam is blended (default 0.3)")
    opt.motion_options(join)
    opt.body_option(join)
    join.set_defaults(run=cmd_join, fps=None, betas=None, all=False)
    add_clean(verbs)


def _height(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a height in metres like 0.02, got {text!r}") from None
    if not (math.isfinite(value) and abs(value) <= 100):
        raise argparse.ArgumentTypeError(f"expected a height in metres within 100 m of 0, got {text!r}")
    return value


def add_clean(verbs) -> None:
    clean = verbs.add_parser(
        "clean", help="repair a motion's feet and floor: planted feet that stay put, a body on the floor, less jitter",
        description="Read any motion this tool reads, repair it on the body and write it by OUT's extension as "
                    "convert does (.npz, .pkl, .bvh, .glb, .fbx). The steps: the floor found (a low percentile of "
                    "the body's lowest point over the clip) and put at 0; each foot's contacts found from its "
                    "height and speed (or read from a HumanML3D file's contact channels); every contact held at "
                    "one point on the floor by two-bone leg IK, eased in and out, the root moved only where a "
                    "leg cannot reach; the body raised wherever its mesh would go through the floor; jitter "
                    "smoothed when the motion is rougher than real mocap. One line on stderr says what was "
                    "found. 'info --quality' measures the flaws before and after.")
    clean.add_argument("input", metavar="IN", help="motion file")
    clean.add_argument("output", metavar="OUT", help="output file: .npz, .pkl, .bvh, .glb or .fbx")
    clean.add_argument("--floor", dest="floor_height", type=_height, metavar="HEIGHT",
                       help="the floor's height in the input, metres (default: found from the feet)")
    clean.add_argument("--keep-floor", action="store_true",
                       help="take the floor to be at 0 as the file has it (no floor search, no shift)")
    clean.add_argument("--no-lock", action="store_true", help="do not hold the feet (floor and jitter only)")
    clean.add_argument("--no-ground", action="store_true", help="do not raise the body where its mesh goes below "
                                                                 "the floor")
    clean.add_argument("--smooth", choices=("auto", "on", "off"), default="auto",
                       help="jitter smoothing: auto (when rougher than real mocap), on or off (default auto)")
    clean.add_argument("--fps", type=opt.fps, help="resample the output to this frame rate (default: the input's)")
    clean.add_argument("--all", action="store_true", help=".glb/.fbx of an MDM results file: every sample, one "
                                                          "animation each")
    opt.motion_options(clean)
    opt.body_option(clean)
    clean.set_defaults(run=cmd_clean, betas=None, clean=True)


def cmd_clean(args) -> int:
    from avatar.cli.motion_files import convert

    if args.floor_height is not None and args.keep_floor:
        from bridge.errors import UsageError

        raise UsageError("--floor HEIGHT and --keep-floor say different things: give one")
    return convert(args)


def cmd_edit(args) -> int:
    from avatar.cli.motion_files import convert
    from bridge.editing.edit import loop, mirror, parse_span, retime, trim
    from bridge.errors import UsageError

    if not (args.trim or args.speed or args.mirror or args.loop is not None):
        raise UsageError("edit: nothing to do; give --trim, --speed, --mirror or --loop (convert copies as it is)")

    def apply(m):
        if args.trim:
            m = trim(m, *parse_span(args.trim, m))
        if args.speed:
            m = retime(m, args.speed)
        if args.mirror:
            m = mirror(m)
        if args.loop is not None:
            m = loop(m, args.loop)
        return m

    return convert(args, apply)


def _clip(text: str) -> tuple[str, int | None]:
    """FILE or FILE:N (sample N), FILE taken whole when it exists as it is."""
    from pathlib import Path

    head, sep, tail = text.rpartition(":")
    if sep and tail.isdigit() and not Path(text).exists():
        return head, int(tail)
    return text, None


def cmd_join(args) -> int:
    from avatar.cli.motion_files import convert
    from bridge.errors import UsageError
    from bridge.editing.join import join

    if len(args.clips) < 3:
        raise UsageError(f"join: expected two or more clips and OUT, got {len(args.clips)} argument"
                         f"{'s' if len(args.clips) != 1 else ''}")
    *clips, args.output = args.clips
    picks = [_clip(c) for c in clips]
    args.input, args.inputs = picks[0][0], [p for p, _ in picks]
    sample = args.sample

    def source(rest):
        import logging

        motions = []
        for path, s in picks:
            args.input, args.sample = path, sample if s is None else s
            motions.append(opt.load(args, rest))
        joined, blends = join(motions, args.blend)
        longer = [f"seam {k + 1}: {b:.2f} s" for k, b in enumerate(blends) if b > args.blend + 1e-9]
        if longer:
            logging.getLogger("motion2avatar").warning(
                f"--blend {args.blend:g}: lengthened where the poses differ too much to blend so fast ({', '.join(longer)})")
        return joined

    return convert(args, source=source)
