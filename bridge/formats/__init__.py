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
``bvh``            BVH of any humanoid skeleton (:mod:`bridge.formats.bvh`): this tool's
                   own SMPL skeleton, SMPL's official names, or another skeleton mapped by
                   :mod:`bridge.skeleton_map` and solved from its joints' positions
``smpl_params``    bare SMPL parameters: (T, 72) poses, (T, 75) + translation, (T, 85)
                   + betas, or (T, 66 | 72) joints flattened (:mod:`bridge.formats.layouts`)
``table``          CSV or whitespace text of joint positions (:mod:`bridge.formats.tables`)
=================  ===================================================================

Arrays with a leading batch axis are sets of samples (``sample=``); dicts that wrap an array
under one of :data:`WRAPPER_KEYS` are read as that array, with the dict's ``text`` and ``fps``.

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
import pickle
from pathlib import Path

import numpy as np

from bridge.errors import MotionFormatError, UserError
from bridge.formats.layouts import SMPL_WIDTHS
from bridge.formats.readers import (READERS, _FEATURE_WIDTHS, _JOINT_COUNTS, NormalisedFeatures, _layout,
                                    _shape, first_text)
from bridge.humanml3d import KIT_FPS, KIT_JOINTS, kit_to_smpl_joints
from bridge.motion import Motion, change_frame, save_motion
from bridge.safe_pickle import load_npy, load_npz, load_pickle
from bridge.skeleton import body_height

__all__ = ["load_motion", "save_motion", "describe", "mdm_layout", "FORMATS", "LAYOUTS", "change_frame"]

FORMATS = ("mdm_results", "mdm_smpl", "rot6d", "humanml3d", "joints", "amass", "aistpp", "edge", "bailando",
           "finedance", "bvh", "smpl_params", "table")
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
    "bvh": "BVH of a humanoid skeleton (SMPL's, Mixamo, CMU, Unity/VRM, Unreal, Rigify, ...)",
    "smpl_params": "SMPL parameters as columns: (T, 72) poses, (T, 75) + translation, (T, 85) + betas",
    "table": "joint positions as a CSV or text table, T rows of J x 3 numbers",
}
# --------------------------------------------------------------------------------------------
# Detection


MOTION_SUFFIXES = (".npy", ".npz", ".pkl", ".bvh", ".csv", ".txt")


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
    if suffix in (".csv", ".txt"):
        from bridge.formats.tables import read_table

        return read_table(path)
    raise MotionFormatError(f"{path}: unknown motion file extension {suffix!r}; expected "
                            f"{', '.join(MOTION_SUFFIXES[:-1])} or {MOTION_SUFFIXES[-1]}")


# Keys under which tools save a bare motion array in a dict of their own (with a prompt or a
# frame rate beside it, or nothing), in the order they are looked for.
WRAPPER_KEYS = ("motion", "joints", "poses", "smpl_poses", "feats")


def _detect_dict(raw: dict) -> str | None:
    """The format of a dict that is a known format's own layout, or None."""
    if "smpl_poses" in raw and "smpl_trans" in raw:
        if "full_pose" in raw:
            return "edge"
        return "finedance" if np.shape(raw["smpl_poses"])[-1:] == (156,) else "aistpp"
    if "pred_position" in raw:
        return "bailando"
    if "poses" in raw and len(_shape(raw["poses"])) == 2 and _shape(raw["poses"])[1] in (156, 165, 72, 66):
        return "amass"
    if "thetas" in raw or "root_translation" in raw:
        return "mdm_smpl"
    motion = _shape(raw.get("motion"))
    if len(motion) == 4 and motion[2] == 3:
        return "mdm_results"
    if motion[-3:-1] in ((263, 1), (251, 1)):  # MDM's sampling output before recover_from_ric
        return "humanml3d"
    if motion[-3:-1] == (25, 6) and len(motion) == 3:
        return "mdm_smpl"
    return None


