"""BVH files of other tools' skeletons, written from an SMPL motion as those tools lay them out.

- ``smpl``: smpl2bvh (SMPL's official names, SMPL's T-pose offsets, the root's OFFSET zero and
  its position channels SMPL's ``transl``, ZYX channels, an End Site on every leaf);
- ``mixamo``: MoMask's ``template.bvh`` names (Hips, LeftUpLeg, ... LeftToe), in centimetres,
  with other proportions and the arms in an A-pose;
- ``cmu``: the CMU mocap conversions (LHipJoint, LowerBack, Spine, Spine1, Neck, Neck1, Head,
  LeftFingerBase), a 4-bone spine unlike SMPL's 3, ZXY channels and position channels on every
  joint, as some mocap exports write;
- ``rigify``: a BVH of Blender's Rigify metarig (spine, spine.001 ... spine.006, thigh.L,
  upper_arm.L ...) as Blender's exporter writes it (XYZ order), Z up.

Each bone of the other skeleton follows an SMPL joint (its "driver"): its world rotation is
the driver's times the rotation that takes its own rest direction onto the driver's rest
direction, so that every bone points where the SMPL bone it stands for points.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from bridge.rotations import axis_angle_to_matrix
from bridge.skeleton import NEUTRAL_REST_JOINTS, PARENTS, forward_kinematics

# name, parent name, driver SMPL joint, rest position (an SMPL joint index, or a function of
# the SMPL rest joints), and the SMPL joint whose direction from the driver it follows.
_SMPL_NAMES = ("Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle", "R_Ankle", "Spine3",
               "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head", "L_Shoulder", "R_Shoulder", "L_Elbow",
               "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand")
_CHILD = {0: 3, 1: 4, 2: 5, 3: 6, 4: 7, 5: 8, 6: 9, 7: 10, 8: 11, 9: 12, 12: 15, 13: 16, 14: 17, 16: 18, 17: 19,
          18: 20, 19: 21, 20: 22, 21: 23}


def _side(spec, left, right):
    return [s.replace("{s}", left) for s in spec] + [s.replace("{s}", right) for s in spec]


def skeleton(kind: str):
    """[(name, parent, driver joint, rest position (3,))] of a skeleton kind, parents first."""
    R = NEUTRAL_REST_JOINTS
    if kind == "smpl":
        bones = [(_SMPL_NAMES[j], _SMPL_NAMES[PARENTS[j]] if j else None, j, R[j]) for j in range(22)]
        return bones
    if kind == "mixamo":
        J = R.copy()
        J[[1, 2, 4, 5, 7, 8, 10, 11]] *= [1, 1.08, 1]  # longer legs
        # A-pose: each arm turned 40 degrees down about the body's forward axis at its shoulder
        for side, sign in (((16, 18, 20, 22), 1), ((17, 19, 21, 23), -1)):
            rot = Rotation.from_rotvec([0, 0, -sign * np.radians(40)]).as_matrix()
            for j in side[1:]:
                J[j] = J[side[0]] + 0.95 * rot @ (R[j] - R[side[0]])
        names = {0: "Hips", 3: "Spine", 6: "Spine1", 9: "Spine2", 12: "Neck", 15: "Head"}
        for j, n in ((1, "UpLeg"), (4, "Leg"), (7, "Foot"), (10, "Toe"), (13, "Shoulder"), (16, "Arm"),
                     (18, "ForeArm"), (20, "Hand")):
            names[j], names[j + 1] = "Left" + n, "Right" + n
        order = (0, 1, 4, 7, 10, 2, 5, 8, 11, 3, 6, 9, 12, 15, 13, 16, 18, 20, 14, 17, 19, 21)
        return [(names[j], names[PARENTS[j]] if j else None, j, J[j]) for j in order]
    if kind == "cmu":
        lerp = lambda a, b, w: R[a] + w * (R[b] - R[a])  # noqa: E731
        bones = [("Hips", None, 0, R[0])]
        for side, (hip, knee, ankle, foot) in (("L", (1, 4, 7, 10)), ("R", (2, 5, 8, 11))):
            word = "Left" if side == "L" else "Right"
            bones += [(f"{side}HipJoint", "Hips", 0, R[0]), (f"{word}UpLeg", f"{side}HipJoint", hip, R[hip]),
                      (f"{word}Leg", f"{word}UpLeg", knee, R[knee]), (f"{word}Foot", f"{word}Leg", ankle, R[ankle]),
                      (f"{word}ToeBase", f"{word}Foot", foot, R[foot])]
        bones += [("LowerBack", "Hips", 0, R[0]), ("Spine", "LowerBack", 3, lerp(3, 6, 0.6)),
                  ("Spine1", "Spine", 9, lerp(6, 9, 0.7)), ("Neck", "Spine1", 12, R[12]),
                  ("Neck1", "Neck", 12, lerp(12, 15, 0.5)), ("Head", "Neck1", 15, R[15])]
        for side, (collar, shoulder, elbow, wrist, hand) in (("Left", (13, 16, 18, 20, 22)),
                                                              ("Right", (14, 17, 19, 21, 23))):
            bones += [(f"{side}Shoulder", "Spine1", collar, R[collar]),
                      (f"{side}Arm", f"{side}Shoulder", shoulder, R[shoulder]),
                      (f"{side}ForeArm", f"{side}Arm", elbow, R[elbow]),
                      (f"{side}Hand", f"{side}ForeArm", wrist, R[wrist]),
                      (f"{side}FingerBase", f"{side}Hand", hand, R[hand])]
        return bones
    if kind == "rigify":
        lerp = lambda a, b, w: R[a] + w * (R[b] - R[a])  # noqa: E731
        bones = [("spine", None, 0, R[0]), ("spine.001", "spine", 3, R[3]), ("spine.002", "spine.001", 6, R[6]),
                 ("spine.003", "spine.002", 9, R[9]), ("spine.004", "spine.003", 12, R[12]),
                 ("spine.005", "spine.004", 12, lerp(12, 15, 0.5)), ("spine.006", "spine.005", 15, R[15])]
        for s, (hip, knee, ankle, foot, collar, shoulder, elbow, wrist) in (
                ("L", (1, 4, 7, 10, 13, 16, 18, 20)), ("R", (2, 5, 8, 11, 14, 17, 19, 21))):
            bones += [(f"thigh.{s}", "spine", hip, R[hip]), (f"shin.{s}", f"thigh.{s}", knee, R[knee]),
                      (f"foot.{s}", f"shin.{s}", ankle, R[ankle]), (f"toe.{s}", f"foot.{s}", foot, R[foot]),
                      (f"shoulder.{s}", "spine.003", collar, R[collar]),
                      (f"upper_arm.{s}", f"shoulder.{s}", shoulder, R[shoulder]),
                      (f"forearm.{s}", f"upper_arm.{s}", elbow, R[elbow]), (f"hand.{s}", f"forearm.{s}", wrist, R[wrist])]
        return bones
    raise ValueError(kind)


def _min_rotation(a, b):
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), a @ b
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3)
    return Rotation.from_rotvec(v / np.linalg.norm(v) * np.arctan2(np.linalg.norm(v), c)).as_matrix()


KINDS = {"smpl": dict(order="ZYX", scale=100.0, up="y"), "mixamo": dict(order="ZYX", scale=100.0, up="y"),
         "cmu": dict(order="ZXY", scale=1.0, up="y", all_positions=True),
         "rigify": dict(order="XYZ", scale=1.0, up="z")}


def write(path, kind: str, poses, trans, fps: float) -> np.ndarray:
    """Write the SMPL motion (poses (T, 24, 3), trans (T, 3), on SMPL's neutral skeleton) as a
    BVH of skeleton `kind`; returns the file's joint positions (T, N, 3) in metres, Y up, in
    SMPL's frame, bones in the file's order."""
    spec = KINDS[kind]
    bones = skeleton(kind)
    index = {b[0]: k for k, b in enumerate(bones)}
    G_smpl, P_smpl = forward_kinematics(axis_angle_to_matrix(np.asarray(poses, float)), NEUTRAL_REST_JOINTS,
                                        np.asarray(trans, float))
    T = len(G_smpl)
    rest = np.array([b[3] for b in bones])
    G = np.empty((T, len(bones), 3, 3))
    for k, (name, parent, driver, pos) in enumerate(bones):
        follows = [c for c, b in enumerate(bones) if b[1] == name and b[2] == _CHILD.get(driver)]
        if follows:
            own = rest[follows[0]] - pos
            smpl_dir = NEUTRAL_REST_JOINTS[_CHILD[driver]] - NEUTRAL_REST_JOINTS[driver]
            G[:, k] = G_smpl[:, driver] @ _min_rotation(own, smpl_dir)
        elif driver in (15, 20, 21) and parent is not None:
            # an end bone continues the bone into it at rest (a hand continues its forearm)
            own = pos - rest[index[parent]]
            smpl_dir = NEUTRAL_REST_JOINTS[driver] - NEUTRAL_REST_JOINTS[PARENTS[driver]]
            G[:, k] = G_smpl[:, driver] @ _min_rotation(own, smpl_dir)
        else:
            G[:, k] = G_smpl[:, driver]
    up = np.eye(3) if spec["up"] == "y" else np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # Y up -> Z up
    s = spec["scale"]
    lines = ["HIERARCHY"]
    order = spec["order"]
    root_pos = P_smpl[:, 0] if kind != "smpl" else np.asarray(trans, float)
    offsets = []

    def emit(k, depth):
        name, parent, _, pos = bones[k]
        pad = "\t" * depth
        off = (pos - (rest[index[parent]] if parent else 0.0)) if parent or kind != "smpl" else np.zeros(3)
        off = up @ off * s
        offsets.append(off)
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        rot = " ".join(f"{a}rotation" for a in order)
        if parent is None or spec.get("all_positions"):
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {rot}")
        else:
            lines.append(f"{pad}\tCHANNELS 3 {rot}")
        children = [c for c, b in enumerate(bones) if b[1] == name]
        for c in children:
            emit(c, depth + 1)
        if not children:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET 0.000000 {0.05 * s:.6f} 0.000000",
                          f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    written = [index[l.split()[-1]] for l in lines if l.strip().startswith(("ROOT", "JOINT"))]
    lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.6f}"]
    cols = []
    for n, k in enumerate(written):
        parent = bones[k][1]
        Gp = G[:, index[parent]] if parent else np.eye(3)
        local = np.swapaxes(Gp, -1, -2) @ G[:, k]
        local = up @ local @ up.T  # the same rotation, expressed in the file's axes
        euler = np.degrees(Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler(order)).reshape(T, 3)
        if parent is None:
            cols.append((root_pos @ up.T) * s)
        elif spec.get("all_positions"):
            cols.append(np.broadcast_to(offsets[n], (T, 3)))
        cols.append(euler)
    values = np.concatenate(cols, 1)
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    # the file's own joint positions, in metres and SMPL's axes
    P = np.empty((T, len(bones), 3))
    for k, (name, parent, _, pos) in enumerate(bones):
        P[:, k] = root_pos if parent is None else P[:, index[parent]] + np.einsum(
            "tij,j->ti", G[:, index[parent]], pos - rest[index[parent]])
    return P


# SMPL joint -> file bone for the direction checks: the bones that stand for SMPL's limbs
LIMBS = {"smpl": {j: n for j, n in enumerate(_SMPL_NAMES[:22])},
         "mixamo": {0: "Hips", 1: "LeftUpLeg", 2: "RightUpLeg", 4: "LeftLeg", 5: "RightLeg", 7: "LeftFoot",
                    8: "RightFoot", 12: "Neck", 15: "Head", 16: "LeftArm", 17: "RightArm", 18: "LeftForeArm",
                    19: "RightForeArm", 20: "LeftHand", 21: "RightHand"},
         "cmu": {0: "Hips", 1: "LeftUpLeg", 2: "RightUpLeg", 4: "LeftLeg", 5: "RightLeg", 7: "LeftFoot",
                 8: "RightFoot", 12: "Neck", 15: "Head", 16: "LeftArm", 17: "RightArm", 18: "LeftForeArm",
                 19: "RightForeArm", 20: "LeftHand", 21: "RightHand"},
         "rigify": {0: "spine", 1: "thigh.L", 2: "thigh.R", 4: "shin.L", 5: "shin.R", 7: "foot.L", 8: "foot.R",
                    12: "spine.004", 15: "spine.006", 16: "upper_arm.L", 17: "upper_arm.R", 18: "forearm.L",
                    19: "forearm.R", 20: "hand.L", 21: "hand.R"}}
# bones (parent joint, child joint) whose directions are compared
LIMB_BONES = ((1, 4), (2, 5), (4, 7), (5, 8), (16, 18), (17, 19), (18, 20), (19, 21), (0, 12), (12, 15))


def direction_errors(kind, file_positions, smpl_joints) -> np.ndarray:
    """Angles (degrees, (T, bones)) between the file's limb bones and the same bones of the SMPL
    joints (T, 24, 3) a reader gave."""
    names = [b[0] for b in skeleton(kind)]
    limbs = LIMBS[kind]
    out = []
    for a, b in LIMB_BONES:
        f = file_positions[:, names.index(limbs[b])] - file_positions[:, names.index(limbs[a])]
        s = smpl_joints[:, b] - smpl_joints[:, a]
        cos = (f * s).sum(-1) / (np.linalg.norm(f, axis=-1) * np.linalg.norm(s, axis=-1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(out, 1)

