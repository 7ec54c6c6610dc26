"""Reading the motions text-to-motion models write, and writing what animation tools read.

:func:`load_motion` detects the format from the file's content (``format=`` overrides):

=================  ===================================================================
format             content
=================  ===================================================================
``mdm_results``    MDM/PriorMDM ``results.npy``: pickled dict, ``motion`` [N, J, 3, T] xyz
``mdm_smpl``       MDM ``*_smpl_params.npy`` (``visualize/render_mesh.py``): ``thetas``
                   [24, 6, T] 6D "rows", ``root_translation`` [3, T]. PriorMDM's copy of
                   that script adds the root translation to the mesh twice; the file's
                   ``root_translation`` itself is the SMPL translation either way.
``rot6d``          raw MDM output [B, 25, 6, T] or [25, 6, T]: 24 6D rotations + [x, y, z, 0, 0, 0]
``humanml3d``      HumanML3D features [T, 263], or KIT-ML's [T, 251] (see :mod:`bridge.humanml3d`)
``joints``         joint positions [T, 22 or 24, 3] (MLD, MotionDiffuse, HumanML3D ``new_joints``),
                   or KIT-ML's [T, 21, 3] in millimetres
``amass``          AMASS ``.npz``: ``poses`` (T, 156 / 165 / 72 / 66), ``trans``, Z up
``aistpp``         AIST++ ``.pkl``: ``smpl_poses`` (T, 72), ``smpl_trans``, ``smpl_scaling``; 60 fps
``edge``           EDGE ``.pkl``: ``smpl_poses`` (T, 72), ``smpl_trans`` in metres, ``full_pose``
                   (T, 24, 3) joints; Z up (EDGE turns AIST++ by +90° about x); 30 fps
``bailando``       Bailando's ``np.save`` of ``{"pred_position": (T, 72)}`` (24 SMPL joints,
                   metres, Y up), often named ``*.pkl.npy``; 60 fps
``finedance``      FineDance: ``.npy`` (T, 315) translation + 52 SMPL-H joints as 6D rows,
                   or (T, 319) with 4 foot contacts first; ``.pkl`` ``smpl_poses`` (T, 156),
                   ``smpl_trans``; Y up, 30 fps; hands reduced to SMPL's two hand joints
``bvh``            BVH with SMPL joint names (as :func:`save_motion` writes)
=================  ===================================================================

Joint positions go through :func:`bridge.ik.joints_to_smpl`; KIT-ML's 21 joints (in
``mdm_results``, ``humanml3d`` and ``joints``) are first mapped onto SMPL's by :mod:`bridge.humanml3d`.
Before solving, a skeleton with zero-length bones or unlike a person's is refused (naming the
frames and joints), and the motion is centred, so precision does not depend on where the
capture was (the placement is restored in ``trans``).

Units and up axis (options ``units`` = "m" | "cm" | "mm" | "auto" and ``up`` = "y" | "z" |
"auto"). Where the format does not fix them — ``joints`` arrays (units and up axis) and BVH
(units) — "auto" infers them from the skeleton (:func:`bridge.skeleton.infer_units`, the body
height from its bones; :func:`~bridge.skeleton.infer_up`, the pelvis-to-head direction and the
feet) and says on stderr what it changed. Formats that fix them keep theirs (HumanML3D and MDM
metres Y up, AMASS and EDGE Z up, BVH Y up as written) unless the option is given.
Pickled inputs are read with :mod:`bridge.safe_pickle`. Every error names the file and key, the expected and found shape.
"""

from __future__ import annotations

import inspect
import logging
import pickle
from pathlib import Path

import numpy as np

from bridge.errors import MotionFormatError, UserError
from bridge.motion import Z_UP_TO_Y_UP, Motion, change_frame, check_array, save_motion
from bridge.rotations import rot6d_to_axis_angle
from bridge.humanml3d import KIT_FPS, KIT_JOINTS, kit_to_smpl_joints
from bridge.safe_pickle import load_npy, load_npz, load_pickle
from bridge.skeleton import (NEUTRAL_REST_JOINTS, NUM_JOINTS, PARENTS, UNITS, UP_TO_Y, body_height, bone_lengths,
                             degenerate_bones, infer_units, infer_up)

__all__ = ["load_motion", "save_motion", "describe", "mdm_layout", "FORMATS", "LAYOUTS", "change_frame"]

