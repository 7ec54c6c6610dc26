"""Exports that need a body: posed meshes per frame, ARAH / 3DGS-Avatar SMPL files, and animated,
skinned glTF (.glb) and FBX for Blender, Unity, Unreal and the web. Imports avatar.body and
bridge (FBX: Blender's Python module, `bpy`, in a separate process)."""

from avatar.export.meshes import MESH_FORMATS, save_arah_sequence, save_meshes

__all__ = ["MESH_FORMATS", "save_arah_sequence", "save_meshes"]
