"""A motion on the user's own rigged humanoid: a .glb character, its mesh, materials, textures,
skin and nodes kept as they are, with one animation per motion added.

1. The character: its skin's joints, their rest pose (the nodes' own translation, rotation and
   scale), and which joint is which SMPL joint: a .vrm file's own humanoid extension (VRM 1.0's
   VRMC_vrm, or 0.x's VRM, whose characters face -Z), else by the bones' names
   (:func:`bridge.skeleton_map.match`: Mixamo, Unity/VRM names, the Unreal mannequin, Rigify,
   Character Creator, or name fragments).
2. Rotations, relative to both rest poses. A mapped bone's world rotation is the SMPL joint's
   world rotation times the bone's own rest world rotation, after the smallest rotation that
   turns the bone's rest direction onto SMPL's for that joint, so that an A-posed arm is not
   lowered twice and the bone keeps its roll. SMPL's three spine joints are spread over a
   spine of another length. Bones the motion does not move keep their rest rotation relative
   to their parents.
3. The hips: their way across the floor scaled by the ratio of the two legs' lengths, their
   height above the floor likewise, on the character's own floor (the lowest point of its mesh
   at rest).

Characters face +Z with Y up, as glTF's own convention and SMPL's agree (VRM 0.x's -Z: the
motion is turned half a turn for them).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bridge.errors import UsageError
from bridge.motion import Motion
from bridge.outputs import atomic_output, check_file_target
from bridge.rotations import axis_angle_to_matrix, matrix_to_quat, quat_to_matrix
from bridge.skeleton import forward_kinematics

from avatar.export.gltf import _Buffer, accessor, add_animation, glb_bytes, read_glb, read_gltf

__all__ = ["Character", "load_character", "retarget", "save_on_character"]

log = logging.getLogger("motion2avatar")
# SMPL's bone that orients each joint: the joint and the child it points at
_CHILD = {0: 3, 1: 4, 2: 5, 3: 6, 4: 7, 5: 8, 6: 9, 7: 10, 8: 11, 9: 12, 12: 15, 13: 16, 14: 17, 16: 18, 17: 19,
          18: 20, 19: 21, 20: 22, 21: 23}
_INCOMING = {15: 12, 22: 20, 23: 21, 10: 7, 11: 8}  # end joints: oriented by the bone into them


def _trs(node: dict):
    """(translation (3,), rotation (3, 3), scale (3,)) of a glTF node."""
    if "matrix" in node:
        M = np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
        S = np.linalg.norm(M[:3, :3], axis=0)
        return M[:3, 3].copy(), M[:3, :3] / S, S
    q = node.get("rotation", [0.0, 0.0, 0.0, 1.0])  # x, y, z, w
    return (np.array(node.get("translation", [0.0, 0.0, 0.0]), dtype=np.float64),
            quat_to_matrix(np.array([q[3], q[0], q[1], q[2]], dtype=np.float64)),
            np.array(node.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64))


@dataclass
class Character:
    """A .glb character: its document and binary chunk, and of its skin's joints (node indices
    `joints`) their names, parents, rest world matrices (4, 4) and rest world rotations."""

    path: Path
    doc: dict
    binary: bytes
    joints: list
    names: list
    parent: dict  # node -> parent node (every node)
    world: dict  # node -> rest world matrix
    rotation: dict  # node -> rest world rotation (3, 3), scale removed
    floor: float  # the lowest point of its skinned mesh at rest, world height
    humanoid: dict | None = None  # a VRM file's own map: {SMPL joint name: node}
    faces_minus_z: bool = False  # VRM 0.x characters face -Z
    bone_map: dict | None = None  # the user's --map: {SMPL joint name: bone name}, over everything


# VRM's humanoid bones (0.x and 1.0 name them alike) as SMPL joints. Its spine, chest and
# upperChest are SMPL's three only when all three are there; otherwise SMPL's are spread.
VRM_BONES = {"hips": "pelvis", "neck": "neck", "head": "head"}
for _side in ("left", "right"):
    VRM_BONES.update({f"{_side}UpperLeg": f"{_side}_hip", f"{_side}LowerLeg": f"{_side}_knee",
                      f"{_side}Foot": f"{_side}_ankle", f"{_side}Toes": f"{_side}_foot",
                      f"{_side}Shoulder": f"{_side}_collar", f"{_side}UpperArm": f"{_side}_shoulder",
                      f"{_side}LowerArm": f"{_side}_elbow", f"{_side}Hand": f"{_side}_wrist"})


def _vrm_humanoid(doc: dict):
    """({SMPL joint name: node}, faces -Z) from a VRM file's humanoid extension, or (None, False)."""
    ext = doc.get("extensions", {})
    if "VRMC_vrm" in ext:  # VRM 1.0: {bone: {"node": i}}, facing +Z
        bones = {k: v["node"] for k, v in ext["VRMC_vrm"].get("humanoid", {}).get("humanBones", {}).items()}
        minus_z = False
    elif "VRM" in ext:  # VRM 0.x: [{"bone": name, "node": i}], facing -Z
        bones = {b["bone"]: b["node"] for b in ext["VRM"].get("humanoid", {}).get("humanBones", [])}
        minus_z = True
    else:
        return None, False
    out = {VRM_BONES[k]: n for k, n in bones.items() if k in VRM_BONES}
    if all(k in bones for k in ("spine", "chest", "upperChest")):
        out.update(spine1=bones["spine"], spine2=bones["chest"], spine3=bones["upperChest"])
    return out, minus_z


