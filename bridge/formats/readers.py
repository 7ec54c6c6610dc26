"""The readers of :mod:`bridge.formats`, one per format: (path, raw content, sample, repetition,
options) -> :class:`~bridge.motion.Motion`, and what several of them share (MDM's samples x
repetitions, units and axes of joint positions, the IK solve)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from bridge.errors import MotionFormatError, UserError
from bridge.formats.layouts import pick_sample
from bridge.humanml3d import KIT_FPS, KIT_JOINTS, kit_to_smpl_joints
from bridge.motion import Z_UP_TO_Y_UP, Motion, change_frame, check_array
from bridge.rotations import rot6d_to_axis_angle
from bridge.safe_pickle import load_npy
from bridge.skeleton import (NEUTRAL_REST_JOINTS, NUM_JOINTS, PARENTS, UNITS, UP_TO_Y, body_height, bone_lengths,
                             degenerate_bones, infer_units, infer_up)

FINEDANCE_HANDS = (22, 37)  # SMPL-H's first left- and right-hand joints stand for SMPL's hands
_JOINT_COUNTS = (KIT_JOINTS, 22, NUM_JOINTS)  # position formats: KIT-ML, HumanML3D, SMPL
_FEATURE_WIDTHS = (263, 251)


def _shape(value) -> tuple:
    return tuple(np.shape(value)) if hasattr(value, "shape") else ()


def _numpy(raw) -> np.ndarray:
    """A bare array as saved (numpy, or a torch tensor pickled by torch.save-like code)."""
    return np.asarray(raw.detach().cpu().numpy() if hasattr(raw, "detach") else raw)


def first_text(value):
    """A prompt saved as a list of prompts (its first) or alone."""
    return value[0] if isinstance(value, (list, tuple)) and value else value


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


def _length(path, raw, index: int, n: int, T: int) -> int:
    """Frames of motion `index` of an MDM results dict of `n` motions of T frames: its
    ``lengths`` entry, or T without one."""
    if "lengths" not in raw:
        return T
    length = int(check_array(raw["lengths"], "lengths", (n,), source=str(path))[index])
    if not 0 < length <= T:
        raise MotionFormatError(f"{path}: lengths[{index}]: expected 1..{T}, found {length}")
    return length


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
    length = _length(path, raw, index, motion.shape[0], motion.shape[3])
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
    return Motion(poses=poses, trans=trans, fps=float(input_fps or 20.0), source_format="mdm_smpl",
                  text=str(first_text(raw.get("text", ""))))


def _read_rot6d(path, raw, sample, repetition, input_fps=None):
    arr = pick_sample(path, np.asarray(raw, dtype=np.float64), sample, 3)
    arr = check_array(arr, "array", (25, 6, None), source=str(path))
    poses = rot6d_to_axis_angle(arr[:NUM_JOINTS].transpose(2, 0, 1))
    return Motion(poses=poses, trans=arr[NUM_JOINTS, :3].T, fps=float(input_fps or 20.0), source_format="rot6d")


class NormalisedFeatures(MotionFormatError):
    """HumanML3D features still z-normalised, with no statistics given to undo it."""


def _statistics(path, value, flag: str, width: int):
    """--mean / --std: an array, or a .npy file of one, of the features' width."""
    if value is None:
        return None
    if not hasattr(value, "shape"):
        try:
            value = load_npy(Path(value))
        except (OSError, ValueError) as e:
            raise MotionFormatError(f"{flag} {value}: cannot be read as .npy ({e})") from None
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (width,) or not np.isfinite(arr).all():
        raise MotionFormatError(f"{flag}: expected {width} finite numbers (HumanML3D's {'Mean' if flag == '--mean' else 'Std'}"
                                f".npy for these features), found shape {np.shape(value)}")
    return arr


def _feature_array(path, raw, sample, repetition):
    """(features (T, D), prompt) of a HumanML3D feature file: [T, D], a batch [B, T, D], MDM's
    sampling layout [B, D, 1, T] (bare, or as a dict's ``motion`` with MDM's samples x
    repetitions, ``lengths`` and ``text``)."""
    text = ""
    if isinstance(raw, dict):
        motion = raw["motion"]
        if len(_shape(motion)) == 4:
            index = _pick(path, raw, sample, repetition)
            text = _layout(path, raw)[3][index]
            arr = check_array(motion, "motion", (None, None, 1, None), source=str(path))[index, :, 0].T
            arr = arr[:_length(path, raw, index, motion.shape[0], arr.shape[0])]
        else:
            arr = check_array(motion, "motion", (None, 1, None), source=str(path))[:, 0].T
            text = str(first_text(raw.get("text", "")))
        return np.asarray(arr), text
    arr = _numpy(raw)
    if arr.shape[-2:-1] == (1,) and arr.ndim >= 3 and arr.shape[-3] in _FEATURE_WIDTHS:
        return pick_sample(path, arr, sample, 3)[:, 0].T, text
    return pick_sample(path, arr, sample, 2), text


