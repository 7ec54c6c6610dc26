"""``Motion``: a sequence of SMPL poses, the common currency of the project."""

from __future__ import annotations

import pickle
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bridge.errors import MotionFormatError
from bridge.outputs import atomic_output
from bridge.rotations import axis_angle_to_matrix, axis_angle_to_quat, is_tensor, matrix_to_axis_angle, quat_to_axis_angle
from bridge.skeleton import NEUTRAL_REST_JOINTS, NUM_JOINTS, pose_joints


def check_array(value, name: str, shape: tuple, *, source: str = "motion", axes: tuple = ()) -> np.ndarray:
    """Validate an array's shape (``None`` = any size), numeric kind and finiteness; return numpy.

    Accepts torch tensors (pickled MDM files hold them). Errors read
    ``SOURCE: KEY: expected shape (*, 24, 3), found (10, 22, 3)``; a non-finite value is placed
    by `axes`' names ("frame 10, joint 3, coordinate 0") or its plain index.
    """
    if is_tensor(value):
        value = value.detach().cpu().numpy()
    arr = np.asarray(value)
    want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise MotionFormatError(f"{source}: {name}: expected shape {want}, found {tuple(arr.shape)}")
    if arr.dtype.kind not in "fiu":
        raise MotionFormatError(f"{source}: {name}: expected numbers, found dtype {arr.dtype}")
    if not np.isfinite(arr).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        where = ", ".join(f"{a} {i}" for a, i in zip(axes, bad)) if axes else f"index {list(bad)}"
        raise MotionFormatError(f"{source}: {name}: expected finite values, found {arr[bad]} at {where}")
    return arr


@dataclass
class Motion:
    """SMPL poses over time.

    Attributes:
        poses: (T, 24, 3) axis-angle, SMPL joint order; joint 0 is the global root orientation.
        trans: (T, 3) SMPL ``transl`` in metres: the root joint sits at ``rest_joints[0] + trans``.
        fps: frames per second.
        betas: optional (B,) SMPL shape coefficients.
        rest_joints: optional (24, 3) rest-pose joint positions of the skeleton the poses were
            made for (e.g. estimated by IK); ``None`` means SMPL's neutral skeleton.
        source_format: the format it was read from.
        text: the text prompt, when the file has one.
        conventions: what reading it took the file's units and axes to be: {"units", "up",
            "body_height_m"} (position inputs and BVH; see `bridge.skeleton.infer_units`).
        contacts: optional (T, 4) bool, the foot contacts the file carries (HumanML3D's
            channels 259-262): left ankle, left ball of the foot, right ankle, right ball.
    World frame: Y up, the body facing +Z in its rest orientation.
    """

    poses: np.ndarray
    trans: np.ndarray
    fps: float
    betas: np.ndarray | None = None
    rest_joints: np.ndarray | None = None
    source_format: str = ""
    text: str = ""
    conventions: dict | None = None
    contacts: np.ndarray | None = None

    def __post_init__(self):
        self.poses = check_array(self.poses, "poses", (None, NUM_JOINTS, 3)).astype(np.float64)
        T = len(self.poses)
        self.trans = check_array(self.trans, "trans", (T, 3)).astype(np.float64)
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise MotionFormatError(f"motion: fps: expected a positive number, found {self.fps}")
        self.fps = float(self.fps)
        if self.betas is not None:
            self.betas = check_array(self.betas, "betas", (None,)).astype(np.float64)
        if self.rest_joints is not None:
            self.rest_joints = check_array(self.rest_joints, "rest_joints", (NUM_JOINTS, 3)).astype(np.float64)
        if self.contacts is not None:
            self.contacts = check_array(np.asarray(self.contacts, dtype=np.uint8), "contacts", (T, 4)).astype(bool)

    @property
    def num_frames(self) -> int:
        return len(self.poses)

    @property
    def skeleton(self) -> np.ndarray:
        """(24, 3) rest joints: ``rest_joints`` if known, else SMPL's neutral skeleton."""
        return NEUTRAL_REST_JOINTS if self.rest_joints is None else self.rest_joints

    def joints(self) -> np.ndarray:
        """(T, 24, 3) world joint positions by forward kinematics on :attr:`skeleton`."""
        return pose_joints(self.poses, self.skeleton, self.trans)

    def resample(self, fps: float) -> "Motion":
        """Retime to ``fps`` over the same duration: slerp for rotations, lerp for translation."""
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"resample: fps: expected a positive number, got {fps}")
        T = self.num_frames
        if T < 2 or fps == self.fps:
            return replace(self, fps=float(fps), poses=self.poses.copy(), trans=self.trans.copy())
        n = int(np.floor((T - 1) * fps / self.fps + 1e-9)) + 1
        t = np.arange(n) * (self.fps / fps)
        i0 = np.minimum(np.floor(t).astype(int), T - 2)
        w = (t - i0)[:, None]
        q = axis_angle_to_quat(self.poses)
        poses = quat_to_axis_angle(slerp(q[i0], q[i0 + 1], w[:, :, None]))
        trans = (1 - w) * self.trans[i0] + w * self.trans[i0 + 1]
        contacts = None if self.contacts is None else self.contacts[np.minimum(np.rint(t).astype(int), T - 1)]
        return replace(self, poses=poses, trans=trans, fps=float(fps), contacts=contacts)

    def save(self, path, format: str | None = None) -> None:
        """Write by extension (``.npz`` AMASS, ``.pkl`` AIST++, ``.bvh``), atomically."""
        save_motion(self, path, format=format)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of quaternion stacks (..., 4), w first: the rotation b, then a."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions (..., 4) along the shorter arc; w in [0, 1]."""
    d = (q0 * q1).sum(-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-6  # nearly equal: normalised lerp is exact to rounding there
    s_safe = np.where(near, 1.0, s)
    a = np.where(near, 1 - w, np.sin((1 - w) * theta) / s_safe)
    b = np.where(near, w, np.sin(w * theta) / s_safe)
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# AMASS and SMPL-H tools are Z up; ours is Y up. A proper rotation (not HumanML3D's axis swap,
# which mirrors): (x, y, z)_zup -> (x, z, -y)_yup.
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])


