"""Verbs that draw motions: ``render``, ``batch``, ``view`` and ``demo``."""

from __future__ import annotations

import sys
from pathlib import Path

from avatar.cli import options as opt


def add_verbs(verbs) -> None:
    render = verbs.add_parser(
        "render", help="render a motion on an avatar to .mp4, .webm or PNG frames",
        description="Render any motion this tool reads on a Gaussian avatar, on the CPU. OUT by "
                    "extension: .mp4 (H.264), .webm (VP9), .png (a contact sheet "
                    "of 8 frames), or a folder of PNG frames with alpha (add --exr for EXR frames: "
                    "linear premultiplied RGBA + Z depth).")
    render.add_argument("input", metavar="MOTION", help="motion file")
    render.add_argument("--out", required=True, metavar="OUT", help=".mp4, .webm, .png or a folder")
    opt.avatar_option(render)
    opt.render_options(render)
    render.add_argument("--grid", action="store_true",
                        help="an MDM results file: every sample x repetition (or those of --samples and "
                             "--repetitions) as captioned tiles of one output")
    render.add_argument("--samples", metavar="LIST", help="with --grid: samples to show, e.g. 0,2,5 (default all)")
    render.add_argument("--repetitions", metavar="LIST", help="with --grid: repetitions to show (default all)")
    opt.motion_options(render)
    opt.clean_option(render)
    render.set_defaults(run=cmd_render)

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
    opt.avatar_option(batch)
    batch.add_argument("--grid", action="store_true", help="one captioned grid per MDM results file")
    batch.add_argument("--character", metavar="CHAR.glb|CHAR.gltf|CHAR.vrm",
                       help="with --ext .glb: your own rigged humanoid animated by each motion (see convert)")
    batch.add_argument("--workers", type=int, metavar="N",
                       help="local processes (default: one per CPU, which measured best); with --ray, actors "
                            "(default: one per CPU of the cluster)")
    batch.add_argument("--ray", metavar="auto|ADDRESS",
                       help="run on Ray: auto joins a running cluster or starts a local one; ADDRESS joins "
                            "that cluster (pip install 'motion2avatar[ray]')")
    opt.render_options(batch)
    opt.clean_option(batch)
    batch.set_defaults(run=cmd_batch)

    view = verbs.add_parser(
        "view", help="look at motions in a browser: play, scrub, compare samples, render the one you keep",
        description="Start a local web viewer (viser) of one or more motions and serve until Ctrl-C. "
                    "It shows each motion as the body's skinned mesh posed in the browser, or with "
                    "'Avatar view' the avatar as our renderer draws it from your camera; play, scrub, "
                    "speed, loop, an MDM sample picker and 'All samples' side by side, camera presets, "
                    "and 'Render video' to download the selection as .mp4. On a remote machine: "
                    "ssh -L 8080:127.0.0.1:8080 HOST, then open http://127.0.0.1:8080.")
    view.add_argument("inputs", nargs="+", metavar="MOTION", help="motion files (MDM results: every sample)")
    opt.avatar_option(view)
    view.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    view.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    view.add_argument("--gaussians", type=int, help="Gaussians on the default avatar (default 30000)")
    view.add_argument("--character", metavar="CHAR.glb|CHAR.gltf|CHAR.vrm|CHAR.fbx",
                      help="show your own rigged humanoid's skinned mesh (in one colour, no textures) animated by "
                           "each motion, as convert --character writes it; 'Avatar view' still shows the avatar")
    opt.reading_options(view)
    opt.clean_option(view)
    view.set_defaults(run=cmd_view, size=512)

    demo = verbs.add_parser(
        "demo", help="render a built-in walk on the default avatar",
        description="Render a built-in procedural walk (arm swing and a turn) on the default "
                    "avatar, to check the installation and see what render produces.")
    demo.add_argument("--out", default="demo.webm", metavar="OUT", help="output (default demo.webm)")
    opt.render_options(demo)
    demo.set_defaults(run=cmd_demo)


