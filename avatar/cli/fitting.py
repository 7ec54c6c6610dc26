"""Verbs of the fitted avatar: ``synth``, ``fit``, ``eval``, ``export-ply`` and ``export-poses``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from avatar.cli import options as opt

FIT_MAX_SIZE = 512  # fitting above the evaluation size costs time for little


def add_verbs(verbs) -> None:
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
    synth.set_defaults(run=cmd_synth)

    fit = verbs.add_parser(
        "fit", help="fit a Gaussian avatar to multi-view frames (ZJU-MoCap or 3DGS-Avatar layout)",
        description="Fit a Gaussian avatar to a multi-view dataset on the CPU: by default the lean "
                    "model (per-Gaussian colour and skinning weights started at the body's, shading by a "
                    "learned light that follows the pose; no networks), or 3DGS-Avatar's networks with "
                    "--model 3dgs-avatar. Writes AVATAR (.pt) with periodic atomic checkpoints and "
                    "AVATAR.curve.png; --resume continues an interrupted fit.")
    fit.add_argument("data", metavar="DATA", help="dataset folder (annots.npy or cam_params.json)")
    fit.add_argument("--out", required=True, metavar="AVATAR", help="avatar file to write (.pt)")
    opt.body_option(fit)
    fit.add_argument("--iters", type=int, default=1200,
                     help="iterations, each on 2 views of one frame (default 1200)")
    fit.add_argument("--size", type=int, help=f"image width used for fitting (default: the images' own, at "
                     f"most {FIT_MAX_SIZE})")
    fit.add_argument("--gaussians", type=int, default=20_000,
                     help="Gaussians at the start; densification may grow them to 3x (default 20000)")
    fit.add_argument("--model", choices=("lean", "3dgs-avatar"), default="lean",
                     help="lean: per-Gaussian colour and skinning, no networks (default); 3dgs-avatar: "
                          "skinning, non-rigid and colour networks as in 3DGS-Avatar")
    fit.add_argument("--train-cams", metavar="LIST", help="cameras to fit on, e.g. 1,7,13,19 (default all)")
    fit.add_argument("--frames", metavar="A:B:C", help="frames to fit on, a Python slice (default all)")
    fit.add_argument("--dssim", type=opt.weight, default=0.2, help="weight of the D-SSIM loss term (default 0.2)")
    fit.add_argument("--refine-poses", action=argparse.BooleanOptionalAction, default=True,
                     help="learn per-frame corrections of the given SMPL poses and root, held to them by a prior and "
                          "smooth over neighbouring frames; "
                          "export-poses writes the refined ones (default on)")
    fit.add_argument("--camera-colours", action=argparse.BooleanOptionalAction, default=False,
                     help="learn a gain and bias per camera and channel, neutral over the cameras, with two cameras "
                          "or more (default off: it measured 0.1-0.3 dB worse, benchmarks/RESULTS.md)")
    fit.add_argument("--refine-cameras", action=argparse.BooleanOptionalAction, default=None,
                     help="learn a small rotation and translation per camera (default: on with four cameras or more)")
    fit.add_argument("--robust-masks", action=argparse.BooleanOptionalAction, default=True,
                     help="let each camera's image against its background (the median of its frames where the "
                          "masks leave it uncovered) decide the masks' boundaries, trust the boundary band less, "
                          "and holes and stray pieces not at all (default on)")
    fit.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    fit.set_defaults(run=cmd_fit)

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
    ev.set_defaults(run=cmd_eval)

    ply = verbs.add_parser(
        "export-ply", help="write a fitted avatar as a standard 3DGS .ply",
        description="Write the avatar's Gaussians as the standard 3DGS .ply that splat viewers "
                    "open: canonical, or posed as training frame --frame.")
    ply.add_argument("avatar", metavar="AVATAR")
    ply.add_argument("output", metavar="OUT.ply")
    ply.add_argument("--frame", type=int, help="training frame to pose it in (default: canonical)")
    ply.set_defaults(run=cmd_export_ply)

    poses = verbs.add_parser(
        "export-poses", help="write the poses a fit refined as an AMASS .npz",
        description="Write the training frames' SMPL poses and root as the fit refined them (fit "
                    "--refine-poses, the default) as an AMASS .npz that convert, render and Blender's "
                    "importers read.")
    poses.add_argument("avatar", metavar="AVATAR")
    poses.add_argument("output", metavar="OUT.npz")
    poses.add_argument("--fps", type=opt.fps, default=30.0, help="the capture's frame rate (default 30)")
    poses.set_defaults(run=cmd_export_poses)


def cmd_synth(args) -> int:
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


def cmd_fit(args) -> int:
    from avatar.body.model import BodyModel
    from avatar.fit.train import fit, save_curve_png
    from bridge.motion import MotionFormatError

    if args.iters < 1 or args.gaussians < 100:
        raise MotionFormatError("--iters and --gaussians must be at least 1 and 100")
    opt.check_memory("--gaussians", args.gaussians, opt.FIT_BYTES_PER_GAUSSIAN)
    body = BodyModel.default() if args.body == "default" else BodyModel.from_smpl(args.body)
    ds = _dataset(args.data, _cam_list(args.train_cams), args.frames, args.size, body, max_size=FIT_MAX_SIZE)
    model = fit(ds, body, args.out, iterations=args.iters, num_gaussians=args.gaussians, resume=args.resume,
                dssim=args.dssim, model=args.model, refine_poses=args.refine_poses,
                camera_colours=args.camera_colours, refine_cameras=args.refine_cameras,
                robust_masks=args.robust_masks,
                body_source=args.body if args.body == "default" else str(Path(args.body).resolve()))
    curve = Path(str(args.out) + ".curve.png")
    save_curve_png(model.curve, curve)
    last = model.curve[-1] if model.curve else (0, float("nan"), float("nan"))
    print(f"wrote {args.out} ({len(ds.cameras)} cameras x {len(ds.frames)} frames, {last[0] + 1} iterations, "
          f"last PSNR {last[2]:.2f} dB) and {curve}")
    return 0


def cmd_eval(args) -> int:
    from avatar.fit.evaluate import evaluate
    from avatar.fit.train import load_avatar

    model = load_avatar(args.avatar)
    ds = _dataset(args.data, _cam_list(args.cams), args.frames, args.size, model.body)
    print(json.dumps(evaluate(model, ds, frame_latent=None, save=args.save, progress=sys.stderr.isatty())))
    return 0


def cmd_export_ply(args) -> int:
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


def cmd_export_poses(args) -> int:
    from avatar.fit.train import load_avatar
    from bridge.errors import UsageError
    from bridge.motion import Motion
    from bridge.outputs import check_file_target

    check_file_target(args.output, [args.avatar])
    model = load_avatar(args.avatar)
    if model.refined_poses is None:
        raise UsageError(f"{args.avatar}: holds no refined poses (it was fitted with --no-refine-poses, or by an "
                         "older version)")
    motion = Motion(poses=model.refined_poses, trans=model.refined_trans, fps=args.fps,
                    rest_joints=model.body.arrays["rest_joints"])
    motion.save(args.output)
    print(f"wrote {args.output}: {motion.num_frames} refined frames at {args.fps:g} fps")
    return 0
