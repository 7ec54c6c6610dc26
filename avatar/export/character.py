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
4. The feet: where the motion's feet are down (:func:`motion_contacts`), the character's
   ankles and balls of the feet are held at one point each on its floor, at their rest
   heights, by two-bone leg IK (bridge.editing.clean's), the toes bent back rather than into
   the floor as the heel lifts. The part of the feet's corrections that they share goes to the
   hips (:func:`_shared_correction`), which turns no bone, so the legs bend only for the rest;
   the hips also move where a leg cannot reach, and a foot whose mesh would go through the
   floor is raised by that much (exactly while it is held, so that its sole rests on the floor).
5. Nothing below the floor: the hips raised wherever the skinned mesh would go through it.

The character's own axes come from its rest skeleton (:func:`_frame`: up from the hips to the
neck, left from hip to hip, snapped to the nearest axes): glTF's and SMPL's Y up, +Z forward,
a VRM 0.x's -Z, or a Blender rig exported standing on Z; the motion is turned into them, and
every bone's rest direction is aligned in them, so that its roll is the same whichever way the
character stands.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge.errors import UsageError
from bridge.ik import rotation_between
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
    rest_points: np.ndarray  # (N, 3) its meshes' vertices at rest (skinned), world
    humanoid: dict | None = None  # a VRM file's own map: {SMPL joint name: node}
    bone_map: dict | None = None  # the user's --map: {SMPL joint name: bone name}, over everything
    derived: dict = field(default_factory=dict, repr=False)  # _derived's, for the bone_map it was made with


# VRM's humanoid bones (0.x and 1.0 name them alike) as SMPL joints. Its spine, chest and
# upperChest are SMPL's three only when all three are there; otherwise SMPL's are spread.
VRM_BONES = {"hips": "pelvis", "neck": "neck", "head": "head"}
for _side in ("left", "right"):
    VRM_BONES.update({f"{_side}UpperLeg": f"{_side}_hip", f"{_side}LowerLeg": f"{_side}_knee",
                      f"{_side}Foot": f"{_side}_ankle", f"{_side}Toes": f"{_side}_foot",
                      f"{_side}Shoulder": f"{_side}_collar", f"{_side}UpperArm": f"{_side}_shoulder",
                      f"{_side}LowerArm": f"{_side}_elbow", f"{_side}Hand": f"{_side}_wrist"})


def _vrm_humanoid(doc: dict):
    """{SMPL joint name: node} from a VRM file's humanoid extension, or None."""
    ext = doc.get("extensions", {})
    if "VRMC_vrm" in ext:  # VRM 1.0: {bone: {"node": i}}
        bones = {k: v["node"] for k, v in ext["VRMC_vrm"].get("humanoid", {}).get("humanBones", {}).items()}
    elif "VRM" in ext:  # VRM 0.x: [{"bone": name, "node": i}]
        bones = {b["bone"]: b["node"] for b in ext["VRM"].get("humanoid", {}).get("humanBones", [])}
    else:
        return None
    out = {VRM_BONES[k]: n for k, n in bones.items() if k in VRM_BONES}
    if all(k in bones for k in ("spine", "chest", "upperChest")):
        out.update(spine1=bones["spine"], spine2=bones["chest"], spine3=bones["upperChest"])
    return out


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
    return Character(path, doc, binary, joints, names, parent, world, rotation, _rest_points(doc, binary, world),
                     _vrm_humanoid(doc))