def _render_to(args, motion, avatar) -> int:
    from avatar.render.motion import render_motion

    inputs = [getattr(args, "input", None), None if getattr(args, "avatar", "default") == "default" else args.avatar]
    frames = render_motion(motion, avatar, args.out, size=args.size, fps=args.fps, camera=args.camera,
                           background=args.background, floor=args.floor, exr=args.exr, inputs=inputs,
                           quality=args.quality)
    print(f"wrote {args.out}: {frames} frames at {args.fps:g} fps, {args.size}x{args.size}")
    return 0


def cmd_render(args) -> int:
    from bridge.errors import UsageError

    if not args.grid and (args.samples or args.repetitions):
        raise UsageError("--samples and --repetitions choose a grid's tiles: add --grid (or use --sample N)")
    avatar = opt.avatar(args)
    if args.grid:
        return _render_grid(args, avatar)
    return _render_to(args, opt.load(args, avatar.body.arrays["rest_joints"], avatar.body), avatar)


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
                              _index_list(args.repetitions, "--repetitions"), format=args.format,
                              prepare=(lambda m: opt.cleaned(m, avatar.body)) if args.clean else None, **options)
    inputs = [args.input, None if args.avatar == "default" else args.avatar]
    frames = render_grid(tiles, avatar, args.out, columns=columns, size=args.size, fps=args.fps, camera=args.camera,
                         background=args.background, floor=args.floor, inputs=inputs, quality=args.quality)
    rows = -(-len(tiles) // columns)
    print(f"wrote {args.out}: {len(tiles)} motions as {columns}x{rows} tiles of {args.size}x{args.size}, "
          f"{frames} frames at {args.fps:g} fps")
    return 0


def cmd_batch(args) -> int:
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
    if args.character:
        if args.ext != ".glb":
            raise UsageError(f"--character goes with --ext .glb (the character is written as glTF), not {args.ext}")
        from avatar.export.character import load_character

        load_character(args.character)  # a bad character is the user's error before any job
    jobs = plan(args.inputs, args.out, ext=args.ext, grid=args.grid)
    options = Options(avatar=args.avatar, size=args.size, fps=args.fps, camera=args.camera, floor=args.floor,
                      background=args.background, quality=args.quality, gaussians=args.gaussians,
                      character=args.character, clean=args.clean)
    failed = run_batch(jobs, options, args.out, workers=args.workers, ray=args.ray, progress=sys.stderr.isatty())
    summary(failed)
    print(f"{len(jobs) - len(failed)} of {len(jobs)} jobs done in {args.out} (manifest: "
          f"{Path(args.out) / 'manifest.jsonl'}){f'; {len(failed)} failed' if failed else ''}")
    return 1 if failed else 0


def cmd_view(args) -> int:
    from avatar.view import serve
    from bridge.errors import UsageError

    if not 1 <= args.port <= 65535:
        raise UsageError(f"--port: expected 1 to 65535, got {args.port}")
    if args.gaussians is not None and args.gaussians < 1000:
        raise UsageError(f"--gaussians: expected at least 1000, got {args.gaussians}")
    if args.avatar == "default":  # built when the avatar view or a video first needs it
        from avatar.body import BodyModel

        body, avatar = BodyModel.default(), (lambda: opt.avatar(args))
    else:
        avatar = opt.avatar(args)
        body = avatar.body
    character = None
    if args.character:
        from avatar.export.character import load_character

        character = load_character(args.character)
    serve(args.inputs, avatar=avatar, body=body, host=args.host, port=args.port, character=character,
          prepare=(lambda m: opt.cleaned(m, body)) if args.clean else None, **opt.load_options(args))
    return 0


def cmd_demo(args) -> int:
    from avatar.demo import procedural_walk

    code = _render_to(args, procedural_walk(seconds=4.0, fps=args.fps), opt.avatar(args))
    print("render your own motion with: motion2avatar render results.npy --out motion.webm --sample 0")
    return code
