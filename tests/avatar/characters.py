"""Rigged humanoid characters the tests build, as .glb: skeletons of other tools' naming, rest
poses and proportions, bone rolls, a skinned mesh; and glTF's own evaluation of a node tree."""

from __future__ import annotations

import numpy as np

from avatar.export.gltf import FLOAT, UBYTE, UINT, _Buffer, glb_bytes
from bridge.rotations import axis_angle_to_matrix, matrix_to_quat, quat_to_matrix
from bridge.skeleton import NEUTRAL_REST_JOINTS, PARENTS

MIXAMO = {0: "Hips", 1: "LeftUpLeg", 2: "RightUpLeg", 3: "Spine", 4: "LeftLeg", 5: "RightLeg", 6: "Spine1",
          7: "LeftFoot", 8: "RightFoot", 9: "Spine2", 10: "LeftToeBase", 11: "RightToeBase", 12: "Neck",
          13: "LeftShoulder", 14: "RightShoulder", 15: "Head", 16: "LeftArm", 17: "RightArm", 18: "LeftForeArm",
          19: "RightForeArm", 20: "LeftHand", 21: "RightHand"}


def mixamo_character(path, *, prefix="mixamorig:", a_pose_degrees=40.0, scale=1.1, roll_seed=0, centimetres=True,
                     fingers=0, legs=(1.0, 1.0), z_up=False):
    """Write a Mixamo-named character: SMPL's skeleton `scale`d, the arms lowered into an A-pose,
    every bone rolled about itself by a random angle (its rest rotation), under an Armature node
    of scale 0.01 with the skeleton in centimetres (as Mixamo's exports are), and a box per bone
    skinned to it; `fingers` chains of 3 bones under each hand, which no SMPL joint drives;
    `legs`: the thighs' and shins' lengths scaled by these beyond `scale` (other proportions);
    `z_up`: the Armature turned a quarter about X, so that the character stands on +Z (a
    Blender rig exported without its axis conversion). Returns the joints' rest world
    positions (22, 3), metres, before that turn."""
    P = NEUTRAL_REST_JOINTS[:22] * scale
    for hip, knee, ankle, toe in ((1, 4, 7, 10), (2, 5, 8, 11)):
        shin, foot = P[ankle] - P[knee], P[toe] - P[ankle]
        P[knee] = P[hip] + legs[0] * (P[knee] - P[hip])
        P[ankle] = P[knee] + legs[1] * shin
        P[toe] = P[ankle] + foot
    for side, chain in ((1, (16, 18, 20)), (-1, (17, 19, 21))):
        turn = axis_angle_to_matrix(np.array([0.0, 0.0, -side * np.radians(a_pose_degrees)]))
        for j in chain[1:]:
            P[j] = P[chain[0]] + turn @ (P[j] - P[chain[0]])
    rng = np.random.default_rng(roll_seed)
    W = []  # rest world rotations: each bone rolled about its own direction
    for j in range(22):
        child = next((c for c in range(22) if PARENTS[c] == j), None)
        d = (P[child] - P[j]) if child is not None else (P[j] - P[PARENTS[j]])
        W.append(axis_angle_to_matrix(d / np.linalg.norm(d) * rng.uniform(-1.0, 1.0)))
    unit = 100.0 if centimetres else 1.0
    nodes = [{"name": "Armature", "scale": [1 / unit] * 3, "children": [1]}]  # node j + 1 is joint j
    if z_up:
        nodes[0]["rotation"] = [float(np.sin(np.pi / 4)), 0.0, 0.0, float(np.cos(np.pi / 4))]
    for j in range(22):
        p = PARENTS[j]
        Wp = W[p] if p >= 0 else np.eye(3)
        t = Wp.T @ ((P[j] - (P[p] if p >= 0 else 0.0)) * unit)
        R = Wp.T @ W[j]
        q = matrix_to_quat(R)
        node = {"name": prefix + MIXAMO[j], "translation": [float(v) for v in t],
                "rotation": [float(q[1]), float(q[2]), float(q[3]), float(q[0])]}
        kids = [c + 1 for c in range(22) if PARENTS[c] == j]
        if kids:
            node["children"] = kids
        nodes.append(node)
    for hand, side in ((20, "Left"), (21, "Right")):
        d = P[hand] - P[hand - 2]
        for f in range(fingers):
            previous = hand + 1
            for k in range(3):
                node = {"name": f"{prefix}{side}HandFinger{f + 1}_{k + 1}",
                        "translation": [float(v) for v in (W[hand].T @ (0.25 * d + [0, 0.01 * f, 0]) * unit
                                                           if k == 0 else [0.0, 2.0 * unit / 100, 0.0])]}
                nodes.append(node)
                nodes[previous].setdefault("children", []).append(len(nodes) - 1)
                previous = len(nodes) - 1
    # a box per bone, from the joint towards its child (or on, for end joints), skinned to it
    verts, faces, joints4, weights4 = [], [], [], []
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    for j in range(22):
        child = next((c for c in range(22) if PARENTS[c] == j), None)
        a = P[j]
        b = P[child] if child is not None else P[j] + 0.5 * (P[j] - P[PARENTS[j]])
        mid, half = (a + b) / 2, np.maximum(np.abs(b - a) / 2, 0.03)
        base = len(verts)
        verts += list(mid + cube * half)
        for q in quads:
            faces += [(base + q[0], base + q[1], base + q[2]), (base + q[0], base + q[2], base + q[3])]
        joints4 += [[j, 0, 0, 0]] * 8
        weights4 += [[1.0, 0, 0, 0]] * 8
    verts = np.array(verts)
    if z_up:  # the mesh stands on Z with its skeleton
        verts = verts @ axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0])).T
    buf = _Buffer()
    attributes = {"POSITION": buf.add(verts.astype(np.float32), "VEC3", FLOAT, 34962, bounds=True),
                  "JOINTS_0": buf.add(np.array(joints4, np.uint8), "VEC4", UBYTE, 34962),
                  "WEIGHTS_0": buf.add(np.array(weights4, np.float32), "VEC4", FLOAT, 34962)}
    indices = buf.add(np.array(faces, np.uint32).reshape(-1), "SCALAR", UINT, 34963)
    skin_joints = list(range(1, len(nodes)))
    # inverse bind matrices: each joint's rest world matrix (the Armature's scale included), inverted
    world = {0: np.diag([1 / unit] * 3 + [1.0])}
    if z_up:
        world[0][:3, :3] = axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0])) / unit
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    for i in range(1, len(nodes)):
        n = nodes[i]
        q = n.get("rotation", [0.0, 0.0, 0.0, 1.0])
        M = np.eye(4)
        M[:3, :3] = quat_to_matrix(np.array([q[3], q[0], q[1], q[2]]))
        M[:3, 3] = n["translation"]
        world[i] = world[parent[i]] @ M
    ibm = np.stack([np.linalg.inv(world[i]) for i in skin_joints])
    ibm = buf.add(ibm.transpose(0, 2, 1).reshape(-1, 16).astype(np.float32), "MAT4", FLOAT)
    nodes.append({"name": "Body", "mesh": 0, "skin": 0})
    doc = {"asset": {"version": "2.0", "generator": "motion2avatar tests"}, "scene": 0,
           "scenes": [{"nodes": [0, len(nodes) - 1]}], "nodes": nodes,
           "meshes": [{"name": "Body", "primitives": [{"attributes": attributes, "indices": indices}]}],
           "materials": [{"name": "skin", "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.6, 0.5, 1.0]}}],
           "skins": [{"joints": skin_joints, "inverseBindMatrices": ibm, "skeleton": 1}],
           "buffers": [{"byteLength": buf.length}], "bufferViews": buf.views, "accessors": buf.accessors}
    doc["meshes"][0]["primitives"][0]["material"] = 0
    with open(path, "wb") as f:
        f.write(glb_bytes(doc, b"".join(buf.parts)))
    return P


def _world_matrix(R, p):
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, p
    return M


def evaluate(doc: dict, binary: bytes, animation: int, frame: int) -> dict:
    """{node: world matrix (4, 4)} at a key of an animation, by glTF's rules (a node's matrix is
    T R S of its translation, rotation and scale, the animation's channels replacing them)."""
    from avatar.export.gltf import accessor

    nodes = doc["nodes"]
    trs = {i: [np.array(n.get("translation", [0.0, 0, 0]), float), np.array(n.get("rotation", [0.0, 0, 0, 1]), float),
               np.array(n.get("scale", [1.0, 1, 1]), float)] for i, n in enumerate(nodes)}
    anim = doc["animations"][animation]
    for ch in anim["channels"]:
        value = accessor(doc, binary, anim["samplers"][ch["sampler"]]["output"])[frame].astype(np.float64)
        trs[ch["target"]["node"]][{"translation": 0, "rotation": 1, "scale": 2}[ch["target"]["path"]]] = value
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    world = {}

    def resolve(i):
        if i not in world:
            t, q, s = trs[i]
            M = np.eye(4)
            M[:3, :3] = quat_to_matrix(np.array([q[3], q[0], q[1], q[2]])) * s
            M[:3, 3] = t
            world[i] = (resolve(parent[i]) @ M) if i in parent else M
        return world[i]

    for i in range(len(nodes)):
        resolve(i)
    return world


def skinned_vertices(doc: dict, binary: bytes, world: dict) -> np.ndarray:
    """The first mesh's vertices (V, 3) posed by its skin with node world matrices `world`
    (:func:`evaluate`'s), by glTF's rule: joint world matrix times inverse bind matrix."""
    from avatar.export.gltf import accessor

    node = next(n for n in doc["nodes"] if "skin" in n)
    prim = doc["meshes"][node["mesh"]]["primitives"][0]
    skin = doc["skins"][node["skin"]]
    ibm = accessor(doc, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    mats = np.stack([world[j] for j in skin["joints"]]) @ ibm
    v = accessor(doc, binary, prim["attributes"]["POSITION"]).astype(np.float64)
    idx = accessor(doc, binary, prim["attributes"]["JOINTS_0"]).astype(np.int64)
    w = accessor(doc, binary, prim["attributes"]["WEIGHTS_0"]).astype(np.float64)
    M = np.einsum("vk,vkrc->vrc", w, mats[idx])
    return np.einsum("vrc,vc->vr", M[:, :3, :3], v) + M[:, :3, 3]



def main_bones(doc: dict, binary: bytes) -> np.ndarray:
    """(V,) the node that moves each of the first skinned mesh's vertices most (its largest
    skin weight), in :func:`skinned_vertices`' order."""
    from avatar.export.gltf import accessor

    node = next(n for n in doc["nodes"] if "skin" in n)
    prim = doc["meshes"][node["mesh"]]["primitives"][0]
    joints = np.asarray(doc["skins"][node["skin"]]["joints"])
    idx = accessor(doc, binary, prim["attributes"]["JOINTS_0"]).astype(np.int64)
    weights = accessor(doc, binary, prim["attributes"]["WEIGHTS_0"])
    return joints[idx[np.arange(len(idx)), weights.argmax(1)]]


# the limb bones whose directions the retargeting tests and benchmark compare: SMPL joint pairs
LIMBS = ((1, 4), (4, 7), (2, 5), (5, 8), (16, 18), (18, 20), (17, 19), (19, 21), (0, 12), (12, 15), (13, 16))


def limb_errors(doc: dict, binary: bytes, joints: np.ndarray, frames=None) -> np.ndarray:
    """Angles (degrees) between the LIMBS of an animated test character (joint j is node j + 1)
    and of the motion's joints (T, 24, 3), at every frame of `frames` (default all)."""
    err = []
    for t in range(len(joints)) if frames is None else frames:
        W = evaluate(doc, binary, 0, t)
        for a, b in LIMBS:
            f, s = W[b + 1][:3, 3] - W[a + 1][:3, 3], joints[t, b] - joints[t, a]
            err.append(np.degrees(np.arccos(np.clip(f @ s / np.linalg.norm(f) / np.linalg.norm(s), -1, 1))))
    return np.array(err)
