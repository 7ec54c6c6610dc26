"""Build avatar/body/assets/default_body.npz from the Anny body model (PyPI `anny`).

Needs `pip install anny` (0.6.x) only to rebuild; the package never imports anny at run time.
Run from the repository root:  python avatar/body/assets/build_default_body.py
Other people: `build_body({"gender": 0.1, "weight": 0.8})` (Anny's phenotype parameters, each
in [0, 1], 0.5 the neutral default), or `--phenotype gender=0.1,weight=0.8 --out body.npz`: a
body file every `--body` reads (benchmarks/fit.py's hard protocol fits one).

Steps:
1. Anny's default full-body model (13,718 vertices, 104 bones), neutral phenotype (every
   phenotype parameter 0.5), in its rest pose: an A-pose with bent elbows.
2. Axes: Anny is Z up, facing −Y; SMPL is Y up, facing +Z, with the body's left on +X (Anny's
   ".L" side is already +X): (x, y, z) -> (x, z, −y). Metres in both.
3. SMPL's 24 joints at the heads of the matching Anny bones (JOINT_BONES), and Anny's 104
   bone weights summed into those joints (WEIGHT_BONES): every Anny bone goes to the SMPL
   joint whose bone it is part of, so rows still sum to 1.
4. Re-pose to SMPL's T-pose with that 24-joint skinning: shoulders, elbows and wrists turned
   so upper arm, forearm and hand point straight out along ±X (the minimal rotation for
   each), then that posed mesh and its joints become the rest pose.
5. Translate so the pelvis joint sits where SMPL's neutral pelvis does (bridge.skeleton).
6. Segment labels for the default avatar's colours, from the weights and the geometry.
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from avatar.body.model import SEGMENT_NAMES, BodyModel  # noqa: E402
from bridge.rotations import matrix_to_axis_angle  # noqa: E402
from bridge.skeleton import JOINT_NAMES, NEUTRAL_REST_JOINTS, PARENTS  # noqa: E402

OUT = Path(__file__).resolve().parent / "default_body.npz"

# SMPL joint -> the Anny bone whose head it sits at
JOINT_BONES = {
    "pelvis": "root", "left_hip": "upperleg01.L", "right_hip": "upperleg01.R",
    "spine1": "spine04", "left_knee": "lowerleg01.L", "right_knee": "lowerleg01.R",
    "spine2": "spine02", "left_ankle": "foot.L", "right_ankle": "foot.R", "spine3": "spine01",
    "left_foot": "toe3-1.L", "right_foot": "toe3-1.R", "neck": "neck01",
    "left_collar": "clavicle.L", "right_collar": "clavicle.R", "head": "head",
    "left_shoulder": "upperarm01.L", "right_shoulder": "upperarm01.R",
    "left_elbow": "lowerarm01.L", "right_elbow": "lowerarm01.R",
    "left_wrist": "wrist.L", "right_wrist": "wrist.R",
    "left_hand": "finger3-1.L", "right_hand": "finger3-1.R",
}


def weight_bones(side: str) -> dict[str, list[str]]:
    s = "." + side
    left = side == "L"
    j = (lambda name: ("left_" if left else "right_") + name)
    return {
        j("hip"): ["upperleg01" + s, "upperleg02" + s],
        j("knee"): ["lowerleg01" + s, "lowerleg02" + s],
        j("ankle"): ["foot" + s],
        j("foot"): [f"toe1-{k}{s}" for k in (1, 2)] + [f"toe{t}-{k}{s}" for t in range(2, 6) for k in range(1, 4)],
        j("collar"): ["clavicle" + s, "shoulder01" + s],
        j("shoulder"): ["upperarm01" + s, "upperarm02" + s],
        j("elbow"): ["lowerarm01" + s, "lowerarm02" + s],
        j("wrist"): ["wrist" + s] + [f"metacarpal{m}{s}" for m in range(1, 5)],
        j("hand"): [f"finger{f}-{k}{s}" for f in range(1, 6) for k in range(1, 4)],
    }


# SMPL joint -> the Anny bones whose weights it takes
WEIGHT_BONES = {
    "pelvis": ["root", "pelvis.L", "pelvis.R", "spine05"],
    "spine1": ["spine04", "spine03"], "spine2": ["spine02"], "spine3": ["spine01"],
    "neck": ["neck01", "neck02", "neck03"], "head": ["head", "eye.L", "eye.R"],
    **weight_bones("L"), **weight_bones("R"),
}

ANNY_TO_SMPL_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def anny_rest(phenotype: dict | None = None):
    """Step 1: vertices (V,3), triangles (F,3), bone labels, bone heads (B,3), per-vertex
    bone indices and weights (V,K), in Anny's axes."""
    import anny

    warnings.filterwarnings("ignore", category=DeprecationWarning)
    model = anny.Anny()
    with torch.no_grad():
        out = model(phenotype_kwargs=phenotype) if phenotype else model()
    return (out["rest_vertices"][0].double().numpy(), model.get_triangular_faces().numpy(),
            list(model.bone_labels), out["rest_bone_heads"][0].double().numpy(),
            model.vertex_bone_indices.numpy(), model.vertex_bone_weights.double().numpy())


