"""Verbs on motion files: ``info``, ``convert`` and ``mesh``."""

from __future__ import annotations

import json
from pathlib import Path

from avatar.cli import options as opt


def add_verbs(verbs) -> None:
    info = verbs.add_parser("info", help="describe a motion file (format, frames, fps, samples, prompt)",
                            description="Describe a motion file: format, frames, fps, samples x repetitions, prompt.")
    info.add_argument("input", metavar="IN", help="motion file (.npy, .npz, .pkl, .bvh, .csv, .txt)")
    info.add_argument("--quality", action="store_true",
                      help="also measure the motion's flaws (of --sample/--repetition): foot skating ratio, "
                           "weighted foot sliding, floor penetration and floating, jitter")
    opt.motion_options(info)
    info.set_defaults(run=cmd_info)

    conv = verbs.add_parser(
        "convert", help="convert a motion to AMASS .npz, AIST++ .pkl, .bvh, or an animated .glb / .fbx",
        description="Read any supported motion (MDM results.npy, HumanML3D features, joint arrays, "
                    "6D rotations, AMASS, AIST++, BVH), solve SMPL poses where it holds only joint "
                    "positions, and write it by OUT's extension: .npz (AMASS), .pkl (AIST++), .bvh, or "
                    "an animated, skinned body: .glb (glTF 2.0, for Blender, Unity, Unreal, three.js) "
                    "or .fbx (through Blender: pip install 'motion2avatar[fbx]').")
    conv.add_argument("input", metavar="IN", help="motion file")
    conv.add_argument("output", metavar="OUT", help="output file: .npz, .pkl, .bvh, .glb or .fbx")
    opt.motion_options(conv)
    conv.add_argument("--fps", type=opt.fps, help="resample the output to this frame rate (default: keep the input's)")
    opt.body_option(conv)
    conv.add_argument("--betas", metavar="B0,B1,...", help=".glb/.fbx: shape coefficients of an SMPL --body "
                                                          "(default: the motion's own, else the mean shape)")
    conv.add_argument("--all", action="store_true", help=".glb/.fbx of an MDM results file: one animation per "
                                                         "(sample, repetition), named by its prompt, in one file")
    conv.add_argument("--character", metavar="CHAR.glb|CHAR.gltf|CHAR.vrm|CHAR.fbx",
                      help=".glb/.fbx: your own rigged humanoid animated by the motion instead of the body (its "
                           "mesh, materials, skin and nodes kept; bones mapped by a .vrm's humanoid extension, else "
                           "by their names, --map MAP.json over both; .fbx in or out through Blender)")
    conv.add_argument("--save-map", metavar="MAP.json", help="with --character: write the map of SMPL joints to "
                                                             "the character's bones that was used, for --map")
    opt.clean_option(conv)
    conv.set_defaults(run=cmd_convert)

    mesh = verbs.add_parser(
        "mesh", help="write posed body meshes of a motion (.obj, .ply, .glb, or a folder)",
        description="Pose a body with a motion and write meshes with trimesh: OUT with a mesh "
                    "extension (.obj, .ply, .glb) gets one frame (--frame, default 0); any other "
                    "OUT is a folder that gets every frame as %%06d.ply.")
    mesh.add_argument("input", metavar="MOTION", help="motion file")
    mesh.add_argument("--out", required=True, metavar="OUT", help="mesh file or folder")
    mesh.add_argument("--frame", type=int, help="frame index (default: 0 for a file, all for a folder)")
    opt.body_option(mesh)
    opt.motion_options(mesh)
    mesh.set_defaults(run=cmd_mesh)


def cmd_info(args) -> int:
    from bridge.formats import describe

    info = describe(args.input, **opt.load_options(args))
    if args.quality:
        from bridge.editing.quality import quality

        info["quality"] = quality(opt.load(args))
    print(json.dumps(info, indent=2))
    return 0


def cmd_convert(args) -> int:
    return convert(args)