def load_character(path) -> Character:
    """Read a rigged humanoid .glb (the first skin): UsageError naming the file otherwise."""
    path = Path(path)
    if path.suffix.lower() == ".fbx":  # through Blender's importer, as .glb
        import tempfile

        from avatar.export.fbx import fbx_to_glb

        with tempfile.TemporaryDirectory() as tmp:
            glb = Path(tmp) / (path.stem + ".glb")
            fbx_to_glb(path, glb)
            char = load_character(glb)
        char.path = path
        return char
    suffix = path.suffix.lower()
    if suffix not in (".glb", ".gltf", ".vrm"):
        raise UsageError(f"--character {path}: expected a .glb, .gltf, .vrm or .fbx character")
    try:
        doc, binary = read_gltf(path) if suffix == ".gltf" else read_glb(path)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UsageError(f"--character {path}: cannot be read as {suffix} ({e})") from None
    if not doc.get("skins"):
        raise UsageError(f"--character {path}: has no skin (a rigged character has one)")
    nodes = doc.get("nodes", [])
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    world, rotation = {}, {}

    def resolve(i):
        if i in world:
            return
        t, R, S = _trs(nodes[i])
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R * S, t
        Rw = R
        if i in parent:
            resolve(parent[i])
            M, Rw = world[parent[i]] @ M, rotation[parent[i]] @ R
        world[i], rotation[i] = M, Rw

    for i in range(len(nodes)):
        resolve(i)
    joints = list(doc["skins"][0]["joints"])
    names = [nodes[j].get("name", f"node{j}") for j in joints]
    floor = _rest_floor(doc, binary, world)
    humanoid, minus_z = _vrm_humanoid(doc)
    return Character(path, doc, binary, joints, names, parent, world, rotation, floor, humanoid, minus_z)