def _unwrap(path, raw: dict):
    """(array, wrapper) of a dict that wraps a bare motion array under one of WRAPPER_KEYS:
    `wrapper` holds the key and what the dict said beside the array ({"key", "text", "fps"})."""
    key = next((k for k in WRAPPER_KEYS if k in raw and _shape(raw[k])), None)
    if key is None:
        raise MotionFormatError(f"{path}: a dict with keys {sorted(raw)} is no known motion format (expected "
                                f"'motion', 'thetas', 'poses' or 'smpl_poses' of a known layout, or an array under "
                                f"one of {', '.join(WRAPPER_KEYS)})")
    wrapper = {"key": key}
    text = first_text(raw.get("text", raw.get("caption", "")))
    if isinstance(text, str) and text:
        wrapper["text"] = text
    for k in ("fps", "framerate", "mocap_framerate", "frame_rate"):
        if k in raw:
            try:
                wrapper["fps"] = float(np.asarray(raw[k]).item())
            except (TypeError, ValueError):
                raise MotionFormatError(f"{path}: {k}: expected a frame rate, found {raw[k]!r:.40}") from None
            break
    return raw[key], wrapper


def _detect_array(path: Path, raw) -> str:
    from bridge.formats.tables import Table

    if isinstance(raw, Table):
        return "table"
    shape = tuple(np.shape(raw))
    if shape[-1:] and shape[-1] in _FEATURE_WIDTHS and len(shape) in (2, 3):
        return "humanml3d"  # [T, 263] or a batch [B, T, 263]
    if shape[-3:-1] in ((263, 1), (251, 1)) and len(shape) in (3, 4):
        return "humanml3d"  # MDM's layout: [B, 263, 1, T]
    if len(shape) == 2 and shape[1] in (315, 319):
        return "finedance"
    if len(shape) in (3, 4) and shape[-3:-1] == (25, 6):
        return "rot6d"
    if len(shape) in (2, 3) and shape[-1] in SMPL_WIDTHS:
        return "smpl_params"  # [T, 72|75|85], or 66/72 columns of joints, or a batch of them
    if len(shape) in (3, 4) and shape[-1] == 3 and shape[-2] in _JOINT_COUNTS:
        return "joints"  # [T, J, 3] or a batch [B, T, J, 3]
    if len(shape) == 4 and shape[2] == 3 and shape[1] in _JOINT_COUNTS:
        return "joints"  # MDM's layout [N, J, 3, T] saved bare
    raise MotionFormatError(f"{path}: an array of shape {shape} is no known motion format (expected [T, 263|251] "
                            "features, [T, 21|22|24, 3] joints, [T, 72|75|85] SMPL parameters or [B, 25, 6, T] 6D "
                            "rotations, each with or without a leading batch axis)")


def _read(path, format: str | None):
    """(raw content, format, wrapper) of a motion file, with every read failure as a
    MotionFormatError. A dict that is no format's own layout but wraps a motion array (see
    WRAPPER_KEYS) is unwrapped: `wrapper` then holds the key and what the dict said beside the
    array ({"key", "text", "fps"}), else it is empty."""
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
    wrapper, detected = {}, None
    if raw is None:
        detected = "bvh"
    elif isinstance(raw, dict):
        detected = _detect_dict(raw)
        if detected is None:
            raw, wrapper = _unwrap(path, raw)
    if format is None and detected is None:
        detected = _detect_array(path, raw)
    return raw, format or detected, wrapper


def _samples(fmt: str, raw) -> int | None:
    """How many samples a batched array holds (its leading axis), or None for one motion."""
    shape = _shape(raw) if not isinstance(raw, dict) else ()
    batched = {"humanml3d": len(shape) == 3 and shape[-1] in _FEATURE_WIDTHS or len(shape) == 4,
               "joints": len(shape) == 4, "smpl_params": len(shape) == 3, "rot6d": len(shape) == 4}
    return int(shape[0]) if batched.get(fmt) else None


# the command-line flag of each reader option, for errors a user can act on
_FLAGS = {"input_fps": "--input-fps", "bone_map": "--map", "layout": "--layout", "mean": "--mean", "std": "--std",
          "refine": "refine", "person": "person"}