FORMATS = ("mdm_results", "mdm_smpl", "rot6d", "humanml3d", "joints", "amass", "aistpp", "edge", "bailando",
           "finedance", "bvh")
LAYOUTS = {
    "mdm_results": "MDM/PriorMDM results.npy: motion [N, J, 3, T] joint positions, 20 fps",
    "mdm_smpl": "MDM *_smpl_params.npy: thetas [24, 6, T] 6D rotations, root_translation [3, T]",
    "rot6d": "raw MDM output [B, 25, 6, T]: 24 6D rotations + root translation",
    "humanml3d": "HumanML3D [T, 263] (or KIT-ML [T, 251]) features",
    "joints": "joint positions [T, J, 3]",
    "amass": "AMASS npz: poses, trans (Z up), mocap_framerate",
    "aistpp": "AIST++ pkl: smpl_poses (T, 72), smpl_trans, smpl_scaling; 60 fps",
    "edge": "EDGE pkl: smpl_poses (T, 72), smpl_trans in metres, full_pose; Z up, 30 fps",
    "bailando": "Bailando npy: pred_position (T, 72) joint positions; 60 fps",
    "finedance": "FineDance: translation + 52 SMPL-H joints (6D npy or axis-angle pkl); 30 fps",
    "bvh": "BVH with SMPL joint names",
}
FINEDANCE_HANDS = (22, 37)  # SMPL-H's first left- and right-hand joints stand for SMPL's hands
_JOINT_COUNTS = (KIT_JOINTS, 22, NUM_JOINTS)  # position formats: KIT-ML, HumanML3D, SMPL

# --------------------------------------------------------------------------------------------
# Detection


def _read_raw(path: Path):
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return None
    if suffix == ".pkl":
        return load_pickle(path)
    if suffix == ".npz":
        return load_npz(path)
    if suffix == ".npy":
        return load_npy(path)
    raise MotionFormatError(f"{path}: unknown motion file extension {suffix!r}; expected .npy, .npz, .pkl or .bvh")


def _detect(path: Path, raw) -> str:
    if raw is None:
        return "bvh"
    if isinstance(raw, dict):
        if "smpl_poses" in raw:
            if "full_pose" in raw:
                return "edge"
            return "finedance" if np.shape(raw["smpl_poses"])[-1:] == (156,) else "aistpp"
        if "pred_position" in raw:
            return "bailando"
        if "poses" in raw:
            return "amass"
        if "thetas" in raw or "root_translation" in raw:
            return "mdm_smpl"
        if "motion" in raw:
            return "mdm_results"
        raise MotionFormatError(f"{path}: a dict with keys {sorted(raw)} is no known motion format "
                                "(expected 'motion', 'thetas', 'poses' or 'smpl_poses')")
    shape = tuple(np.shape(raw))
    if len(shape) == 2 and shape[1] in (263, 251):
        return "humanml3d"
    if len(shape) == 2 and shape[1] in (315, 319):
        return "finedance"
    if len(shape) in (3, 4) and shape[-3:-1] == (25, 6):
        return "rot6d"
    if len(shape) == 3 and shape[2] == 3:
        return "joints"
    raise MotionFormatError(f"{path}: an array of shape {shape} is no known motion format (expected [T, 263|251] "
                            "features, [T, 21|22|24, 3] joints or [B, 25, 6, T] 6D rotations)")


# --------------------------------------------------------------------------------------------
# Readers: (path, raw, options) -> Motion


def _count(path, raw, key, default, n):
    value = raw.get(key, default)
    try:
        count = int(np.asarray(value).item())
    except (TypeError, ValueError):
        raise MotionFormatError(f"{path}: {key}: expected a whole number, found {value!r:.60}") from None
    if not 1 <= count <= n:
        raise MotionFormatError(f"{path}: {key}: expected 1..{n} (the file holds {n} motions), found {count}")
    return count