def _primitives(doc: dict, binary: bytes, world: dict):
    """Every mesh primitive with positions, and its vertices at rest in the world: yields (node,
    primitive, vertices (V, 3), rest (V, 3), skin or None, its inverse bind matrices (J, 4, 4),
    joint indices (V, 4), weights (V, 4) normalised). A skinned one's rest is taken by its skin (each joint's rest
    world matrix times its inverse bind matrix), as a viewer shows the character before any
    animation; another's by its node's world matrix."""
    for i, node in enumerate(doc["nodes"]):
        if "mesh" not in node:
            continue
        skin = doc["skins"][node["skin"]] if "skin" in node else None
        if skin is not None:
            ibm = (accessor(doc, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
                   if "inverseBindMatrices" in skin else np.tile(np.eye(4), (len(skin["joints"]), 1, 1)))
            mats = np.stack([world[j] for j in skin["joints"]]) @ ibm
        for prim in doc["meshes"][node["mesh"]]["primitives"]:
            attrs = prim.get("attributes", {})
            if "POSITION" not in attrs:
                continue
            v = accessor(doc, binary, attrs["POSITION"]).astype(np.float64)
            if skin is None or "JOINTS_0" not in attrs or "WEIGHTS_0" not in attrs:
                yield node, prim, v, v @ world[i][:3, :3].T + world[i][:3, 3], None, None, None, None
                continue
            idx = accessor(doc, binary, attrs["JOINTS_0"]).astype(np.int64)
            w = accessor(doc, binary, attrs["WEIGHTS_0"])
            w = w / np.iinfo(w.dtype).max if np.issubdtype(w.dtype, np.integer) else w.astype(np.float64)
            w = w / np.maximum(w.sum(1, keepdims=True), 1e-12)
            M = np.einsum("vk,vkrc->vrc", w, mats[idx])
            yield node, prim, v, np.einsum("vrc,vc->vr", M[:, :3, :3], v) + M[:, :3, 3], skin, ibm, idx, w


def _rest_points(doc, binary, world) -> np.ndarray:
    """The meshes' vertices at rest, in the world (:func:`_primitives`)."""
    points = [rest for _, _, _, rest, *_ in _primitives(doc, binary, world)]
    if not points:
        raise UsageError("--character: has no mesh to put on the floor")
    return np.concatenate(points)


def _skins(char: Character) -> list:
    """Per skinned mesh primitive: (its joints' nodes, their inverse bind matrices (J, 4, 4), a
    (J * 4, V) matrix whose product with the rows of the joints' skinning matrices gives every
    vertex's coordinate along that row, the node that weighs most on each vertex (V,)), for
    the posed mesh's lowest points."""
    out = []
    for _, _, v, _, skin, ibm, idx, w in _primitives(char.doc, char.binary, char.world):
        if skin is None:
            continue
        dense = np.zeros((len(v), len(skin["joints"])))
        np.add.at(dense, (np.arange(len(v))[:, None], idx), w)
        vh = np.c_[v, np.ones(len(v))]
        M = (dense[:, :, None] * vh[:, None, :]).reshape(len(v), -1).T.astype(np.float32)
        out.append((list(skin["joints"]), ibm, M, np.array(skin["joints"])[dense.argmax(1)]))
    return out


def _heights(skins: list, W: dict, up: np.ndarray, nodes=None) -> np.ndarray:
    """(T,) the lowest point along `up` of the skinned meshes posed by node world matrices W
    (T, 4, 4) (every skin joint's); only of the vertices that `nodes` weigh most on, if given
    (+inf where there are none)."""
    lows = []
    for joints, ibm, M, dominant in skins:
        pick = slice(None) if nodes is None else np.isin(dominant, list(nodes))
        if not np.any(np.ones(len(dominant), bool)[pick]):
            continue
        A = np.stack([W[j] for j in joints], 1) @ ibm  # (T, J, 4, 4)
        rows = np.einsum("c,tjcd->tjd", up, A[:, :, :3, :]).reshape(len(A), -1).astype(np.float32)
        lows.append((rows @ M[:, pick]).min(1))
    return np.min(lows, 0) if lows else np.full(len(next(iter(W.values()))), np.inf)


def _skin_parents(char: Character) -> list:
    index = {n: k for k, n in enumerate(char.joints)}
    out = []
    for n in char.joints:
        p = char.parent.get(n)
        while p is not None and p not in index:
            p = char.parent.get(p)
        out.append(-1 if p is None else index[p])
    return out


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


def _frame(char: Character, b: dict) -> np.ndarray:
    """The character's own axes in its world (3, 3), columns left, up, forward (SMPL's +X, +Y,
    +Z): up from the hips to the neck (or head), left from the right hip to the left, snapped to
    the nearest axes, as characters are authored (a VRM 0.x faces -Z, a Blender rig exported
    without its axis conversion stands on Z)."""
    pos = {j: char.world[n][:3, 3] for j, n in b.items()}
    up = pos[12 if 12 in pos else 15] - pos[0]
    left = pos[1] - pos[2]
    up /= np.linalg.norm(up)
    left -= (left @ up) * up
    left /= np.linalg.norm(left)
    raw = np.stack([left, up, np.cross(left, up)], 1)
    snapped = np.zeros((3, 3))
    for c in np.argsort(-np.abs(raw).max(0)):  # the clearest column first
        free = [r for r in range(3) if not snapped[r].any()]
        r = free[int(np.argmax(np.abs(raw[free, c])))]
        snapped[r, c] = np.sign(raw[r, c])
    return snapped if np.linalg.det(snapped) > 0 else raw


def _derived(char: Character):
    """(its SkeletonMap, {SMPL joint: node}, its axes (3, 3), its floor along its up, its skins
    (:func:`_skins`)): what every motion put on the character needs, made once for its --map
    (the skins' matrices are the costly part: a large character's are tens of megabytes)."""
    key = repr(char.bone_map)
    if char.derived.get("key") != key:
        smap = character_map(char)
        b = {j: char.joints[k] for j, k in smap.bones.items()}
        frame = _frame(char, b)
        char.derived = {"key": key, "value": (smap, b, frame, float((char.rest_points @ frame[:, 1]).min()),
                                              _skins(char))}
    return char.derived["value"]


def _pose(char: Character, local: dict, hips: int, translation: np.ndarray, nodes) -> dict:
    """World matrices (T, 4, 4) of `nodes` and their ancestors with the skin joints' local
    rotations `local` and the hips' local translations."""
    T = len(translation)
    out = {}

    def world(n):
        if n in out:
            return out[n]
        t, R, S = _trs(char.doc["nodes"][n])
        M = np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
        M[:, :3, :3] = (local[n] if n in local else R) * S
        M[:, :3, 3] = translation if n == hips else t
        p = char.parent.get(n)
        out[n] = M if p is None else world(p) @ M
        return out[n]

    for n in nodes:
        world(n)
    return out


def motion_contacts(motion: Motion) -> np.ndarray:
    """(T, 4) the motion's foot contacts (bridge.editing.quality.FEET) that the character holds:
    found from its joints over their floor; with a HumanML3D file's own, where both agree."""
    from bridge.editing.clean import detect_contacts
    from bridge.editing.quality import floor_height

    P = motion.joints()
    contacts = detect_contacts(P - [0.0, floor_height(P), 0.0], motion.fps)
    return contacts if motion.contacts is None else motion.contacts & contacts


def _hold_feet(motion: Motion, char: Character, b: dict, world_rot: dict, local_of, hips: int, world_hips, frame,
               floor: float, skins: list) -> tuple[dict, np.ndarray]:
    """The motion's foot contacts held on the character (step 4): each contact run of an ankle
    or a ball of the foot pins the character's bone at one point on its floor, its legs solved
    by two-bone IK, the hips moved by what the feet's corrections share and where a leg cannot
    reach (bridge.editing.clean's held_positions, two_bone_ik, reach_shift, in the character's
    axes). Returns the world
    rotations and the hips' world positions."""
    from bridge.editing.clean import held_positions, reach_shift

    if not all(j in b for j in (1, 2, 4, 5, 7, 8)):
        return world_rot, world_hips
    contacts = motion_contacts(motion)
    if not contacts.any():
        return world_rot, world_hips
    C = frame.T  # world -> the character's axes (Y up there)
    fade = max(1, round(0.15 * motion.fps))

    def positions(world_rot, world_hips):
        W = _pose(char, local_of(world_rot), hips, _hips_translation(char, hips, world_hips),
                  [b[j] for j in (7, 8, 10, 11) if j in b])
        return {j: W[b[j]][:, :3, 3] @ C.T - [0.0, floor, 0.0] for j in (1, 2, 4, 5, 7, 8, 10, 11) if j in b}, W

    X, W = positions(world_rot, world_hips)
    rest = {j: char.world[b[j]][:3, 3] @ C.T - [0.0, floor, 0.0] for j in X}
    legs = []
    for side, (hip, knee, ankle, toe) in enumerate(((1, 4, 7, 10), (2, 5, 8, 11))):
        k = 2 * side
        if toe in X:
            toe_target = held_positions(X[toe], contacts[:, k + 1], rest[toe][1], fade)
            carried = np.where(contacts[:, k + 1, None], toe_target - X[toe], np.nan)
        else:
            toe_target, carried = None, None
        target = held_positions(X[ankle], contacts[:, k] | (contacts[:, k + 1] if toe not in X else False),
                                rest[ankle][1], fade, carried)
        legs.append((hip, knee, ankle, toe, target, toe_target))
    from bridge.editing.clean import eased

    held = [eased(contacts[:, 2 * side] | contacts[:, 2 * side + 1], fade) for side in range(2)]  # how much, per foot
    shared = _shared_correction(legs, X, held, motion.fps)
    if shared is not None:  # what the held feet ask alike, the hips do: that turns no bone
        world_hips = world_hips + shared @ frame.T
        X, W = positions(world_rot, world_hips)
    reaches = [np.linalg.norm(rest[knee] - rest[hip]) + np.linalg.norm(rest[ankle] - rest[knee])
               for hip, knee, ankle, *_ in legs]
    shift = reach_shift([X[leg[0]] for leg in legs], [leg[4] for leg in legs], reaches)
    if np.abs(shift).max() > 0:
        from scipy.ndimage import gaussian_filter1d

        smooth = gaussian_filter1d(shift, max(0.05 * motion.fps, 1.0), axis=0, mode="nearest")
        world_hips = world_hips + smooth @ frame.T
        X, W = positions(world_rot, world_hips)
        rest_of_it = reach_shift([X[leg[0]] for leg in legs], [leg[4] for leg in legs], reaches)
        world_hips = world_hips + 1.001 * rest_of_it @ frame.T
        X, W = positions(world_rot, world_hips)
    solved = _solve_legs(char, b, world_rot, legs, X, contacts, frame, fade)
    # A foot whose mesh would go through the floor (a toe as the heel lifts) is raised by that
    # much: exactly while it is held, so that its sole rests on the floor, and eased over 0.1 s
    # (ground_lift) while it moves, blended by how much it is held; both never less than the depth.
    if skins:
        from bridge.editing.clean import ground_lift

        W = _pose(char, local_of(solved), hips, _hips_translation(char, hips, world_hips),
                  {j for s in skins for j in s[0]})
        raised = []
        for w, (hip, knee, ankle, toe, target, toe_target) in zip(held, legs):
            foot = {n for n in char.joints if _descends(char, n, b[ankle])}
            depth = np.maximum(floor - _heights(skins, W, frame[:, 1], foot), 0.0)
            lift = (w * depth + (1 - w) * ground_lift(depth, motion.fps))[:, None] * [0.0, 1.0, 0.0]
            raised.append((hip, knee, ankle, toe, target + lift, None if toe_target is None else toe_target + lift))
        solved = _solve_legs(char, b, world_rot, raised, X, contacts, frame, fade)
    return solved, world_hips


def _shared_correction(legs, X: dict, held: list, fps: float):
    """(T, 3) the move of the hips, in the character's axes, that the held feet's corrections
    (each ankle's target less where the motion puts it) share: their mean weighted by how much
    each foot is held (`held`, (T,) per leg, eased in and out), carried linearly through frames
    where neither is, and smoothed over 0.05 s. None when no foot is held. Moving the hips by
    it leaves the legs' IK only the feet's difference, so a foot held where the motion slid it
    turns the legs less."""
    from scipy.ndimage import gaussian_filter1d

    total, weight = 0.0, 0.0
    for w, (hip, knee, ankle, toe, target, toe_target) in zip(held, legs):
        total = total + w[:, None] * (target - X[ankle])
        weight = weight + w[:, None]
    held = weight[:, 0] > 1e-6
    if not held.any():
        return None
    mean = total[held] / weight[held]
    t = np.arange(len(held))
    shift = np.stack([np.interp(t, t[held], mean[:, k]) for k in range(3)], -1)
    return gaussian_filter1d(shift, max(0.05 * fps, 1.0), axis=0, mode="nearest")


def _descends(char: Character, node: int, root: int) -> bool:
    while node is not None:
        if node == root:
            return True
        node = char.parent.get(node)
    return False


def _solve_legs(char: Character, b: dict, world_rot: dict, legs, X: dict, contacts, frame, fade) -> dict:
    """World rotations with each leg's ankle on its target by two-bone IK (in the character's
    axes, X its joints' positions there), the foot turned to point at the toe's target and
    the toes kept flat while held."""
    from bridge.editing.clean import two_bone_ik

    world_rot = dict(world_rot)
    to_world = lambda R: frame @ R @ frame.T  # noqa: E731  a rotation in the character's axes, in the world
    for hip, knee, ankle, toe, target, toe_target in legs:
        turn_hip, turn_knee, K_new = two_bone_ik(X[hip], X[knee], X[ankle], target)
        world_rot[b[hip]] = to_world(turn_hip) @ world_rot[b[hip]]
        world_rot[b[knee]] = to_world(turn_knee @ turn_hip) @ world_rot[b[knee]]
        if toe_target is not None:  # the foot as it was in the world, turned to point at the toe's target
            A_new = K_new + np.einsum("tij,tj->ti", turn_knee @ turn_hip, X[ankle] - X[knee])
            turn = to_world(rotation_between(X[toe] - X[ankle], toe_target - A_new))
            world_rot[b[ankle]] = turn @ world_rot[b[ankle]]
            world_rot[b[toe]] = _flat_toes(char, b[toe], turn @ world_rot[b[toe]], contacts[:, 2 * (toe - 10) + 1],
                                           frame, fade)
    return world_rot


def _flat_toes(char: Character, node: int, world: np.ndarray, held: np.ndarray, frame, fade: int) -> np.ndarray:
    """The toes' world rotations (T, 3, 3) bent back, while the ball of the foot is held, to
    point no further down than at rest (they bend as the heel lifts, rather than dig into the
    floor), eased in and out over `fade` frames."""
    from bridge.editing.clean import eased
    from bridge.rotations import matrix_to_axis_angle

    kids = [c for c in char.joints if char.parent.get(c) == node]
    p = char.parent.get(node)
    end = char.world[kids[0]][:3, 3] if kids else 2 * char.world[node][:3, 3] - char.world[p][:3, 3]
    along = char.rotation[node].T @ (end - char.world[node][:3, 3])  # the toes' direction, their own axes
    rest = frame.T @ (end - char.world[node][:3, 3])
    lowest = rest[1] / np.linalg.norm(rest)  # the sine of their rest pitch, in the character's axes
    d = np.einsum("tij,j->ti", world, along) @ frame  # now, in the character's axes
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    flat = d * [1.0, 0.0, 1.0]
    n = np.linalg.norm(flat, axis=-1, keepdims=True)
    want = flat / np.maximum(n, 1e-12) * np.sqrt(1 - lowest**2) + [0.0, lowest, 0.0]
    weight = eased(held, fade) * ((d[:, 1] < lowest) & (n[:, 0] > 1e-6))
    turn = matrix_to_axis_angle(rotation_between(d, want)) * weight[:, None]
    return frame @ axis_angle_to_matrix(turn) @ frame.T @ world


def retarget(motion: Motion, char: Character):
    """({node: local rotations (T, 3, 3)} for every skin joint, the hips' node, its local
    translations (T, 3), and a sentence on the mapping), as the module docstring describes."""
    from bridge.editing.quality import floor_height
    from bridge.motion import change_frame

    smap, b, frame, floor, skins = _derived(char)
    turned = change_frame(motion, frame) if not np.allclose(frame, np.eye(3)) else motion
    spread, next_in_chain = {}, {}
    if smap.spine:  # SMPL's spine joints spread over the character's own chain
        chain = [char.joints[k] for k in smap.spine]
        inner = chain[1:-1]
        spread = {node: (3, 6, 9)[min(2, i * 3 // max(len(inner), 1))] for i, node in enumerate(inner)}
        next_in_chain = dict(zip(chain[:-1], chain[1:]))
    G = forward_kinematics(axis_angle_to_matrix(turned.poses), turned.skeleton, turned.trans)[0]
    P = motion.joints()  # in SMPL's axes, for the hips' way and height
    rest_pos = {n: char.world[n][:3, 3] for n in char.joints}
    smpl = turned.skeleton  # the rest the motion's rotations are relative to (SMPL's axes: the turn is in G)
    driven = {node: j for j, node in b.items()}
    driven.update(spread)

    def align(node, j):
        """The smallest rotation taking the bone's rest direction onto SMPL's for joint j, in
        the character's axes (so that a Z-up character's bones keep the roll a Y-up one's do),
        after the turn into them."""
        kids = [c for c in char.joints if char.parent.get(c) == node]
        if j in _CHILD:
            child = next_in_chain.get(node, b.get(_CHILD[j]))
            child = child if child is not None else (kids[0] if kids else None)
            if child is not None and np.linalg.norm(rest_pos[child] - rest_pos[node]) > 1e-9:
                return rotation_between((rest_pos[child] - rest_pos[node]) @ frame, smpl[_CHILD[j]] - smpl[j]) @ frame.T
        if j in _INCOMING and char.parent.get(node) is not None:
            p = char.parent[node]
            if np.linalg.norm(rest_pos[node] - char.world[p][:3, 3]) > 1e-9:
                return rotation_between((rest_pos[node] - char.world[p][:3, 3]) @ frame,
                                        smpl[j] - smpl[_INCOMING[j]]) @ frame.T
        return frame.T

    T = motion.num_frames
    order = sorted(char.joints, key=lambda n: _depth(char, n))
    world_rot = {node: G[:, driven[node]] @ (align(node, driven[node]) @ char.rotation[node])
                 for node in order if node in driven}

    def local_of(world_rot):
        """Local rotations of every skin joint: the driven ones' from their world rotations, the
        others' as they are at rest relative to their parents."""
        full, local = {}, {}
        for node in order:
            p = char.parent.get(node)
            parent_world = full[p] if p in full else np.broadcast_to(
                char.rotation[p] if p is not None else np.eye(3), (T, 3, 3))
            full[node] = world_rot[node] if node in world_rot else parent_world @ _trs(char.doc["nodes"][node])[1]
            local[node] = np.swapaxes(parent_world, -1, -2) @ full[node]
        return local

    # 3. The hips, in the character's axes: across its floor, and up from it.
    hips = b[0]
    up = frame[:, 1]
    char_leg = sum(np.linalg.norm(rest_pos[b[c]] - rest_pos[b[a]]) for a, c in ((1, 4), (4, 7)))
    smpl_leg = sum(np.linalg.norm(motion.skeleton[c] - motion.skeleton[a]) for a, c in ((1, 4), (4, 7)))
    ratio = char_leg / smpl_leg
    across = ratio * (P[:, 0] - P[0, 0]) * [1.0, 0.0, 1.0]
    height = floor + ratio * (P[:, 0, 1] - floor_height(P))
    world_hips = rest_pos[hips] - (rest_pos[hips] @ up) * up + across @ frame.T + height[:, None] * up
    # 4. The feet held where the motion's are down.
    world_rot, world_hips = _hold_feet(motion, char, b, world_rot, local_of, hips, world_hips, frame, floor, skins)
    # 5. No part of the mesh below the floor: the hips raised wherever it would go through.
    local = local_of(world_rot)
    if skins:
        from bridge.editing.clean import ground_lift

        W = _pose(char, local, hips, _hips_translation(char, hips, world_hips), {j for s in skins for j in s[0]})
        world_hips = world_hips + ground_lift(floor - _heights(skins, W, up), motion.fps)[:, None] * up
    translation = _hips_translation(char, hips, world_hips)
    placed = sum(1 for n in char.joints if n in driven)
    note = f"{smap.describe()}; {placed} of the character's {len(char.joints)} joints animated"
    return local, hips, translation, note


def _hips_translation(char: Character, hips: int, world_hips: np.ndarray) -> np.ndarray:
    """The hips' local translations (T, 3) that put them at world_hips (T, 3)."""
    hp = char.parent.get(hips)
    M = char.world[hp] if hp is not None else np.eye(4)
    return (np.c_[world_hips, np.ones(len(world_hips))] @ np.linalg.inv(M).T)[:, :3]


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


def display(char: Character):
    """The character as a viewer draws it, in its own axes (Y up, facing +Z) with its floor at
    0: (vertices (V, 3), faces (F, 3), skin weights (V, J) over its skin's joints, the joints'
    rest rotations (J, 3, 3) and positions (J, 3), an RGB colour in [0, 1]), from the meshes its
    first skin deforms (their textures are not drawn)."""
    _, _, frame, floor, _ = _derived(char)
    doc, binary = char.doc, char.binary
    verts, faces, weights, colour = [], [], [], None
    index = {n: k for k, n in enumerate(char.joints)}
    for node, prim, v, rest, skin, _, idx, w in _primitives(doc, binary, char.world):
        if skin is None or node.get("skin") != 0 or prim.get("mode", 4) != 4:
            continue
        f = (accessor(doc, binary, prim["indices"]).reshape(-1, 3) if "indices" in prim
             else np.arange(len(v)).reshape(-1, 3))
        dense = np.zeros((len(v), len(char.joints)))
        np.add.at(dense, (np.arange(len(v))[:, None], [[index[skin["joints"][i]] for i in row] for row in idx]), w)
        faces.append(f.astype(np.int64) + sum(len(x) for x in verts))
        verts.append(rest @ frame - [0.0, floor, 0.0])
        weights.append(dense)
        if colour is None and "material" in prim:
            pbr = doc.get("materials", [])[prim["material"]].get("pbrMetallicRoughness", {})
            colour = tuple(pbr.get("baseColorFactor", (0.7, 0.7, 0.7, 1.0))[:3])
    if not verts:
        raise UsageError(f"--character {char.path}: has no mesh its skin deforms, nothing to show")
    rotations = np.stack([frame.T @ char.rotation[n] for n in char.joints])
    positions = np.stack([char.world[n][:3, 3] @ frame for n in char.joints]) - [0.0, floor, 0.0]
    return (np.concatenate(verts), np.concatenate(faces), np.concatenate(weights), rotations, positions,
            colour or (0.7, 0.7, 0.7))


def posed(motion: Motion, char: Character):
    """The character's skin joints posed by the motion, as :func:`display` draws them: world
    rotations (T, J, 3, 3) and positions (T, J, 3) in its own axes, its floor at 0, and the
    index of its hips among them."""
    local, hips, translation, _ = retarget(motion, char)
    _, _, frame, floor, _ = _derived(char)
    W = _pose(char, local, hips, translation, char.joints)
    M = np.stack([W[n] for n in char.joints], 1)  # (T, J, 4, 4)
    R = M[..., :3, :3] / np.linalg.norm(M[..., :3, :3], axis=-2, keepdims=True)
    return frame.T @ R, M[..., :3, 3] @ frame - [0.0, floor, 0.0], char.joints.index(hips)
