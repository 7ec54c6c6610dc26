"""The ``motion2avatar`` command line.

User errors (bad arguments, unreadable or malformed inputs) exit with status 2 and a message
that names the argument or file; this is argparse's convention and the one every verb keeps.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import math
import os
import signal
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
        "convert", help="convert a motion to AMASS .npz, AIST++ .pkl, .bvh, or an animated .glb / .fbx",
        description="Read any supported motion (MDM results.npy, HumanML3D features, joint arrays, "
                    "6D rotations, AMASS, AIST++, BVH), solve SMPL poses where it holds only joint "
                    "positions, and write it by OUT's extension: .npz (AMASS), .pkl (AIST++), .bvh, or "
                    "an animated, skinned body: .glb (glTF 2.0, for Blender, Unity, Unreal, three.js) "
                    "or .fbx (through Blender: pip install 'motion2avatar[fbx]').")
    conv.add_argument("input", metavar="IN", help="motion file")
    conv.add_argument("output", metavar="OUT", help="output file: .npz, .pkl, .bvh, .glb or .fbx")
    _motion_options(conv)
    conv.add_argument("--fps", type=_fps, help="resample the output to this frame rate (default: keep the input's)")
    _body_option(conv)
    conv.add_argument("--betas", metavar="B0,B1,...", help=".glb/.fbx: shape coefficients of an SMPL --body "
                                                          "(default: the motion's own, else the mean shape)")
    conv.add_argument("--all", action="store_true", help=".glb/.fbx of an MDM results file: one animation per "
                                                         "(sample, repetition), named by its prompt, in one file")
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
                    "extension: .mp4 (H.264), .webm (VP9), .png (a contact sheet "
                    "of 8 frames), or a folder of PNG frames with alpha (add --exr for EXR frames: "
                    "linear premultiplied RGBA + Z depth).")
    render.add_argument("input", metavar="MOTION", help="motion file")
    render.add_argument("--out", required=True, metavar="OUT", help=".mp4, .webm, .png or a folder")
    _avatar_option(render)
    _render_options(render)
    render.add_argument("--grid", action="store_true",
                        help="an MDM results file: every sample x repetition (or those of --samples and "
                             "--repetitions) as captioned tiles of one output")
    render.add_argument("--samples", metavar="LIST", help="with --grid: samples to show, e.g. 0,2,5 (default all)")
    render.add_argument("--repetitions", metavar="LIST", help="with --grid: repetitions to show (default all)")
    _motion_options(render)
    render.set_defaults(run=_render)

    batch = verbs.add_parser(
        "batch", help="render many motion files into a folder, locally or on a Ray cluster",
        description="Render every motion in INPUTS (files, folders searched for .npy/.npz/.pkl/.bvh, or "
                    "globs) into DIR, one output per file, or per sample x repetition of an MDM results "
                    "file (one grid per file with --grid). Jobs whose output exists are skipped, so a "
                    "re-run continues an interrupted batch; a bad input fails its own job only. "
                    "DIR/manifest.jsonl gets a line per job. Exit status 0 when every job succeeded, "
                    "1 when some failed (listed on stderr), 2 for usage errors.")
    batch.add_argument("inputs", nargs="+", metavar="INPUT", help="motion files, folders or globs")
    batch.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    batch.add_argument("--ext", default=".mp4", choices=(".mp4", ".webm", ".png", "folder", ".glb", ".fbx"),
                       help="output kind per job: .mp4, .webm, .png (contact sheet), folder (PNG frames), or an "
                            "animated body: .glb, .fbx (with the [fbx] extra) (default .mp4)")
    _avatar_option(batch)
    batch.add_argument("--grid", action="store_true", help="one captioned grid per MDM results file")
    batch.add_argument("--workers", type=int, metavar="N",
                       help="local processes (default: one per CPU, which measured best); with --ray, actors "
                            "(default: one per CPU of the cluster)")
    batch.add_argument("--ray", metavar="auto|ADDRESS",
                       help="run on Ray: auto joins a running cluster or starts a local one; ADDRESS joins "
                            "that cluster (pip install 'motion2avatar[ray]')")
    _render_options(batch)
    batch.set_defaults(run=_batch)

    view = verbs.add_parser(
        "view", help="look at motions in a browser: play, scrub, compare samples, render the one you keep",
        description="Start a local web viewer (viser) of one or more motions and serve until Ctrl-C. "
                    "It shows each motion as the body's skinned mesh posed in the browser, or with "
                    "'Avatar view' the avatar as our renderer draws it from your camera; play, scrub, "
                    "speed, loop, an MDM sample picker and 'All samples' side by side, camera presets, "
                    "and 'Render video' to download the selection as .mp4. On a remote machine: "
                    "ssh -L 8080:127.0.0.1:8080 HOST, then open http://127.0.0.1:8080.")
    view.add_argument("inputs", nargs="+", metavar="MOTION", help="motion files (MDM results: every sample)")
    _avatar_option(view)
    view.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    view.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    view.add_argument("--gaussians", type=int, help="Gaussians on the default avatar (default 30000)")
    view.add_argument("--units", choices=("m", "cm", "mm", "auto"), default="auto", help="as for render")
    view.add_argument("--up", choices=("y", "z", "auto"), default="auto", help="as for render")
    view.set_defaults(run=_view, size=512)

    demo = verbs.add_parser(
        "demo", help="render a built-in walk on the default avatar",
        description="Render a built-in procedural walk (arm swing and a turn) on the default "
                    "avatar, to check the installation and see what render produces.")
    demo.add_argument("--out", default="demo.webm", metavar="OUT", help="output (default demo.webm)")
    _render_options(demo)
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

    fit = verbs.add_parser(
        "fit", help="fit a Gaussian avatar to multi-view frames (ZJU-MoCap or 3DGS-Avatar layout)",
        description="Fit a Gaussian avatar to a multi-view dataset on the CPU: by default the lean "
                    "model (per-Gaussian colour and skinning weights started at the body's, shading by a "
                    "learned light that follows the pose; no networks), or 3DGS-Avatar's networks with "
                    "--model 3dgs-avatar. Writes AVATAR (.pt) with periodic atomic checkpoints and "
                    "AVATAR.curve.png; --resume continues an interrupted fit.")
    fit.add_argument("data", metavar="DATA", help="dataset folder (annots.npy or cam_params.json)")
    fit.add_argument("--out", required=True, metavar="AVATAR", help="avatar file to write (.pt)")
    _body_option(fit)
    fit.add_argument("--iters", type=int, default=1200,
                     help="iterations, each on up to 4 views of one frame (default 1200)")
    fit.add_argument("--size", type=int, help=f"image width used for fitting (default: the images' own, at "
                     f"most {FIT_MAX_SIZE})")
    fit.add_argument("--gaussians", type=int, default=20_000,
                     help="Gaussians at the start; densification may grow them to 3x (default 20000)")
    fit.add_argument("--model", choices=("lean", "3dgs-avatar"), default="lean",
                     help="lean: per-Gaussian colour and skinning, no networks (default); 3dgs-avatar: "
                          "skinning, non-rigid and colour networks as in 3DGS-Avatar")
    fit.add_argument("--train-cams", metavar="LIST", help="cameras to fit on, e.g. 1,7,13,19 (default all)")
    fit.add_argument("--frames", metavar="A:B:C", help="frames to fit on, a Python slice (default all)")
    fit.add_argument("--dssim", type=_weight, default=0.2, help="weight of the D-SSIM loss term (default 0.2)")
    fit.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    fit.set_defaults(run=_fit)

    ev = verbs.add_parser(
        "eval", help="PSNR and SSIM of a fitted avatar on dataset views (JSON)",
        description="Render a fitted avatar at dataset cameras and frames and print PSNR and SSIM as "
                    "JSON: over the full image (psnr, ssim), inside the subject's mask (psnr_masked, "
                    "ssim_masked) and over the subject's box (psnr_crop, ssim_crop); --save writes "
                    "target | render images. Every frame is rendered as an unseen pose (with the last "
                    "training frame's latent, for the 3dgs-avatar model).")
    ev.add_argument("avatar", metavar="AVATAR")
    ev.add_argument("data", metavar="DATA")
    ev.add_argument("--cams", metavar="LIST", help="cameras (default all)")
    ev.add_argument("--frames", metavar="A:B:C", help="frames (default all)")
    ev.add_argument("--size", type=int, help="image width (default: the dataset's own)")
    ev.add_argument("--save", metavar="DIR", help="folder for target | render images")
    ev.set_defaults(run=_eval)

    ply = verbs.add_parser(
        "export-ply", help="write a fitted avatar as a standard 3DGS .ply",
        description="Write the avatar's Gaussians as the standard 3DGS .ply that splat viewers "
                    "open: canonical, or posed as training frame --frame.")
    ply.add_argument("avatar", metavar="AVATAR")
    ply.add_argument("output", metavar="OUT.ply")
    ply.add_argument("--frame", type=int, help="training frame to pose it in (default: canonical)")
    ply.set_defaults(run=_export_ply)
    return parser


# avatar.render.FLOORS, named here so that building the parser does not load the renderer (warp):
# every verb starts 0.6 s sooner. tests/avatar/test_cli.py holds the two equal.
FLOORS = ("checker", "none")


def _render_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--size", type=int, default=512,
                   help="image width and height in pixels (a grid: each tile's) (default 512)")
    p.add_argument("--fps", type=_fps, default=30.0, help="output frame rate (default 30)")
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


def _avatar_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--avatar", default="default", metavar="default|AVATAR",
                   help="the built-in mannequin (default) or an avatar file written by 'fit'")


def _body_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--body", default="default", metavar="default|PATH",
                   help="body model: the embedded default body, or an SMPL .pkl/.npz you own")


FIT_MAX_SIZE = 512  # fitting above the evaluation size costs time for little


def _weight(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


FPS_RANGE = (0.5, 1000.0)


def _fps(text: str) -> float:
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


def _motion_options(p: argparse.ArgumentParser) -> None:
    from bridge.formats import FORMATS

    p.add_argument("--sample", type=int, default=0, help="sample index in an MDM results file (default 0)")
    p.add_argument("--repetition", type=int, default=0, help="repetition index in an MDM results file (default 0)")
    p.add_argument("--input-fps", type=_fps, help="frame rate of the input when the format does not fix it")
    p.add_argument("--format", choices=FORMATS, help="input format (default: detected from the content)")
    p.add_argument("--units", choices=("m", "cm", "mm", "auto"), default="auto",
                   help="units of joint positions or BVH (default auto: inferred from the skeleton's body height, "
                        "said on stderr when not metres); formats that fix their units keep them")
    p.add_argument("--up", choices=("y", "z", "auto"), default="auto",
                   help="up axis of joint positions (default auto: inferred from the pelvis-to-head direction and "
                        "the feet, said on stderr when not Y); formats that fix their axes (HumanML3D, AMASS, BVH) "
                        "keep them unless given")


def _load(args, rest_joints=None):
    from bridge.formats import load_motion

    options = {"input_fps": args.input_fps} if args.input_fps else {}
    options.update(units=args.units, up=args.up)
    if rest_joints is not None:  # position-only inputs are solved on this skeleton
        options["rest_joints"] = rest_joints
    return load_motion(args.input, format=args.format, sample=args.sample, repetition=args.repetition, **options)


def _info(args) -> int:
    from bridge.formats import describe

    print(json.dumps(describe(args.input), indent=2))
    return 0


def _convert(args) -> int:
    from bridge.errors import UsageError
    from bridge.formats import save_motion

    from bridge.motion import WRITERS

    suffix = Path(args.output).suffix.lower()
    animated = suffix in (".glb", ".fbx")
    if not animated and suffix not in WRITERS:  # before reading and solving the input
        raise UsageError(f"{args.output}: cannot write extension {Path(args.output).suffix!r}; expected .npz (AMASS), "
                         ".pkl (AIST++), .bvh, .glb or .fbx")
    if not animated and (args.all or args.betas or args.body != "default"):
        raise UsageError("--all, --betas and --body go with an animated output (.glb or .fbx)")
    if animated:
        return _convert_animated(args)
    motion = _load(args)
    if args.fps:
        motion = motion.resample(args.fps)
    save_motion(motion, args.output, inputs=[args.input])
    print(f"wrote {args.output}: {motion.num_frames} frames at {motion.fps:g} fps"
          + (f" ('{motion.text}')" if motion.text else ""))
    return 0


def _convert_animated(args) -> int:
    """MOTION -> .glb / .fbx: the motion (or with --all every MDM sample) on the body."""
    from avatar.export.gltf import save_animation
    from bridge.errors import UsageError
    from bridge.formats import mdm_layout
    from bridge.outputs import check_file_target

    inputs = [args.input, None if args.body == "default" else args.body]
    check_file_target(args.output, inputs)  # before reading and solving
    if Path(args.output).exists():
        raise UsageError(f"{args.output}: exists; remove it or name another output")
    body = _body(args)
    rest = body.arrays["rest_joints"]
    layout = mdm_layout(args.input) if args.all else None
    if args.all and layout is None:
        raise UsageError(f"--all: {args.input} is not an MDM results file")
    picks = [(args.sample, args.repetition)] if layout is None else [
        (s, r) for r in range(layout[1]) for s in range(layout[0])]
    motions = []
    for s, r in picks:
        args.sample, args.repetition = s, r
        m = _load(args, rest)
        if args.fps:
            m = m.resample(args.fps)
        name = m.text or Path(args.input).stem
        motions.append((f"{name} (sample {s}, repetition {r})" if layout is not None else name, m))
    betas = None
    if args.betas:
        try:
            betas = [float(b) for b in args.betas.split(",")]
        except ValueError:
            raise UsageError(f"--betas: expected comma-separated numbers, got {args.betas!r}") from None
    elif motions[0][1].betas is not None and body.num_betas:
        betas = motions[0][1].betas[:body.num_betas]
    if betas is not None and not body.num_betas:
        raise UsageError(f"--betas: {body.name} has no shape space (an SMPL --body has)")
    out = save_animation(motions, body, args.output, betas, inputs)
    frames = sum(m.num_frames for _, m in motions)
    print(f"wrote {out}: {len(motions)} animation{'s' if len(motions) > 1 else ''}, {frames} frames at "
          f"{motions[0][1].fps:g} fps on {body.name}")
    return 0


def _body(args):
    from avatar.body.model import BodyModel

    return BodyModel.default() if args.body == "default" else BodyModel.from_smpl(args.body)


def _mesh(args) -> int:
    from avatar.export import save_meshes
    from bridge.outputs import check_not_input

    check_not_input(args.out, [args.input, None if args.body == "default" else args.body])
    motion = _load(args)
    written = save_meshes(motion, _body(args), args.out, args.frame)
    where = written[0] if len(written) == 1 else f"{args.out} ({len(written)} frames)"
    print(f"wrote {where}")
    return 0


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


def _check_memory(flag: str, count: int, per_item: int) -> None:
    from bridge.errors import UsageError

    need, have = count * per_item, _available_memory()
    if have is not None and need > have:
        raise UsageError(f"{flag} {count}: needs about {need / 2**30:.1f} GiB, but {have / 2**30:.1f} GiB of "
                         "memory is available")


def _avatar(args):
    from avatar.model.default import build_default_avatar, default_gaussians
    from bridge.motion import MotionFormatError

    if getattr(args, "avatar", "default") != "default":
        from avatar.fit.train import FittedAvatar, load_avatar

        return FittedAvatar(load_avatar(args.avatar))
    if args.gaussians is None:
        args.gaussians = default_gaussians(args.size)
    if args.gaussians < 1000:
        raise MotionFormatError(f"--gaussians: expected at least 1000, got {args.gaussians}")
    _check_memory("--gaussians", args.gaussians, RENDER_BYTES_PER_GAUSSIAN)
    if getattr(args, "background", None) == "transparent" and Path(args.out).suffix:
        raise MotionFormatError("--background transparent needs PNG frames: give a folder as --out")
    return build_default_avatar(num_gaussians=args.gaussians)


def _render_to(args, motion, avatar) -> int:
    from avatar.render.motion import render_motion

    inputs = [getattr(args, "input", None), None if getattr(args, "avatar", "default") == "default" else args.avatar]
    frames = render_motion(motion, avatar, args.out, size=args.size, fps=args.fps, camera=args.camera,
                           background=args.background, floor=args.floor, exr=args.exr, inputs=inputs,
                           quality=args.quality)
    print(f"wrote {args.out}: {frames} frames at {args.fps:g} fps, {args.size}x{args.size}")
    return 0


def _render(args) -> int:
    from bridge.errors import UsageError

    if not args.grid and (args.samples or args.repetitions):
        raise UsageError("--samples and --repetitions choose a grid's tiles: add --grid (or use --sample N)")
    avatar = _avatar(args)
    if args.grid:
        return _render_grid(args, avatar)
    return _render_to(args, _load(args, avatar.body.arrays["rest_joints"]), avatar)


def _index_list(text, flag):
    """A comma-separated list of indices, or None for all."""
    from bridge.errors import UsageError

    if not text:
        return None
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UsageError(f"{flag}: expected numbers like 0,2,5, got {text!r}") from None


def _render_grid(args, avatar) -> int:
    from avatar.render.motion import mdm_grid, render_grid
    from bridge.errors import UsageError

    if args.exr:
        raise UsageError("--exr: a grid is written as a video, a contact sheet or PNG frames, without EXR")
    options = {"input_fps": args.input_fps} if args.input_fps else {}
    tiles, columns = mdm_grid(args.input, avatar.body.arrays["rest_joints"], _index_list(args.samples, "--samples"),
                              _index_list(args.repetitions, "--repetitions"), format=args.format, **options)
    inputs = [args.input, None if args.avatar == "default" else args.avatar]
    frames = render_grid(tiles, avatar, args.out, columns=columns, size=args.size, fps=args.fps, camera=args.camera,
                         background=args.background, floor=args.floor, inputs=inputs, quality=args.quality)
    rows = -(-len(tiles) // columns)
    print(f"wrote {args.out}: {len(tiles)} motions as {columns}x{rows} tiles of {args.size}x{args.size}, "
          f"{frames} frames at {args.fps:g} fps")
    return 0


def _batch(args) -> int:
    from avatar.batch import Options, plan, run_batch, summary
    from bridge.errors import UsageError

    if args.exr:
        raise UsageError("--exr: batch writes video, contact sheets or PNG frames; use render for EXR")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: expected at least 1, got {args.workers}")
    from avatar.render.motion import check_size

    check_size(args.size)
    if args.avatar != "default" and not Path(args.avatar).is_file():
        raise UsageError(f"--avatar {args.avatar}: no such file")
    jobs = plan(args.inputs, args.out, ext=args.ext, grid=args.grid)
    options = Options(avatar=args.avatar, size=args.size, fps=args.fps, camera=args.camera, floor=args.floor,
                      background=args.background, quality=args.quality, gaussians=args.gaussians)
    failed = run_batch(jobs, options, args.out, workers=args.workers, ray=args.ray, progress=sys.stderr.isatty())
    summary(failed)
    print(f"{len(jobs) - len(failed)} of {len(jobs)} jobs done in {args.out} (manifest: "
          f"{Path(args.out) / 'manifest.jsonl'}){f'; {len(failed)} failed' if failed else ''}")
    return 1 if failed else 0


def _view(args) -> int:
    from avatar.view import serve
    from bridge.errors import UsageError

    if not 1 <= args.port <= 65535:
        raise UsageError(f"--port: expected 1 to 65535, got {args.port}")
    if args.gaussians is not None and args.gaussians < 1000:
        raise UsageError(f"--gaussians: expected at least 1000, got {args.gaussians}")
    if args.avatar == "default":  # built when the avatar view or a video first needs it
        from avatar.body import BodyModel

        body, avatar = BodyModel.default(), (lambda: _avatar(args))
    else:
        avatar = _avatar(args)
        body = avatar.body
    serve(args.inputs, avatar=avatar, body=body, host=args.host, port=args.port, units=args.units, up=args.up)
    return 0


def _demo(args) -> int:
    from avatar.demo import procedural_walk

    code = _render_to(args, procedural_walk(seconds=4.0, fps=args.fps), _avatar(args))
    print("render your own motion with: motion2avatar render results.npy --out motion.webm --sample 0")
    return code


def _synth(args) -> int:
    from avatar.demo import procedural_walk
    from avatar.capture.synth import write_synthetic
    from bridge.formats import load_motion

    if args.frames < 1:
        from bridge.motion import MotionFormatError
        raise MotionFormatError(f"--frames: expected at least 1, got {args.frames}")
    motion = load_motion(args.motion) if args.motion else procedural_walk(seconds=args.frames / 15.0, fps=15.0)
    out = write_synthetic(args.output, motion, cameras=args.cameras, size=args.size, frames=args.frames,
                          clothing=not args.no_clothing)
    print(f"wrote {out}: {min(args.frames, motion.num_frames)} frames x {args.cameras} cameras at {args.size}x{args.size}")
    return 0


def _cam_list(text):
    return None if not text else [t.strip() for t in text.split(",") if t.strip()]


def _dataset(path, cams, frames_text, size, body, max_size=None):
    from avatar.capture.data import camera_keys, load_dataset
    from bridge.errors import UsageError
    from bridge.motion import MotionFormatError

    frames = None
    if frames_text:
        try:
            frames = slice(*[int(p) if p else None for p in frames_text.split(":")])
        except (ValueError, TypeError):
            raise MotionFormatError(f"--frames: expected a slice like 0:300:5, got {frames_text!r}") from None
        if frames.step is not None and frames.step < 1:
            raise UsageError(f"--frames: the step must be at least 1, got {frames_text!r}")
    if cams:
        cams = camera_keys(path, cams, "--cams")
    from avatar.render.motion import check_size

    if size is not None:
        check_size(size)
    return load_dataset(path, pelvis=body.arrays["rest_joints"][0], size=size, max_size=max_size, cameras=cams,
                        frames=frames)


def _fit(args) -> int:
    from avatar.body.model import BodyModel
    from avatar.fit.train import fit, save_curve_png
    from bridge.motion import MotionFormatError

    if args.iters < 1 or args.gaussians < 100:
        raise MotionFormatError("--iters and --gaussians must be at least 1 and 100")
    _check_memory("--gaussians", args.gaussians, FIT_BYTES_PER_GAUSSIAN)
    body = BodyModel.default() if args.body == "default" else BodyModel.from_smpl(args.body)
    ds = _dataset(args.data, _cam_list(args.train_cams), args.frames, args.size, body, max_size=FIT_MAX_SIZE)
    model = fit(ds, body, args.out, iterations=args.iters, num_gaussians=args.gaussians, resume=args.resume,
                dssim=args.dssim, model=args.model,
                body_source=args.body if args.body == "default" else str(Path(args.body).resolve()))
    curve = Path(str(args.out) + ".curve.png")
    save_curve_png(model.curve, curve)
    last = model.curve[-1] if model.curve else (0, float("nan"), float("nan"))
    print(f"wrote {args.out} ({len(ds.cameras)} cameras x {len(ds.frames)} frames, {last[0] + 1} iterations, "
          f"last PSNR {last[2]:.2f} dB) and {curve}")
    return 0


def _eval(args) -> int:
    from avatar.fit.evaluate import evaluate
    from avatar.fit.train import load_avatar

    model = load_avatar(args.avatar)
    ds = _dataset(args.data, _cam_list(args.cams), args.frames, args.size, model.body)
    print(json.dumps(evaluate(model, ds, frame_latent=None, save=args.save, progress=sys.stderr.isatty())))
    return 0


def _export_ply(args) -> int:
    from avatar.fit.train import export_ply, load_avatar
    from bridge.motion import MotionFormatError
    from bridge.outputs import check_file_target

    check_file_target(args.output, [args.avatar])
    model = load_avatar(args.avatar)
    if args.frame is not None and not 0 <= args.frame < len(model.training_poses):
        raise MotionFormatError(f"--frame {args.frame}: the avatar has training frames 0..{len(model.training_poses) - 1}")
    export_ply(model, args.output, args.frame)
    print(f"wrote {args.output}: {model.num_gaussians} Gaussians")
    return 0


# Thread settings per verb, beside OMP_WAIT_POLICY=PASSIVE for all (idle OpenMP workers sleep
# instead of spinning on the cores the rasterizer's threads need). Chosen with benchmarks/load.py,
# quiet and beside a busy process (benchmarks/RESULTS.md): PASSIVE alone suits fit; the renderers
# also run torch on one thread, which their few small torch ops do not miss.
THREADS = {"render": {"torch_threads": 1}, "demo": {"torch_threads": 1}, "eval": {"torch_threads": 1},
           "view": {"torch_threads": 1}}

# where the user pointed us at a place that cannot take the output (a read-only mount, a full
# disk, a name too long): their error to fix, not a bug, so one line and exit 2
_USER_OS_ERRORS = {errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.ENAMETOOLONG, errno.EISDIR, errno.ENOTDIR,
                   errno.ELOOP}


def main(argv: list[str] | None = None) -> int:
    if "torch" not in sys.modules:  # as a command: thread settings before torch loads (splat_cpu/_threads.py)
        from splat_cpu import configure_threads

        argv_ = sys.argv[1:] if argv is None else argv
        verb = next((a for a in argv_ if not a.startswith("-")), None)
        configure_threads(**THREADS.get(verb, {}))
    from bridge.errors import Interrupted, UserError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return 0
    previous = _raise_on_signals()
    try:
        with _quiet_libraries(args.verb):
            return args.run(args)
    except (UserError, FileNotFoundError, PermissionError) as e:
        print(f"motion2avatar {args.verb}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.errno not in _USER_OS_ERRORS:
            raise
        print(f"motion2avatar {args.verb}: error: {e.filename or ''}: cannot write or read there: "
              f"{os.strerror(e.errno)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"motion2avatar {args.verb}: interrupted; nothing partial was left", file=sys.stderr)
        return 130
    except Interrupted as e:
        print(f"motion2avatar {args.verb}: stopped by signal {e.signum}; nothing partial was left", file=sys.stderr)
        return 128 + e.signum
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def _quiet_libraries(verb: str):
    """What the tool says goes to stderr as one line per fact, prefixed like its errors: the
    library's notes (units and axes it inferred) through logging; numerical libraries'
    RuntimeWarnings (with their source lines) are not for users, whose bad input gets an error.
    Both as long as the verb runs (main may be called again in one process, as tests do)."""
    import logging
    import warnings

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"motion2avatar {verb}: %(message)s"))
    logger = logging.getLogger("motion2avatar")
    saved = logger.handlers[:], logger.propagate
    logger.handlers[:] = [handler]
    logger.propagate = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            yield
    finally:
        logger.handlers[:], logger.propagate = saved


def _raise_on_signals() -> dict:
    """SIGTERM (timeout, docker stop) and SIGHUP (a closed terminal) unwind like Ctrl-C, so
    temporaries are removed and a fit checkpoints; returns the handlers replaced."""
    from bridge.errors import interrupt

    previous = {}
    for signum in (signal.SIGTERM, signal.SIGHUP):
        try:
            previous[signum] = signal.signal(signum, interrupt)
        except ValueError:  # not the main thread: leave signals alone
            pass
    return previous


if __name__ == "__main__":
    sys.exit(main())
