"""FBX through Blender: our .glb imported by Blender's own glTF importer, written by its FBX
exporter with the settings Unity, Unreal and Mixamo read (an armature, baked animation, no leaf
bones, Y up / −Z forward as FBX's axes are converted from Blender's).

Blender runs as a Python module (PyPI's `bpy`, the optional extra `motion2avatar[fbx]`) in a
separate process, so its start-up, its global state and its own numpy never touch this one:
`MOTION2AVATAR_BLENDER_PYTHON` names the interpreter that has `bpy` (bpy 5.0 wants Python 3.11
and numpy < 2, so it often lives in a virtual environment of its own); by default, this one.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

from bridge.errors import UsageError

ENV = "MOTION2AVATAR_BLENDER_PYTHON"
INSTALL = "pip install 'motion2avatar[fbx]'"

# Run inside Blender's Python: argv = [glb, fbx, fps]. Sets the scene's frame rate to the
# motion's before importing, so keys land on whole frames, and bakes every action.
SCRIPT = r"""
import sys, bpy
glb, fbx, fps = sys.argv[1], sys.argv[2], float(sys.argv[3])
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = max(1, round(fps)), max(1, round(fps)) / fps
bpy.ops.import_scene.gltf(filepath=glb)
arm = next(o for o in scene.objects if o.type == "ARMATURE")
action = arm.animation_data.action if arm.animation_data else None
if action is not None:
    first, last = (int(round(v)) for v in action.frame_range)
    scene.frame_start, scene.frame_end = first, last
# the armature and the skinned body only (the importer adds a mesh for its bones' display shapes)
for o in scene.objects:
    o.select_set(o == arm or (o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)))
bpy.ops.export_scene.fbx(filepath=fbx, use_selection=True, object_types={"ARMATURE", "MESH"},
                         add_leaf_bones=False, bake_anim=True, bake_anim_use_all_actions=True,
                         bake_anim_use_nla_strips=False, bake_anim_simplify_factor=0.0,
                         primary_bone_axis="Y", secondary_bone_axis="X", axis_forward="-Z", axis_up="Y",
                         apply_scale_options="FBX_SCALE_ALL", mesh_smooth_type="FACE", use_armature_deform_only=True)
"""


def blender_python() -> str:
    """The interpreter that has `bpy`: $MOTION2AVATAR_BLENDER_PYTHON, or this one; else a
    UsageError naming the extra to install."""
    exe = os.environ.get(ENV)
    if exe:
        if not Path(exe).exists():
            raise UsageError(f"{ENV}={exe}: no such interpreter")
        return exe
    if importlib.util.find_spec("bpy") is None:
        raise UsageError(f".fbx needs Blender's Python module: {INSTALL} (or set {ENV} to a Python that has bpy)")
    return sys.executable


def glb_to_fbx(glb: Path, fbx: Path, fps: float) -> None:
    """Convert through Blender; a failure there is reported with Blender's last line."""
    exe = blender_python()
    r = subprocess.run([exe, "-c", SCRIPT, str(glb), str(fbx), repr(float(fps))], capture_output=True, text=True)
    if r.returncode != 0 or not fbx.exists():
        last = (r.stderr.strip() or r.stdout.strip() or "no output").splitlines()[-1]
        raise RuntimeError(f"Blender could not write {fbx.name}: {last}")


# Run inside Blender's Python: argv = [fbx, glb]. A character read by Blender's FBX importer and
# written by its glTF exporter (the mesh, its skin and materials; its own animations left out).
FROM_FBX = r"""
import sys, bpy
fbx, glb = sys.argv[1], sys.argv[2]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.fbx(filepath=fbx)
if not any(o.type == "ARMATURE" for o in bpy.context.scene.objects):
    raise SystemExit("no armature in the file")
bpy.ops.export_scene.gltf(filepath=glb, export_format="GLB", export_animations=False, export_yup=True)
"""


def fbx_to_glb(fbx: Path, glb: Path) -> None:
    """A rigged .fbx character as .glb, through Blender's importer and exporter."""
    exe = blender_python()
    r = subprocess.run([exe, "-c", FROM_FBX, str(fbx), str(glb)], capture_output=True, text=True)
    if r.returncode != 0 or not glb.exists():
        last = (r.stderr.strip() or r.stdout.strip() or "no output").splitlines()[-1]
        raise UsageError(f"--character {fbx}: Blender could not read it as a rigged character: {last}")
