"""What a bare array holds when its shape alone does not say: SMPL parameter arrays, joints
flattened into columns, batches of samples, and HumanML3D features still z-normalised.

Each decision comes with its reason, which ``info`` prints; where the content cannot settle
it, :class:`AmbiguousLayout` names the choices and the flag, and nothing is guessed.
"""

from __future__ import annotations

import numpy as np

from bridge.errors import MotionFormatError
from bridge.skeleton import HEIGHT_RANGE, NUM_JOINTS, bone_lengths, body_height, degenerate_bones

__all__ = ["SMPL_LAYOUTS", "AmbiguousLayout", "smpl_layout", "pick_sample", "normalised_reason"]

# --layout for (T, C) arrays of SMPL parameters: the columns, in order
SMPL_LAYOUTS = {"poses": "axis-angle poses (T, 66 or 72)", "poses+trans": "72 poses, then 3 of translation (T, 75)",
                "poses+trans+betas": "72 poses, 3 of translation, then 10 betas (T, 85)",
                "joints": "joint positions x, y, z per joint (T, 66 or 72)"}
_WIDTHS = {"poses": (66, 72), "poses+trans": (75,), "poses+trans+betas": (85,), "joints": (66, 72)}
SMPL_WIDTHS = (66, 72, 75, 85)


class AmbiguousLayout(MotionFormatError):
    """The content fits several layouts (or none well enough): the user chooses with --layout."""


def _human_joints(P: np.ndarray) -> str | None:
    """Why joint positions (T, 22|24, 3) are not a person's skeleton, or None if they could be:
    bones of zero length or unlike a person's proportions, a height no unit makes human, or
    bone lengths that change over the frames (a skeleton keeps them to a few per cent)."""
    problem = degenerate_bones(P)
    if problem:
        return problem
    h = body_height(P)
    lo, hi = HEIGHT_RANGE
    if not any(lo <= h * s <= hi for s in (1.0, 0.01, 0.001)):
        return f"a body {h:.3g} units tall"
    if len(P) > 1:
        L = bone_lengths(P)
        spread = float(np.median(L.std(0) / np.maximum(L.mean(0), 1e-12)))
        if spread > 0.1:
            return f"bone lengths that change by {100 * spread:.0f}% over the frames"
    return None


def smpl_layout(path, arr: np.ndarray, layout: str | None) -> tuple[str, str]:
    """(layout, reason) of an SMPL parameter array (T, 66|72|75|85): the given `layout`, after
    checking it fits the width, or the one the content shows. 66 and 72 columns are either
    axis-angle poses or joint positions: joints when they form a person's skeleton (constant
    bone lengths, human proportions and height), poses when they do not and every rotation
    is at most 2 pi; neither raises AmbiguousLayout with the choices."""
    T, C = arr.shape
    if layout is not None:
        if layout not in SMPL_LAYOUTS:
            raise MotionFormatError(f"--layout: expected one of {', '.join(SMPL_LAYOUTS)}, got {layout!r}")
        if C not in _WIDTHS[layout]:
            raise MotionFormatError(f"{path}: --layout {layout}: expects {' or '.join(map(str, _WIDTHS[layout]))} "
                                    f"columns, the array has {C}")
        return layout, "given by --layout"
    if C == 75:
        return "poses+trans", "75 columns: SMPL's 72 pose values and 3 of translation"
    if C == 85:
        betas = arr[:, 75:]
        if T > 1 and np.abs(betas - betas[0]).max() > 1e-6:
            raise AmbiguousLayout(f"{path}: 85 columns, but columns 75-84 change over the frames, so they are not "
                                  f"SMPL's betas; give --layout ({', '.join(SMPL_LAYOUTS)})")
        return "poses+trans+betas", "85 columns: 72 pose values, 3 of translation, 10 betas constant over the frames"
    why_not_joints = _human_joints(arr.reshape(T, C // 3, 3).astype(np.float64))
    if why_not_joints is None:
        return "joints", f"{C} columns that form a person's skeleton of {C // 3} joints (constant bone lengths)"
    angles = np.linalg.norm(arr.reshape(T, C // 3, 3), axis=-1)
    if angles.max() <= 2 * np.pi + 1e-6:
        return "poses", (f"{C} columns read as {C // 3} joints would give {why_not_joints}; as axis-angle every "
                         f"rotation is at most {angles.max():.2f} rad")
    raise AmbiguousLayout(f"{path}: a ({T}, {C}) array is neither a skeleton ({why_not_joints}) nor axis-angle poses "
                          f"(a rotation of {angles.max():.3g} rad); give --layout "
                          f"({', '.join(k for k in SMPL_LAYOUTS if C in _WIDTHS[k])}) if it is one")


def pick_sample(path, arr: np.ndarray, sample: int, core: int) -> np.ndarray:
    """One sample of an array with a leading batch axis (core + 1 dimensions), or the array
    itself when it has `core` dimensions."""
    if arr.ndim == core:
        return arr
    if not 0 <= sample < arr.shape[0]:
        raise MotionFormatError(f"{path}: sample {sample} out of range: the file has {arr.shape[0]} samples "
                                f"(--sample 0..{arr.shape[0] - 1})")
    return arr[sample]


def normalised_reason(joints: np.ndarray, features: np.ndarray) -> str | None:
    """Why HumanML3D features look z-normalised, from the joints (T, J, 3) they decode to and the
    features (T, D) themselves, or None. De-normalised features hold metres: the root 0.1-2 m
    above the floor, joints within 2 m of the root, a skeleton of constant bone lengths.
    Normalised ones hold unit-variance scores."""
    J = joints.shape[1]
    unit = 1000.0 if J == 21 else 1.0  # KIT-ML's features are in millimetres
    ric = features[:, 4:4 + 3 * (J - 1)] / unit
    far = float(np.mean(np.abs(ric) > 2.0))
    height = float(np.median(features[:, 3])) / unit
    problem = _human_joints(joints) if J in (22, NUM_JOINTS) else None
    reasons = []
    if far > 0.001:
        reasons.append(f"{100 * far:.1f}% of joint coordinates lie over 2 m from the root")
    if not 0.05 <= height <= 2.5:
        reasons.append(f"the root height is {height:.2f} m")
    if problem and (reasons or "change by" in problem):
        reasons.append(f"they decode to {problem}")
    return "; ".join(reasons) if reasons else None