def _rest_floor(doc, binary, world) -> float:
    """The lowest point of the meshes at rest, in world height: a skinned mesh's vertices taken
    by its skin at rest (each joint's rest world matrix times its inverse bind matrix), as a
    viewer shows the character before any animation."""
    lows = []
    for i, node in enumerate(doc["nodes"]):
        if "mesh" not in node:
            continue
        for prim in doc["meshes"][node["mesh"]]["primitives"]:
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                continue
            v = accessor(doc, binary, attrs["POSITION"]).astype(np.float64)
            if "skin" in node and "JOINTS_0" in attrs and "WEIGHTS_0" in attrs:
                skin = doc["skins"][node["skin"]]
                ibm = (accessor(doc, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
                       if "inverseBindMatrices" in skin else np.tile(np.eye(4), (len(skin["joints"]), 1, 1)))
                mats = np.stack([world[j] for j in skin["joints"]]) @ ibm
                idx = accessor(doc, binary, attrs["JOINTS_0"]).astype(np.int64)
                w = accessor(doc, binary, attrs["WEIGHTS_0"]).astype(np.float64)
                if np.issubdtype(w.dtype, np.integer):
                    w = w / np.iinfo(w.dtype).max
                M = np.einsum("vk,vkrc->vrc", w / np.maximum(w.sum(1, keepdims=True), 1e-12), mats[idx])
                lows.append(float((np.einsum("vrc,vc->vr", M[:, :3, :3], v) + M[:, :3, 3])[:, 1].min()))
            else:
                M = world[i]
                lows.append(float((v @ M[:3, :3].T + M[:3, 3])[:, 1].min()))
    if not lows:
        raise UsageError("--character: has no mesh to put on the floor")
    return min(lows)


def _skin_parents(char: Character) -> list:
    index = {n: k for k, n in enumerate(char.joints)}
    out = []
    for n in char.joints:
        p = char.parent.get(n)
        while p is not None and p not in index:
            p = char.parent.get(p)
        out.append(-1 if p is None else index[p])
    return out


def _min_rotation(a, b) -> np.ndarray:
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    return axis_angle_to_matrix(axis / max(s, 1e-300) * np.arctan2(s, a @ b))


def character_map(char: Character):
    """The character's :class:`~bridge.skeleton_map.SkeletonMap` (bone indices into its skin's
    joints): a VRM file's own humanoid map, else found by the bones' names; the user's --map
    over either."""
    from bridge.skeleton_map import match

    overrides = {}
    if char.humanoid:  # a VRM file names its own bones
        overrides = {j: char.doc["nodes"][n].get("name", f"node{n}") for j, n in char.humanoid.items()}
    overrides.update(char.bone_map or {})
    smap = match(char.names, _skin_parents(char), overrides=overrides or None, source=f"--character {char.path}",
                 auto=not char.humanoid)
    if char.humanoid:
        smap.convention = "VRM humanoid"
    return smap


def map_json(char: Character) -> dict:
    """{SMPL joint name: bone name} of the map used (for --save-map; SMPL's spine joints spread
    over a spine of another length are not listed)."""
    from bridge.skeleton import JOINT_NAMES

    smap = character_map(char)
    return {JOINT_NAMES[j]: char.names[k] for j, k in sorted(smap.bones.items())}


def retarget(motion: Motion, char: Character):
    """({node: local rotations (T, 3, 3)} for every skin joint, the hips' node, its local
    translations (T, 3), and a sentence on the mapping), as the module docstring describes."""
    from bridge.editing.quality import floor_height

    smap = character_map(char)
    if char.faces_minus_z:  # turn the motion to face the character's way
        from bridge.motion import change_frame

        motion = change_frame(motion, np.diag([-1.0, 1.0, -1.0]))
    b = {j: char.joints[k] for j, k in smap.bones.items()}
    spread, next_in_chain = {}, {}
    if smap.spine:  # SMPL's spine joints spread over the character's own chain
        chain = [char.joints[k] for k in smap.spine]
        inner = chain[1:-1]
        spread = {node: (3, 6, 9)[min(2, i * 3 // max(len(inner), 1))] for i, node in enumerate(inner)}
        next_in_chain = dict(zip(chain[:-1], chain[1:]))
    R = axis_angle_to_matrix(motion.poses)
    G, P = forward_kinematics(R, motion.skeleton, motion.trans)
    rest_pos = {n: char.world[n][:3, 3] for n in char.joints}
    smpl = motion.skeleton  # the rest the motion's rotations are relative to
    driven = {node: j for j, node in b.items()}
    driven.update(spread)

    def align(node, j):
        """The smallest rotation taking the bone's rest direction onto SMPL's for joint j."""
        kids = [c for c in char.joints if char.parent.get(c) == node]
        if j in _CHILD:
            child = next_in_chain.get(node, b.get(_CHILD[j]))
            child = child if child is not None else (kids[0] if kids else None)
            if child is not None and np.linalg.norm(rest_pos[child] - rest_pos[node]) > 1e-9:
                return _min_rotation(rest_pos[child] - rest_pos[node], smpl[_CHILD[j]] - smpl[j])
        if j in _INCOMING and char.parent.get(node) is not None:
            p = char.parent[node]
            if np.linalg.norm(rest_pos[node] - char.world[p][:3, 3]) > 1e-9:
                return _min_rotation(rest_pos[node] - char.world[p][:3, 3], smpl[j] - smpl[_INCOMING[j]])
        return np.eye(3)

    T = motion.num_frames
    world_rot, local = {}, {}
    for node in sorted(char.joints, key=lambda n: _depth(char, n)):
        p = char.parent.get(node)
        parent_world = world_rot[p] if p in world_rot else np.broadcast_to(
            char.rotation[p] if p is not None else np.eye(3), (T, 3, 3))
        if node in driven:
            j = driven[node]
            world_rot[node] = G[:, j] @ (align(node, j) @ char.rotation[node])
        else:
            _, Rl, _ = _trs(char.doc["nodes"][node])
            world_rot[node] = parent_world @ Rl
        local[node] = np.swapaxes(parent_world, -1, -2) @ world_rot[node]
    # 3. The hips.
    hips = b[0]
    char_leg = sum(np.linalg.norm(rest_pos[b[c]] - rest_pos[b[a]]) for a, c in ((1, 4), (4, 7)))
    smpl_leg = sum(np.linalg.norm(motion.skeleton[c] - motion.skeleton[a]) for a, c in ((1, 4), (4, 7)))
    ratio = char_leg / smpl_leg
    world_hips = np.empty((T, 3))
    world_hips[:, [0, 2]] = rest_pos[hips][[0, 2]] + ratio * (P[:, 0, [0, 2]] - P[0, 0, [0, 2]])
    world_hips[:, 1] = char.floor + ratio * (P[:, 0, 1] - floor_height(P))
    hp = char.parent.get(hips)
    M = char.world[hp] if hp is not None else np.eye(4)
    translation = (np.c_[world_hips, np.ones(T)] @ np.linalg.inv(M).T)[:, :3]
    placed = sum(1 for n in char.joints if n in driven)
    note = f"{smap.describe()}; {placed} of the character's {len(char.joints)} joints animated"
    return local, hips, translation, note


def _depth(char: Character, node: int) -> int:
    d, p = 0, char.parent.get(node)
    while p is not None:
        d, p = d + 1, char.parent.get(p)
    return d


def save_on_character(motions: list[tuple[str, Motion]], char: Character, out, inputs=()) -> Path:
    """Write the character with one animation per named motion added (LINEAR rotation channels
    for every skin joint, the hips' translation), every other part of the file as it was:
    .glb, or .fbx through Blender (`avatar.export.fbx`)."""
    out = Path(out)
    if out.suffix.lower() == ".fbx":
        import shutil
        import tempfile

        from avatar.export.fbx import blender_python, glb_to_fbx

        blender_python()
        check_file_target(out, [*inputs, str(char.path)])
        with tempfile.TemporaryDirectory(prefix="m2a-fbx-") as work:
            glb = save_on_character(motions, char, Path(work) / "character.glb")
            glb_to_fbx(glb, Path(work) / "character.fbx", motions[0][1].fps)
            with atomic_output(out, [*inputs, str(char.path)]) as tmp:
                shutil.copyfile(Path(work) / "character.fbx", tmp)
        return out
    check_file_target(out, [*inputs, str(char.path)])
    doc = dict(char.doc)
    # glTF animates only nodes given by translation, rotation and scale: a joint given by a
    # matrix is rewritten as the same three
    doc["nodes"] = [dict(n) for n in doc["nodes"]]
    for j in char.joints:
        if "matrix" in doc["nodes"][j]:
            t, R, S = _trs(doc["nodes"][j])
            q = matrix_to_quat(R)
            del doc["nodes"][j]["matrix"]
            doc["nodes"][j].update(translation=[float(v) for v in t], scale=[float(v) for v in S],
                                   rotation=[float(q[1]), float(q[2]), float(q[3]), float(q[0])])
    buf = _Buffer(char.binary, doc.get("bufferViews", []), doc.get("accessors", []))
    animations = [dict(a) for a in doc.get("animations", [])]
    for k, (name, motion) in enumerate(motions):
        local, hips, translation, note = retarget(motion, char)
        if k == 0:
            log.warning(f"--character {char.path.name}: {note}")
        rotations = {node: matrix_to_quat(Rl) for node, Rl in local.items()}
        animations.append(add_animation(buf, name, motion.fps, rotations, hips, translation))
    doc.update(animations=animations, bufferViews=buf.views, accessors=buf.accessors)
    doc["buffers"] = [dict(doc["buffers"][0], byteLength=buf.length)] + doc["buffers"][1:]
    with atomic_output(out, [*inputs, str(char.path)]) as tmp:
        tmp.write_bytes(glb_bytes(doc, b"".join(buf.parts)))
    return out