def load_motion(path, *, format: str | None = None, sample: int = 0, repetition: int = 0, **options) -> Motion:
    """Read any supported motion file as SMPL poses (see the module docstring for formats).

    Options: ``input_fps`` (override the format's frame rate), ``person`` (1 = PriorMDM's
    ``other_motion``), ``mean`` / ``std`` (HumanML3D de-normalisation, arrays or .npy paths),
    ``refine`` (IK refinement for position inputs), ``rest_joints`` ((24, 3) skeleton to solve
    position inputs on, e.g. the avatar's; formats that carry rotations ignore it), ``units``
    and ``up`` (see the module docstring), ``layout`` (a key of
    :data:`bridge.formats.layouts.SMPL_LAYOUTS`, for SMPL parameter arrays), ``bone_map`` (a --map JSON
    file for BVH of another skeleton, see :mod:`bridge.skeleton_map`). ``sample`` picks one
    sample of an MDM results file or of any array with a leading batch axis.
    """
    return _load(path, *_read(path, format), sample, repetition, **options)


def _load(path, raw, fmt, wrapper, sample, repetition, **options) -> Motion:
    """:func:`load_motion` of content already read by :func:`_read`."""
    reader = READERS[fmt]
    accepted = set(inspect.signature(reader).parameters)
    options = {k: v for k, v in options.items() if v is not None}
    if "rest_joints" not in accepted:
        options.pop("rest_joints", None)
    if "fps" in wrapper and "input_fps" in accepted:
        options.setdefault("input_fps", wrapper["fps"])
    for key in ("units", "up"):  # "auto" everywhere; a given value only where the format can take it
        if key not in accepted and options.get(key, "auto") == "auto":
            options.pop(key, None)
        elif key not in accepted:
            raise MotionFormatError(f"{path}: format {fmt} fixes its {'units' if key == 'units' else 'axes'}: "
                                    f"--{key} does not apply")
    unknown = sorted(set(options) - accepted)
    if unknown:
        raise MotionFormatError(f"{path}: {', '.join(_FLAGS.get(k, k) for k in unknown)} does not apply to "
                                f"format {fmt} ({LAYOUTS[fmt]})")
    m = _run(reader, path, fmt, raw, sample, repetition, **options)
    if not m.text and wrapper.get("text"):
        m.text = wrapper["text"]
    return m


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
    """(samples, repetitions, prompt of each motion) of a file of several motions, from one read
    and without solving IK: an MDM results file (or MDM's feature output, samples x
    repetitions), or an array whose leading batch axis holds more than one sample (one
    repetition each); None for one motion (MDM and the batch writers write .npy: other files
    are not read)."""
    if Path(path).suffix.lower() != ".npy":
        return None
    return _batch_layout(path, *_read(path, None))


def _batch_layout(path, raw, fmt, wrapper):
    """:func:`mdm_layout` of content already read by :func:`_read`."""
    if fmt in ("mdm_results", "humanml3d") and isinstance(raw, dict) and len(_shape(raw["motion"])) == 4:
        _, samples, repetitions, prompts = _layout(path, raw)
        return samples, repetitions, prompts
    samples = _samples(fmt, raw)
    if samples is None or samples < 2:
        return None
    return samples, 1, [wrapper.get("text", "")] * samples


def describe(path, **options) -> dict:
    """Format, frames, fps and prompt of a motion file; for MDM results, samples x repetitions,
    lengths and prompts without solving IK for every sample; for other files, what reading it
    took (units, up axis, layout and why), with `options` as :func:`load_motion` takes them."""
    options = dict(options)
    raw, fmt, wrapper = _read(path, options.pop("format", None))
    info = {"file": str(path), "format": fmt, "layout": LAYOUTS[fmt]}
    if wrapper:
        info["array_under"] = wrapper["key"]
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
    layout = _batch_layout(path, raw, fmt, wrapper) if Path(path).suffix.lower() == ".npy" else None
    if layout is not None:
        info.update(samples=layout[0], repetitions=layout[1])
    try:
        sample, repetition = options.pop("sample", 0), options.pop("repetition", 0)
        m = _load(path, raw, fmt, wrapper, sample, repetition, **options)
    except NormalisedFeatures as e:
        info.update(normalised=True, error=str(e))
        return info
    info.update(frames=m.num_frames, fps=m.fps, seconds=round(m.num_frames / m.fps, 3))
    if m.conventions:
        info.update(m.conventions)
    if m.text:
        info["prompt"] = m.text
    return info