def change_frame(motion: Motion, R: np.ndarray) -> Motion:
    """Express a motion in a world rotated by ``R`` (3, 3).

    The root orientation is pre-multiplied by R; the translation maps about the root joint,
    ``trans' = R (trans + J0) - J0`` with J0 the rest pelvis, since SMPL rotates the body
    about J0 before translating it.
    """
    J0 = motion.skeleton[0]
    poses = motion.poses.copy()
    poses[:, 0] = matrix_to_axis_angle(R @ axis_angle_to_matrix(poses[:, 0]))
    trans = (motion.trans + J0) @ R.T - J0
    return Motion(poses=poses, trans=trans, fps=motion.fps, betas=motion.betas, rest_joints=motion.rest_joints,
                  source_format=motion.source_format, text=motion.text, contacts=motion.contacts)


# --------------------------------------------------------------------------------------------
# Writers


def _write_amass(motion: Motion, path: Path):
    zup = change_frame(motion, Z_UP_TO_Y_UP.T)
    poses = np.zeros((motion.num_frames, 156))
    poses[:, :66] = zup.poses[:, :22].reshape(-1, 66)  # SMPL+H: hands' finger joints stay zero
    betas = motion.betas if motion.betas is not None else np.zeros(16)
    with open(path, "wb") as f:
        np.savez(f, poses=poses, trans=zup.trans, betas=betas, gender=np.array("neutral"),
                 mocap_framerate=np.array(motion.fps))


def _write_aistpp(motion: Motion, path: Path):
    data = {"smpl_poses": motion.poses.reshape(-1, 72).astype(np.float64),
            "smpl_trans": motion.trans * 100.0, "smpl_scaling": np.array([100.0])}
    with open(path, "wb") as f:
        pickle.dump(data, f, protocol=4)


def _write_bvh(motion: Motion, path: Path):
    from bridge.bvh import write_bvh

    write_bvh(motion.poses, motion.trans, motion.skeleton, motion.fps, path)


WRITERS = {".npz": "amass", ".pkl": "aistpp", ".bvh": "bvh"}
_WRITERS = {"amass": _write_amass, "aistpp": _write_aistpp, "bvh": _write_bvh}


def save_motion(motion: Motion, path, format: str | None = None, inputs=()) -> None:
    """Write ``motion`` as AMASS ``.npz``, AIST++ ``.pkl`` or ``.bvh`` (by extension), atomically;
    ``inputs``: paths the output must not be (see :mod:`bridge.outputs`)."""
    path = Path(path)
    fmt = format or WRITERS.get(path.suffix.lower())
    if fmt not in _WRITERS:
        raise MotionFormatError(f"{path}: cannot write extension {path.suffix!r}; expected .npz (AMASS), "
                                ".pkl (AIST++) or .bvh")
    if motion.num_frames == 0:
        raise MotionFormatError(f"{path}: the motion has no frames")
    with atomic_output(path, inputs) as tmp:
        _WRITERS[fmt](motion, tmp)