def _layout(path, raw):
    """(motions N, samples, repetitions, prompts per motion) of an MDM results dict. `text` may
    be a list of prompts (one per motion, or per sample) or one string for all."""
    motion = raw["motion"]
    if not hasattr(motion, "shape") or len(motion.shape) != 4:
        raise MotionFormatError(f"{path}: motion: expected shape [N, J, 3, T], found {getattr(motion, 'shape', type(motion))}")
    n = int(motion.shape[0])
    if n == 0:
        raise MotionFormatError(f"{path}: motion: the file holds no motions")
    num_samples = _count(path, raw, "num_samples", n, n)
    num_reps = _count(path, raw, "num_repetitions", max(n // num_samples, 1), n)
    if num_samples * num_reps > n:
        raise MotionFormatError(f"{path}: num_samples {num_samples} x num_repetitions {num_reps} is more than "
                                f"the {n} motions in 'motion'")
    texts = raw.get("text", "")
    if isinstance(texts, str):
        prompts = [texts] * n
    elif isinstance(texts, (list, tuple, np.ndarray)):
        prompts = [str(t) for t in texts]
        prompts = (prompts * (n // max(len(prompts), 1) + 1))[:n] if prompts else [""] * n
    else:
        raise MotionFormatError(f"{path}: text: expected a list of prompts or a string, found {type(texts).__name__}")
    return n, num_samples, num_reps, prompts


def _pick(path, raw, sample, repetition):
    n, num_samples, num_reps, _ = _layout(path, raw)
    if not 0 <= sample < num_samples:
        raise MotionFormatError(f"{path}: sample {sample} out of range: the file has {num_samples} samples")
    if not 0 <= repetition < num_reps:
        raise MotionFormatError(f"{path}: repetition {repetition} out of range: the file has {num_reps} repetitions")
    return repetition * num_samples + sample


log = logging.getLogger("motion2avatar")
UP_OPTIONS = ("y", "z", "auto")


def _check_conventions(path, units, up):
    if units not in (*UNITS, "auto"):
        raise UserError(f"--units: expected m, cm, mm or auto, got {units!r}")
    if up not in UP_OPTIONS:
        raise UserError(f"--up: expected y, z or auto, got {up!r}")


def _conventions(path, P, units, up, infer: bool):
    """SMPL-order positions P (T, 22|24, 3), float64, in the file's units and axes -> metres, Y
    up, and what was taken. `infer`: whether "auto" may infer (the format does not fix them);
    otherwise "auto" keeps metres and Y up."""
    L = bone_lengths(P)  # once: the checks and the height all come from bone lengths
    problem = degenerate_bones(P, L)
    if problem:
        raise MotionFormatError(f"{path}: {problem}")
    notes = []
    try:
        if units == "auto":
            units = infer_units(P, L)[0] if infer else "m"
            if units != "m":
                notes.append(f"read as {dict(cm='centimetres', mm='millimetres')[units]}")
        if units != "m":
            P = P * UNITS[units]
        if up == "auto":
            up = infer_up(P) if infer else "y"
            if up != "y":
                notes.append(f"read as {up.upper()} up")
    except ValueError as e:
        raise MotionFormatError(f"{path}: {e}") from None
    height = body_height(P, L) * UNITS[units]  # bone lengths: the same in any axes
    if notes:
        log.warning(f"{path}: {' and '.join(notes)}, inferred from the skeleton (body height {height:.2f} m; "
                    "--units / --up override)")
    if up != "y":
        P = P @ UP_TO_Y[up].T
    return P, {"units": units, "up": up, "body_height_m": round(height, 3)}


def _solve(path, joints, input_fps, refine, source, rest_joints=None, units="auto", up="auto", infer=False):
    """SMPL poses for position-only formats: SMPL-order joints in metres at HumanML3D's
    20 fps, or KIT-ML's 21 joints in millimetres at 12.5 fps, unless ``input_fps`` says
    otherwise; units and up axis as `_conventions` takes them."""
    from bridge.ik import joints_to_smpl

    _check_conventions(path, units, up)
    fps = 20.0
    P = np.asarray(joints, dtype=np.float64)
    if P.shape[1] == KIT_JOINTS:
        P, fps = kit_to_smpl_joints(P), KIT_FPS
    P, conventions = _conventions(path, P, units, up, infer)
    centre = P[0, 0].copy()  # solve near the origin; the placement goes back into trans
    m = joints_to_smpl(P - centre, fps=float(input_fps or fps), rest_joints=rest_joints, refine=refine)
    m.trans = m.trans + centre
    m.source_format = source
    m.conventions = conventions
    return m


def _read_mdm_results(path, raw, sample, repetition, person=0, input_fps=None, refine=False,
                      rest_joints=None, units="auto", up="auto"):
    key = "motion" if person == 0 else "other_motion"
    if key not in raw:
        raise MotionFormatError(f"{path}: {key}: key missing (person={person}); keys are {sorted(raw)}")
    index = _pick(path, raw, sample, repetition)
    motion = check_array(raw[key], key, (None, None, 3, None), source=str(path))
    J = motion.shape[1]
    if J not in _JOINT_COUNTS:
        raise MotionFormatError(f"{path}: motion: expected 21 (KIT-ML), 22 (HumanML3D) or 24 (HumanAct12/UESTC) "
                                f"joints, found {J}")
    T = motion.shape[3]
    length = T
    if "lengths" in raw:
        lengths = check_array(raw["lengths"], "lengths", (motion.shape[0],), source=str(path))
        length = int(lengths[index])
        if not 0 < length <= T:
            raise MotionFormatError(f"{path}: lengths[{index}]: expected 1..{T}, found {length}")
    joints = np.asarray(motion[index, :, :, :length], dtype=np.float64).transpose(2, 0, 1)
    m = _solve(path, joints, input_fps, refine, "mdm_results", rest_joints, units, up)
    m.text = _layout(path, raw)[3][index]
    return m


def _read_mdm_smpl(path, raw, sample, repetition, input_fps=None):
    if "thetas" in raw:
        thetas = check_array(raw["thetas"], "thetas", (NUM_JOINTS, 6, None), source=str(path))
    else:
        thetas = check_array(raw["motion"], "motion", (25, 6, None), source=str(path))[:NUM_JOINTS]
    T = thetas.shape[2]
    if "root_translation" in raw:
        trans = check_array(raw["root_translation"], "root_translation", (3, T), source=str(path)).T
    else:
        trans = check_array(raw["motion"], "motion", (25, 6, T), source=str(path))[NUM_JOINTS, :3].T
    poses = rot6d_to_axis_angle(np.asarray(thetas, np.float64).transpose(2, 0, 1))
    text = raw.get("text", "")
    return Motion(poses=poses, trans=trans, fps=float(input_fps or 20.0), source_format="mdm_smpl",
                  text=str(text[0] if isinstance(text, (list, tuple)) and text else text))


def _read_rot6d(path, raw, sample, repetition, input_fps=None):
    arr = np.asarray(raw, dtype=np.float64)
    if arr.ndim == 4:
        if not 0 <= sample < arr.shape[0]:
            raise MotionFormatError(f"{path}: sample {sample} out of range: the file has {arr.shape[0]} samples")
        arr = arr[sample]
    arr = check_array(arr, "array", (25, 6, None), source=str(path))
    poses = rot6d_to_axis_angle(arr[:NUM_JOINTS].transpose(2, 0, 1))
    return Motion(poses=poses, trans=arr[NUM_JOINTS, :3].T, fps=float(input_fps or 20.0), source_format="rot6d")


def _read_humanml3d(path, raw, sample, repetition, input_fps=None, mean=None, std=None, refine=False,
                    rest_joints=None, units="auto", up="auto"):
    from bridge.humanml3d import features_to_joints

    feats = check_array(raw, "array", (None, None), source=str(path))
    if mean is not None and not hasattr(mean, "shape"):
        mean = np.load(mean)
    if std is not None and not hasattr(std, "shape"):
        std = np.load(std)
    return _solve(path, features_to_joints(feats, mean=mean, std=std), input_fps, refine, "humanml3d",
                  rest_joints, units, up)


def _read_joints(path, raw, sample, repetition, input_fps=None, refine=False, rest_joints=None, units="auto",
                 up="auto"):
    joints = check_array(raw, "array", (None, None, 3), source=str(path), axes=("frame", "joint", "coordinate"))
    if joints.shape[1] not in _JOINT_COUNTS:
        raise MotionFormatError(f"{path}: array: expected [T, 21|22|24, 3] joints, found {joints.shape}")
    if len(joints) == 0:
        raise MotionFormatError(f"{path}: array: expected at least one frame, found 0")
    return _solve(path, joints, input_fps, refine, "joints", rest_joints, units, up, infer=True)


def _rotation_conventions(path, m: Motion, units, up, fixed_up: str) -> Motion:
    """A rotation format's motion in its fixed up axis (or `up`, when given) and units (metres,
    or `units`, when given: only the translation scales)."""
    _check_conventions(path, units, up)
    if units not in ("auto", "m"):
        m.trans = m.trans * UNITS[units]
    return change_frame(m, UP_TO_Y[fixed_up if up == "auto" else up])


def _read_amass(path, raw, sample, repetition, input_fps=None, units="auto", up="auto"):
    poses = check_array(raw["poses"], "poses", (None, None), source=str(path))
    if poses.shape[1] not in (156, 165, 72, 66):
        raise MotionFormatError(f"{path}: poses: expected (T, 156|165|72|66) columns, found {poses.shape}")
    T = len(poses)
    trans = check_array(raw["trans"], "trans", (T, 3), source=str(path)) if "trans" in raw else np.zeros((T, 3))
    full = np.zeros((T, NUM_JOINTS, 3))
    body = poses[:, :66].reshape(T, 22, 3)  # root + 21 body joints in every layout
    full[:, :22] = body
    if poses.shape[1] == 72:
        full[:, 22:] = poses[:, 66:72].reshape(T, 2, 3)
    fps = input_fps
    for key in ("mocap_framerate", "mocap_frame_rate"):
        if fps is None and key in raw:
            fps = float(np.asarray(raw[key]))
    betas = check_array(raw["betas"], "betas", (None,), source=str(path)) if "betas" in raw else None
    m = Motion(poses=full, trans=trans, fps=float(fps or 120.0), betas=betas, source_format="amass")
    return _rotation_conventions(path, m, units, up, "z")


def _read_aistpp(path, raw, sample, repetition, input_fps=None):
    poses = check_array(raw["smpl_poses"], "smpl_poses", (None, 72), source=str(path))
    T = len(poses)
    trans = check_array(raw["smpl_trans"], "smpl_trans", (T, 3), source=str(path))
    scaling = check_array(raw.get("smpl_scaling", [1.0]), "smpl_scaling", (None,), source=str(path))
    if scaling.size != 1 or scaling[0] <= 0:
        raise MotionFormatError(f"{path}: smpl_scaling: expected one positive number, found {scaling}")
    return Motion(poses=poses.reshape(T, NUM_JOINTS, 3), trans=trans / scaling[0], fps=float(input_fps or 60.0),
                  source_format="aistpp")


def _read_edge(path, raw, sample, repetition, input_fps=None):
    poses = check_array(raw["smpl_poses"], "smpl_poses", (None, 72), source=str(path))
    T = len(poses)
    trans = check_array(raw["smpl_trans"], "smpl_trans", (T, 3), source=str(path))
    m = Motion(poses=poses.reshape(T, NUM_JOINTS, 3), trans=trans, fps=float(input_fps or 30.0), source_format="edge")
    return change_frame(m, Z_UP_TO_Y_UP)


def _read_bailando(path, raw, sample, repetition, input_fps=None, refine=False, rest_joints=None, units="auto",
                   up="auto"):
    joints = check_array(raw["pred_position"], "pred_position", (None, 72), source=str(path))
    return _solve(path, joints.reshape(len(joints), NUM_JOINTS, 3), input_fps or 60.0, refine, "bailando",
                  rest_joints, units, up)


def _read_finedance(path, raw, sample, repetition, input_fps=None):
    if isinstance(raw, dict):
        poses = check_array(raw["smpl_poses"], "smpl_poses", (None, 156), source=str(path)).reshape(-1, 52, 3)
        trans = check_array(raw["smpl_trans"], "smpl_trans", (len(poses), 3), source=str(path))
    else:
        arr = check_array(raw, "array", (None, None), source=str(path))
        if arr.shape[1] not in (315, 319):
            raise MotionFormatError(f"{path}: array: expected (T, 315) or (T, 319) FineDance features, found {arr.shape}")
        arr = arr[:, arr.shape[1] - 315:]  # drop the 4 foot contacts
        trans = arr[:, :3]
        poses = rot6d_to_axis_angle(arr[:, 3:].reshape(len(arr), 52, 6))
    full = np.concatenate([poses[:, :22], poses[:, list(FINEDANCE_HANDS)]], axis=1)
    return Motion(poses=full, trans=trans, fps=float(input_fps or 30.0), source_format="finedance")


def _read_bvh(path, raw, sample, repetition, input_fps=None, units="auto", up="auto", refine=False,
              rest_joints=None, bone_map=None):
    """BVH of any humanoid skeleton. This tool's own SMPL skeleton, or SMPL's official names on
    SMPL's bones in its T-pose (smpl2bvh), are read rotation by rotation: Y up as written, the
    units inferred from the rest skeleton unless given. Any other skeleton is mapped onto SMPL's
    joints (:mod:`bridge.skeleton_map`; `bone_map`: a --map JSON file) and its SMPL poses are
    solved from those joints' positions, as for joint arrays (units and up axis inferred)."""
    from bridge.bvh import is_smpl_bvh, parse_bvh, smpl_joint_positions, smpl_rotations
    from bridge.skeleton_map import load_map, match

    _check_conventions(path, units, up)
    bvh = parse_bvh(path)
    if is_smpl_bvh(bvh) and bone_map is None:
        m = Motion(**smpl_rotations(bvh, path), source_format="bvh")
    else:
        smap = match(bvh.names, bvh.parents, overrides=load_map(bone_map) if bone_map else None, source=str(path))
        order = _smpl_order(bvh, smap)
        how = "rotations read as SMPL's" if order else "SMPL poses solved from its joints' positions"
        log.warning(f"{path}: {smap.describe(bvh.names)}; {how} (--map MAP.json overrides)")
        if not order:
            joints = smpl_joint_positions(bvh, smap)
            return _solve(path, joints, input_fps or bvh.fps, refine, "bvh", rest_joints, units, up, infer=True)
        m = Motion(**smpl_rotations(bvh, path, order), source_format="bvh")
    if input_fps:
        m.fps = float(input_fps)
    rest = m.rest_joints[None]
    problem = degenerate_bones(rest)
    if problem:
        raise MotionFormatError(f"{path}: the rest skeleton's {problem}")
    if units == "auto":
        try:
            units = infer_units(rest)[0]
        except ValueError as e:
            raise MotionFormatError(f"{path}: {e}") from None
        if units != "m":
            log.warning(f"{path}: read as {dict(cm='centimetres', mm='millimetres')[units]}, inferred from the "
                        f"skeleton (body height {body_height(rest) * UNITS[units]:.2f} m; --units overrides)")
    m.rest_joints, m.trans = m.rest_joints * UNITS[units], m.trans * UNITS[units]
    if up != "auto":
        m = change_frame(m, UP_TO_Y[up])
    m.conventions = {"units": units, "up": "y" if up == "auto" else up,
                     "body_height_m": round(body_height(m.rest_joints[None]), 3)}
    return m


def _smpl_order(bvh, smap) -> dict | None:
    """{SMPL joint: file joint} when the file's rotations are SMPL's own: SMPL's names for its
    first 22 (or all 24) joints, on SMPL's bones (each the child of its SMPL parent), in a
    T-pose (every rest bone within 20 degrees of SMPL's); else None."""
    from bridge.skeleton import bone_offsets

    b = smap.bones
    J = NUM_JOINTS if 22 in b and 23 in b else 22
    if smap.convention not in ("smpl", "map") or smap.spine or not all(j in b for j in range(J)):
        return None
    parents = bvh.parents
    if any(parents[b[j]] != b[PARENTS[j]] for j in range(1, J)):
        return None
    ref = bone_offsets(NEUTRAL_REST_JOINTS)
    for j in range(1, J):
        o = bvh.offsets[b[j]]
        cos = o @ ref[j] / max(np.linalg.norm(o) * np.linalg.norm(ref[j]), 1e-300)
        if cos < np.cos(np.radians(20.0)):
            return None
    return {j: b[j] for j in range(J)}


_READERS = {"mdm_results": _read_mdm_results, "mdm_smpl": _read_mdm_smpl, "rot6d": _read_rot6d,
            "humanml3d": _read_humanml3d, "joints": _read_joints, "amass": _read_amass,
            "aistpp": _read_aistpp, "edge": _read_edge, "bailando": _read_bailando,
            "finedance": _read_finedance, "bvh": _read_bvh}


def _read(path, format: str | None):
    """(raw content, format) of a motion file, with every read failure as a MotionFormatError."""
    path = Path(path)
    if not path.is_file():
        raise MotionFormatError(f"{path}: no such file")
    if format is not None and format not in FORMATS:
        raise MotionFormatError(f"format: expected one of {', '.join(FORMATS)}, got {format!r}")
    try:
        raw = _read_raw(path)
    except (pickle.UnpicklingError, EOFError, OSError, ValueError) as e:
        if isinstance(e, UserError):
            raise
        msg = str(e)
        raise MotionFormatError(msg if msg.startswith(str(path)) else f"{path}: could not be read: {msg}") from None
    return raw, format or _detect(path, raw)


def load_motion(path, *, format: str | None = None, sample: int = 0, repetition: int = 0, **options) -> Motion:
    """Read any supported motion file as SMPL poses (see the module docstring for formats).

    Options: ``input_fps`` (override the format's frame rate), ``person`` (1 = PriorMDM's
    ``other_motion``), ``mean`` / ``std`` (HumanML3D de-normalisation, arrays or .npy paths),
    ``refine`` (IK refinement for position inputs), ``rest_joints`` ((24, 3) skeleton to solve
    position inputs on, e.g. the avatar's; formats that carry rotations ignore it), ``units``
    and ``up`` (see the module docstring).
    """
    raw, fmt = _read(path, format)
    reader = _READERS[fmt]
    accepted = set(inspect.signature(reader).parameters)
    if "rest_joints" not in accepted:
        options.pop("rest_joints", None)
    for key in ("units", "up"):  # "auto" everywhere; a given value only where the format can take it
        if key not in accepted and options.get(key, "auto") == "auto":
            options.pop(key, None)
        elif key not in accepted:
            raise MotionFormatError(f"{path}: format {fmt} fixes its {'units' if key == 'units' else 'axes'}: "
                                    f"--{key} does not apply")
    unknown = sorted(set(options) - accepted)
    if unknown:
        raise MotionFormatError(f"{path}: format {fmt} takes no option {', '.join(unknown)}")
    return _run(reader, path, fmt, raw, sample, repetition, **options)


def _run(reader, path, fmt, raw, sample, repetition, **options) -> Motion:
    """A reader's result, with what its content can make go wrong reported as the file's fault:
    a missing key, or values of the wrong kind or shape (from a damaged file, or one forced
    through `format=` that holds something else)."""
    try:
        return reader(Path(path), raw, sample, repetition, **options)
    except KeyError as e:
        raise MotionFormatError(f"{path}: {e.args[0]}: key missing for format {fmt}") from None
    except MotionFormatError:
        raise
    except ValueError as e:  # e.g. the IK on an empty motion: still the file's fault
        raise MotionFormatError(f"{path}: {e}") from None
    except (IndexError, TypeError, AttributeError) as e:  # values of another layout than the format's
        raise MotionFormatError(f"{path}: not readable as {fmt} ({type(e).__name__}: {e})") from None


def mdm_layout(path):
    """(samples, repetitions, prompt of each motion) of an MDM results file, from one read and
    without solving IK; None for a file of any other format (MDM writes .npy: other files are
    not read)."""
    if Path(path).suffix.lower() != ".npy":
        return None
    raw, fmt = _read(path, None)
    if fmt != "mdm_results":
        return None
    _, samples, repetitions, prompts = _layout(path, raw)
    return samples, repetitions, prompts


def describe(path) -> dict:
    """Format, frames, fps and prompt of a motion file; for MDM results, samples x repetitions,
    lengths and prompts without solving IK for every sample."""
    raw, fmt = _read(path, None)
    info = {"file": str(path), "format": fmt, "layout": LAYOUTS[fmt]}
    if fmt == "mdm_results":
        motion = raw["motion"]
        n, samples, repetitions, prompts = _layout(path, raw)
        info.update(samples=samples, repetitions=repetitions, joints=int(motion.shape[1]),
                    max_frames=int(motion.shape[3]), fps=KIT_FPS if motion.shape[1] == KIT_JOINTS else 20.0)
        if "text" in raw:
            info["prompts"] = prompts[:samples]
        if "lengths" in raw:
            info["lengths"] = [int(v) for v in np.asarray(raw["lengths"])]
        first = np.asarray(motion[0], dtype=np.float64).transpose(2, 0, 1)
        if first.shape[1] == KIT_JOINTS:
            first = kit_to_smpl_joints(first)
        info.update(units="m", up="y", body_height_m=round(body_height(first), 3))  # as the format fixes them
        return info
    m = _run(_READERS[fmt], path, fmt, raw, 0, 0)
    info.update(frames=m.num_frames, fps=m.fps, seconds=round(m.num_frames / m.fps, 3))
    if m.conventions:
        info.update(m.conventions)
    if m.text:
        info["prompt"] = m.text
    return info