def convert(args, edit=None, source=None) -> int:
    """Read IN, apply `edit` (a Motion -> Motion, as the `edit` verb gives) and write OUT by its
    extension, as `convert` does. `source(rest_joints)`, when given, makes the motion instead of
    reading IN (as `join` does; `rest_joints`: the body's skeleton for a body output, else None);
    `args.inputs` then lists the files OUT must not be. With a character, `--map` maps the
    character's bones (not the input's)."""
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
    if getattr(args, "character", None) and suffix not in (".glb", ".fbx"):
        raise UsageError(f"--character: the output {args.output} must be a .glb or .fbx (an animated character)")
    if getattr(args, "save_map", None) and not getattr(args, "character", None):
        raise UsageError("--save-map writes the map of a --character's bones: give --character")
    if animated:
        return _convert_animated(args, edit, source)
    motion = opt.load(args, on_body=None if args.body == "default" else opt.body(args)) if source is None else source(None)
    if edit is not None:
        motion = edit(motion)
    if args.fps:
        motion = motion.resample(args.fps)
    save_motion(motion, args.output, inputs=getattr(args, "inputs", [args.input]))
    print(f"wrote {args.output}: {motion.num_frames} frames at {motion.fps:g} fps"
          + (f" ('{motion.text}')" if motion.text else ""))
    return 0


def _convert_animated(args, edit=None, source=None) -> int:
    """MOTION -> .glb / .fbx: the motion (or with --all every MDM sample) on the body, or on a
    --character (whose bones --map then maps)."""
    character_map_file = getattr(args, "map", None) if getattr(args, "character", None) else None
    if character_map_file:
        args.map = None  # the character's map, not the input's
    from avatar.export.gltf import save_animation
    from bridge.errors import UsageError
    from bridge.formats import mdm_layout
    from bridge.outputs import check_file_target

    inputs = [*getattr(args, "inputs", [args.input]), None if args.body == "default" else args.body]
    check_file_target(args.output, inputs)  # before reading and solving
    if Path(args.output).exists():
        raise UsageError(f"{args.output}: exists; remove it or name another output")
    body = opt.body(args)
    rest = body.arrays["rest_joints"]
    layout = mdm_layout(args.input) if args.all else None
    if args.all and layout is None:
        raise UsageError(f"--all: {args.input} is not an MDM results file")
    picks = [(args.sample, args.repetition)] if layout is None else [
        (s, r) for r in range(layout[1]) for s in range(layout[0])]
    motions = []
    for s, r in picks:
        args.sample, args.repetition = s, r
        m = opt.load(args, rest, body) if source is None else source(rest)
        if edit is not None:
            m = edit(m)
        if args.fps:
            m = m.resample(args.fps)
        name = m.text or Path(getattr(args, "inputs", [args.input])[0]).stem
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
    if getattr(args, "character", None):
        from avatar.export.character import load_character, map_json, save_on_character
        from bridge.skeleton_map import load_map

        char = load_character(args.character)
        char.bone_map = load_map(character_map_file) if character_map_file else None
        if args.save_map:
            import json

            from bridge.outputs import atomic_output

            with atomic_output(Path(args.save_map), [args.character, *inputs]) as tmp:
                tmp.write_text(json.dumps(map_json(char), indent=1) + "\n")
        out = save_on_character(motions, char, args.output, inputs)
        print(f"wrote {out}: {len(motions)} animation{'s' if len(motions) > 1 else ''} on {Path(args.character).name}")
        return 0
    out = save_animation(motions, body, args.output, betas, inputs)
    frames = sum(m.num_frames for _, m in motions)
    print(f"wrote {out}: {len(motions)} animation{'s' if len(motions) > 1 else ''}, {frames} frames at "
          f"{motions[0][1].fps:g} fps on {body.name}")
    return 0


def cmd_mesh(args) -> int:
    from avatar.export import save_meshes
    from bridge.outputs import check_not_input

    check_not_input(args.out, [args.input, None if args.body == "default" else args.body])
    body = opt.body(args)
    motion = opt.load(args, body.arrays["rest_joints"])  # solved on the body, as render and .glb are
    written = save_meshes(motion, body, args.out, args.frame)
    where = written[0] if len(written) == 1 else f"{args.out} ({len(written)} frames)"
    print(f"wrote {where}")
    return 0