def merge_weights(labels, bone_idx, bone_w):
    """Step 3: (V, 24) SMPL weights from Anny's per-vertex (bone, weight) lists."""
    to_joint = {}
    for joint, bones in WEIGHT_BONES.items():
        for b in bones:
            if b not in labels:
                raise SystemExit(f"Anny has no bone '{b}' (table WEIGHT_BONES)")
            to_joint[labels.index(b)] = JOINT_NAMES.index(joint)
    missing = sorted(set(range(len(labels))) - set(to_joint))
    if missing:
        raise SystemExit(f"Anny bones not in WEIGHT_BONES: {[labels[i] for i in missing]}")
    table = np.array([to_joint[i] for i in range(len(labels))])
    W = np.zeros((bone_idx.shape[0], 24))
    np.add.at(W, (np.repeat(np.arange(bone_idx.shape[0]), bone_idx.shape[1]), table[bone_idx].ravel()),
              bone_w.ravel())
    return W


def minimal_rotation(a, b):
    """Rotation matrix taking direction a to direction b (both 3-vectors)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def t_pose(body: BodyModel):
    """Step 4: the SMPL poses (24, 3) turning each arm chain straight out along ±X."""
    J = body.rest_joints.double().numpy()
    G = {j: np.eye(3) for j in range(24)}  # global rotations, parents first
    local = np.tile(np.eye(3), (24, 1, 1))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        chain = [JOINT_NAMES.index(f"{side}_{n}") for n in ("shoulder", "elbow", "wrist", "hand")]
        for joint, child in zip(chain[:-1], chain[1:]):
            parent_G = G[PARENTS[joint]]
            current = parent_G @ (J[child] - J[joint])  # bone direction after the parents turned
            R_global = minimal_rotation(current, np.array([sign, 0.0, 0.0])) @ parent_G
            local[joint] = parent_G.T @ R_global
            G[joint] = R_global
    return matrix_to_axis_angle(torch.from_numpy(local)).float()


def segments(v, W, J):
    """Step 6: per-vertex labels (SEGMENT_NAMES indices) for a clothed-mannequin look:
    shoes below the ankles, trousers on the legs and hips, a short-sleeved shirt on the torso
    and upper arms, hair on the back and top of the head, skin elsewhere."""
    idx = {n: i for i, n in enumerate(SEGMENT_NAMES)}
    owner = W.argmax(1)
    name = np.array(JOINT_NAMES)[owner]
    y = v[:, 1]
    label = np.full(v.shape[0], idx["skin"])
    waist = J[JOINT_NAMES.index("pelvis"), 1] + 0.07
    ankle_y = J[[7, 8], 1].mean() + 0.03
    legs = np.isin(name, ["left_hip", "right_hip", "left_knee", "right_knee"]) | (
        (name == "pelvis") & (y < waist))
    label[legs] = idx["lower_clothing"]
    shirt = np.isin(name, ["spine1", "spine2", "spine3", "left_collar", "right_collar",
                           "left_shoulder", "right_shoulder"]) | ((name == "pelvis") & (y >= waist))
    label[shirt] = idx["upper_clothing"]
    label[np.isin(name, ["left_ankle", "right_ankle", "left_foot", "right_foot"]) | (y < ankle_y)] = idx["shoes"]
    head = J[JOINT_NAMES.index("head")]
    rel = v - head
    hair = (np.isin(name, ["head"])) & ((rel[:, 1] > 0.10) | ((rel[:, 2] < -0.02) & (rel[:, 1] > -0.02)))
    label[hair] = idx["hair"]
    return label


def build_body(phenotype: dict | None = None) -> BodyModel:
    """Steps 1-6 for an Anny phenotype (None: the neutral one, the default body)."""
    v, faces, labels, heads, bone_idx, bone_w = anny_rest(phenotype)
    # 2.
    v = v @ ANNY_TO_SMPL_AXES.T
    heads = heads @ ANNY_TO_SMPL_AXES.T
    # 3.
    J = np.stack([heads[labels.index(JOINT_BONES[n])] for n in JOINT_NAMES])
    W = merge_weights(labels, bone_idx, bone_w)
    a_pose = BodyModel(v, faces, W, rest_joints=J, name="Anny A-pose")
    # 4.
    out = a_pose.forward(t_pose(a_pose)[None])
    v, J = out.vertices[0].double().numpy(), out.joints[0].double().numpy()
    # 5.
    shift = np.asarray(NEUTRAL_REST_JOINTS)[0] - J[0]
    v, J = v + shift, J + shift
    # 6.
    return BodyModel(v, faces, W, rest_joints=J, segments=segments(v, W, J),
                     name="Anny " + (",".join(f"{k}={x:g}" for k, x in phenotype.items()) if phenotype else "neutral"))


def main():
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--phenotype", default="", help="Anny phenotype, e.g. gender=0.1,weight=0.8 (default: neutral)")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    phenotype = {k: float(x) for k, x in (item.split("=") for item in args.phenotype.split(",") if item)}
    body = build_body(phenotype or None)
    out = Path(args.out)
    if out.exists():
        out.unlink()
    body.save(out)
    v, seg = body.arrays["v_template"], body.arrays["segments"]
    height = v[:, 1].max() - v[:, 1].min()
    counts = {n: int((seg == i).sum()) for i, n in enumerate(SEGMENT_NAMES)}
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB): {v.shape[0]} vertices, {body.faces.shape[0]} triangles, "
          f"height {height:.3f} m, segments {counts}")


if __name__ == "__main__":
    main()