def _read_humanml3d(path, raw, sample, repetition, input_fps=None, mean=None, std=None, refine=False,
                    rest_joints=None, units="auto", up="auto"):
    """HumanML3D features, de-normalised by ``mean`` / ``std`` when given. Features that still
    look z-normalised (:func:`bridge.formats.layouts.normalised_reason`) are refused rather than read as
    metres."""
    from bridge.humanml3d import features_to_joints
    from bridge.formats.layouts import normalised_reason

    arr, text = _feature_array(path, raw, sample, repetition)
    feats = check_array(arr, "features", (None, None), source=str(path)).astype(np.float64)
    width = feats.shape[1]
    mean, std = _statistics(path, mean, "--mean", width), _statistics(path, std, "--std", width)
    if (mean is None) != (std is None):
        raise MotionFormatError(f"{path}: --mean and --std go together (HumanML3D's Mean.npy and Std.npy)")
    joints = features_to_joints(feats, mean=mean, std=std)
    plain = feats if mean is None else feats * std + mean
    reason = normalised_reason(joints, plain)
    if reason and mean is None:
        raise NormalisedFeatures(f"{path}: HumanML3D features still z-normalised ({reason}); give the data set's "
                                 "statistics, --mean Mean.npy --std Std.npy, to de-normalise them")
    if reason:
        raise MotionFormatError(f"{path}: the features de-normalised by --mean and --std still do not describe a "
                                f"person in metres ({reason}): are they the statistics of this model's data set?")
    m = _solve(path, joints, input_fps, refine, "humanml3d", rest_joints, units, up)
    m.text = text
    if width == 263:  # the feet's contacts, as HumanML3D labels them (ankles and balls of the feet, left then right)
        m.contacts = plain[:, 259:263] > 0.5
    return m


def _read_joints(path, raw, sample, repetition, input_fps=None, refine=False, rest_joints=None, units="auto",
                 up="auto"):
    arr = _numpy(raw)
    if arr.ndim == 4 and arr.shape[2] == 3 and arr.shape[1] in _JOINT_COUNTS and arr.shape[-1] != 3:
        arr = pick_sample(path, arr, sample, 3).transpose(2, 0, 1)  # MDM's [N, J, 3, T], saved bare
    else:
        arr = pick_sample(path, arr, sample, 3)  # [T, J, 3], or a batch [B, T, J, 3]
    joints = check_array(arr, "array", (None, None, 3), source=str(path), axes=("frame", "joint", "coordinate"))
    if joints.shape[1] not in _JOINT_COUNTS:
        raise MotionFormatError(f"{path}: array: expected [T, 21|22|24, 3] joints, found {joints.shape}")
    if len(joints) == 0:
        raise MotionFormatError(f"{path}: array: expected at least one frame, found 0")
    return _solve(path, joints, input_fps, refine, "joints", rest_joints, units, up, infer=True)


