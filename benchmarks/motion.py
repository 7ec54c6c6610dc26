"""IK accuracy and speed on MDM's real output, and HumanML3D decoding speed.

Needs ../shared/fixtures/mdm_humanml3d_results.npy (all 30 motions). Prints JSON lines:
- ik_accuracy: bone-direction error (mean, p99, max, degrees), FK(IK(joints)) MPJPE (cm) with
  the input's median bone lengths, and local-rotation jumps above 30 degrees that the input's
  bone directions do not show. A joint's local rotation is R_j = G_p^T G_j, so its change is
  at most the change of its parent's global rotation plus its own; the input shows the change
  of a global rotation G_k as the largest change of direction among the bones it orients
  (k's child bones and their children). A jump is unexplained when it is > 30 degrees and
  > 30 + shown(j) + shown(parent). The stricter count that ignores the parent
  (``jumps_vs_own_bones_only``) is printed too;
- ik_speed: analytic frames/s; refinement seconds for the longest motion;
- humanml3d_decode: frames/s of features_to_joints on 100,000 frames.

Run: python benchmarks/motion.py
"""

import json
import time
from pathlib import Path

import numpy as np

from bridge.humanml3d import features_to_joints
from bridge.ik import joints_to_smpl
from bridge.rotations import axis_angle_to_matrix
from bridge.safe_pickle import load_npy
from bridge.skeleton import PARENTS

FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "mdm_humanml3d_results.npy"
CHILDREN = {j: [c for c in range(22) if PARENTS[c] == j] for j in range(22)}


def angle_between(a, b):
    c = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def rotation_change(R):
    rel = np.einsum("...ki,...kl->...il", R[:-1], R[1:])
    return np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def main():
    d = load_npy(FIXTURE)
    motions = [d["motion"][i].transpose(2, 0, 1)[: d["lengths"][i]].astype(np.float64) for i in range(len(d["motion"]))]
    dirs, mpjpe, unexplained, own_only, checked = [], [], 0, 0, 0
    t_ik, frames = 0.0, 0
    for P in motions:
        t0 = time.perf_counter()
        m = joints_to_smpl(P, fps=20)
        t_ik += time.perf_counter() - t0
        frames += len(P)
        Q = m.joints()[:, :22]
        mpjpe.append(np.linalg.norm(Q - P, axis=-1).mean())
        dirs.append(np.stack([angle_between(P[:, j] - P[:, PARENTS[j]], Q[:, j] - Q[:, PARENTS[j]]) for j in range(1, 22)], 1).ravel())
        R = axis_angle_to_matrix(m.poses)
        shown = {}
        for j in range(22):
            bones = [(j, c) for c in CHILDREN[j]] + [(c, g) for c in CHILDREN[j] for g in CHILDREN[c]]
            if bones:
                shown[j] = np.max([angle_between(P[:-1, b] - P[:-1, a], P[1:, b] - P[1:, a]) for a, b in bones], 0)
        for j in shown:
            jump = rotation_change(R[:, j])
            parent = shown[PARENTS[j]] if j > 0 else 0.0
            unexplained += int(((jump > 30) & (jump > shown[j] + parent + 30)).sum())
            own_only += int(((jump > 30) & (jump > shown[j] + 30)).sum())
            checked += len(jump)
    dirs = np.concatenate(dirs)
    print(json.dumps({"bench": "ik_accuracy", "motions": len(motions), "frames": frames,
                      "bone_direction_error_deg": {"mean": round(float(dirs.mean()), 3),
                                                   "p99": round(float(np.percentile(dirs, 99)), 3),
                                                   "max": round(float(dirs.max()), 3)},
                      "mpjpe_cm": {"mean": round(100 * float(np.mean(mpjpe)), 3), "max": round(100 * float(np.max(mpjpe)), 3)},
                      "unexplained_jumps_over_30deg": unexplained, "jumps_vs_own_bones_only": own_only,
                      "joint_frames_checked": checked}))
    longest = max(motions, key=len)
    t0 = time.perf_counter()
    joints_to_smpl(longest, fps=20, refine=True)
    t_ref = time.perf_counter() - t0
    print(json.dumps({"bench": "ik_speed", "analytic_frames_per_s": round(frames / t_ik),
                      "refine_seconds": round(t_ref, 3), "refine_frames": len(longest)}))
    feats = np.random.default_rng(0).normal(size=(100_000, 263)).astype(np.float32) * 0.01
    features_to_joints(feats[:1000])
    t0 = time.perf_counter()
    features_to_joints(feats)
    print(json.dumps({"bench": "humanml3d_decode", "frames": len(feats),
                      "frames_per_s": round(len(feats) / (time.perf_counter() - t0))}))


if __name__ == "__main__":
    main()