def _read_smpl_params(path, raw, sample, repetition, input_fps=None, layout=None, refine=False, rest_joints=None,
                      units="auto", up="auto"):
    """SMPL parameters as bare columns (:func:`bridge.formats.layouts.smpl_layout`): axis-angle poses,
    then translation in metres, then betas; or joint positions flattened. The up axis of poses
    is inferred from the posed skeleton (SMPL fits come Y or Z up) unless given."""
    from bridge.formats.layouts import smpl_layout
    from bridge.skeleton import pose_joints

    arr = pick_sample(path, _numpy(raw), sample, 2)
    arr = check_array(arr, "array", (None, None), source=str(path)).astype(np.float64)
    if len(arr) == 0:
        raise MotionFormatError(f"{path}: array: expected at least one frame, found 0")
    layout, reason = smpl_layout(path, arr, layout)
    T, C = arr.shape
    if layout == "joints":
        m = _solve(path, arr.reshape(T, C // 3, 3), input_fps, refine, "smpl_params", rest_joints, units, up,
                   infer=True)
        m.conventions.update(read_as=layout, because=reason)
        return m
    _check_conventions(path, units, up)
    poses = np.zeros((T, NUM_JOINTS, 3))
    n = 22 if C == 66 else NUM_JOINTS
    poses[:, :n] = arr[:, :3 * n].reshape(T, n, 3)
    trans = arr[:, 72:75] * UNITS[units if units != "auto" else "m"] if C >= 75 else np.zeros((T, 3))
    m = Motion(poses=poses, trans=trans, fps=float(input_fps or 20.0), betas=arr[0, 75:85] if C == 85 else None,
               source_format="smpl_params")
    if up == "auto":
        try:
            up = infer_up(pose_joints(poses, NEUTRAL_REST_JOINTS, trans))
        except ValueError as e:
            raise MotionFormatError(f"{path}: {e}") from None
        if up != "y":
            log.warning(f"{path}: read as {up.upper()} up, inferred from the posed skeleton (--up overrides)")
    m = change_frame(m, UP_TO_Y[up])
    m.conventions = {"units": "m" if units == "auto" else units, "up": up, "read_as": layout, "because": reason}
    return m


def _read_table(path, raw, sample, repetition, input_fps=None, refine=False, rest_joints=None, units="auto",
                up="auto"):
    """Joint positions as a text table (:mod:`bridge.formats.tables`): T rows of J x 3 numbers."""
    C = raw.values.shape[1]
    if C % 3 or C // 3 not in _JOINT_COUNTS:
        raise MotionFormatError(f"{path}: expected rows of 21, 22 or 24 joints x 3 coordinates (63, 66 or 72 numbers, "
                                f"after any frame or time column), found {C} numbers per row ({raw.note})")
    fps = input_fps or raw.fps
    if fps is None:
        log.warning(f"{path}: no time column: read at 20 fps (HumanML3D's); --input-fps gives the file's rate")
    m = _solve(path, raw.values.reshape(len(raw.values), C // 3, 3), fps, refine, "table", rest_joints, units, up,
               infer=True)
    m.conventions["because"] = raw.note
    return m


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
    from bridge.formats.bvh import is_smpl_bvh, leaf_rotations, parse_bvh, smpl_joint_positions, smpl_rotations
    from bridge.skeleton_map import load_map, match

    _check_conventions(path, units, up)
    bvh = parse_bvh(path)
    skeleton = None  # for another skeleton than SMPL's: how it was read
    if is_smpl_bvh(bvh) and bone_map is None:
        m = Motion(**smpl_rotations(bvh, path), source_format="bvh")
    else:
        smap = match(bvh.names, bvh.parents, overrides=load_map(bone_map) if bone_map else None, source=str(path))
        order = _smpl_order(bvh, smap)
        how = "rotations read as SMPL's" if order else "SMPL poses solved from its joints' positions"
        skeleton = f"{smap.describe()}; {how}"
        log.warning(f"{path}: {skeleton} (--map MAP.json overrides)")
        if not order:
            joints = smpl_joint_positions(bvh, smap)
            m = _solve(path, joints, input_fps or bvh.fps, refine, "bvh", rest_joints, units, up, infer=True)
            m.conventions["skeleton"] = skeleton
            to_y = UP_TO_Y[m.conventions["up"]]  # the solve's world is the file's, turned Y up
            return _with_world_rotations(m, {j: to_y @ R for j, R in leaf_rotations(bvh, smap).items()})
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
    if skeleton:
        m.conventions["skeleton"] = skeleton
    return m


def _with_world_rotations(m: Motion, world: dict) -> Motion:
    """`m` with joints {j: world rotations (T, 3, 3)} turned so: their local rotations become
    their parents' inverse world rotations times these (joints whose children the solve did
    not place, so nothing else moves)."""
    from bridge.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    from bridge.skeleton import forward_kinematics

    G, _ = forward_kinematics(axis_angle_to_matrix(m.poses), m.skeleton)
    for j, W in world.items():
        m.poses[:, j] = matrix_to_axis_angle(np.swapaxes(G[:, PARENTS[j]], -1, -2) @ W)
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


READERS = {"mdm_results": _read_mdm_results, "mdm_smpl": _read_mdm_smpl, "rot6d": _read_rot6d,
            "humanml3d": _read_humanml3d, "joints": _read_joints, "amass": _read_amass,
            "aistpp": _read_aistpp, "edge": _read_edge, "bailando": _read_bailando,
            "finedance": _read_finedance, "bvh": _read_bvh, "smpl_params": _read_smpl_params,
            "table": _read_table}

