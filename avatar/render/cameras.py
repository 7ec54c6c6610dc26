"""Camera paths for rendering a motion: framed automatically, or given by the user.

Every path is a `CameraPath`: per output frame an OpenCV world-to-camera 4×4 and a pinhole K
in pixels at the output size, in our world frame (SMPL axes, Y up, metres).

- `auto` (the default): a fixed camera when the motion stays near its start and a fixed
  framing keeps a standing figure large, otherwise a smoothed follow camera; both face the
  person's initial heading from slightly above.
- `front` / `side` / `orbit`: a fixed (or circling) camera framing the whole motion.
- `follow`: tracks the smoothed root at a fixed distance and height.
- `CAMERA.json`: K, R, t of one camera, or of one camera per frame (`load_camera_file`).
- `DATA:N`: camera N of a ZJU-MoCap or ARAH dataset folder (`dataset_camera`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avatar.capture.data import look_at
from bridge.errors import UsageError

CAMERAS = ("auto", "front", "side", "orbit", "follow")
FOCAL = 1.2  # focal length in units of the image size (about 45° field of view)
FRAME_FILL = 0.85  # share of the frame a fitted extent may use
FIT_TAN = FRAME_FILL * 0.5 / FOCAL  # tan of the half-angle a fitted extent may use
PAD = 0.25  # metres of body around the joints (skin, hair, hands, feet)
ELEVATION = math.radians(8.0)  # auto and follow look slightly down, so the floor reads
AUTO_MIN_FILL = 0.5  # auto keeps a fixed camera only if a standing figure stays this tall
SMOOTH_SECONDS = 0.5  # follow camera: Gaussian smoothing of the root path


@dataclass
class CameraPath:
    """views (T, 4, 4) world to camera; K (T, 3, 3) pixels at the output size; kind: how it was
    made ('front', 'follow', 'file', 'dataset', ...; auto reports what it chose)."""

    views: np.ndarray
    K: np.ndarray
    kind: str

    def centres(self) -> np.ndarray:
        """Camera centres in the world (T, 3)."""
        R, t = self.views[:, :3, :3], self.views[:, :3, 3]
        return -np.einsum("tji,tj->ti", R, t)



def smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with edge padding."""
    if sigma_frames <= 0 or len(x) < 2:
        return x
    r = int(3 * sigma_frames) + 1
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    return np.stack([np.convolve(pad[:, c], k, mode="valid") for c in range(x.shape[1])], 1)


def intrinsics(width: int, height: int, focal: float = FOCAL) -> np.ndarray:
    return np.array([[focal * width, 0.0, width / 2], [0.0, focal * width, height / 2], [0.0, 0.0, 1.0]])


def heading(joints: np.ndarray) -> np.ndarray:
    """The unit direction (3,) on the floor that the body faces in the first frame: the
    horizontal normal of the hips' line (SMPL joint 1 is the left hip, 2 the right; at rest
    the body faces +Z)."""
    across = joints[0, 1] - joints[0, 2]
    forward = np.array([-across[2], 0.0, across[0]])  # across x up, on the floor
    n = np.linalg.norm(forward)
    return forward / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])


def standing_height(joints: np.ndarray) -> float:
    """Height of the figure standing: the largest head-over-feet extent of any frame plus the
    head above its joint and the soles below theirs."""
    return float((joints[:, 15, 1] - joints[:, [7, 8, 10, 11], 1].min(1)).max()) + 0.2


def standing_fill(path: CameraPath, joints: np.ndarray, height: int) -> np.ndarray:
    """(T,) share of the frame's height a standing figure at the root takes in each frame."""
    R, t = path.views[:, :3, :3], path.views[:, :3, 3]
    depth = np.einsum("tj,tj->t", R[:, 2], joints[:, 0]) + t[:, 2]
    return standing_height(joints) * path.K[:, 1, 1] / np.maximum(depth, 1e-6) / height


def _fixed(eye_dir, joints, elevation=0.0):
    """A fixed camera along `eye_dir` (unit, horizontal) from the motion's centre, far enough
    for every joint (padded) to fit FRAME_FILL of the frame."""
    pts = joints.reshape(-1, 3)
    lo, hi = pts.min(0) - PAD, pts.max(0) + PAD
    centre = (lo + hi) / 2
    right = np.cross(eye_dir, [0.0, 1.0, 0.0])
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - centre
    across = np.abs(corners @ right).max()
    along = np.abs(corners @ eye_dir).max()
    half_v = (hi[1] - lo[1]) / 2
    dist = max(across, half_v) / FIT_TAN + along
    eye = centre + dist * (math.cos(elevation) * eye_dir + [0.0, math.sin(elevation), 0.0])
    return look_at(eye, centre)


def _follow(eye_dir, joints, fps):
    """Tracks the smoothed root (x, z) at a fixed height, distance and direction."""
    root = smooth(joints[:, 0], SMOOTH_SECONDS * fps)
    rel = joints - joints[:, :1]
    right = np.cross(eye_dir, [0.0, 1.0, 0.0])
    vertical = (joints[..., 1].max(1) - joints[..., 1].min(1)).max()
    across = (np.abs(rel @ right)).max() * 2
    extent = max(vertical, across) + 2 * PAD
    dist = (extent / 2) / FIT_TAN + 0.5
    pts = joints.reshape(-1, 3)
    target_y = float(pts[:, 1].min() + pts[:, 1].max()) / 2
    offset = dist * (math.cos(ELEVATION) * eye_dir + [0.0, math.sin(ELEVATION), 0.0])
    targets = np.stack([root[:, 0], np.full(len(root), target_y), root[:, 2]], 1)
    return look_at(targets + offset, targets)


def camera_path(kind: str, joints: np.ndarray, fps: float, size: int) -> CameraPath:
    """A framed camera path (one of CAMERAS) for `joints` (T, 24, 3) at `size`² pixels."""
    if kind not in CAMERAS:
        raise UsageError(f"--camera: expected one of {', '.join(CAMERAS)}, CAMERA.json or DATA:N, got {kind!r}")
    T = len(joints)
    K = intrinsics(size, size)
    Ks = np.repeat(K[None], T, 0)
    if kind == "auto":
        facing = heading(joints)
        travel = np.linalg.norm((joints[:, 0] - joints[:1, 0])[:, [0, 2]], axis=1).max()
        fixed = CameraPath(np.repeat(_fixed(facing, joints, ELEVATION)[None], T, 0), Ks, "auto: fixed")
        if travel <= standing_height(joints) and standing_fill(fixed, joints, size).min() >= AUTO_MIN_FILL:
            return fixed
        return CameraPath(_follow(facing, joints, fps), Ks, "auto: follow")
    if kind == "follow":
        return CameraPath(_follow(np.array([0.0, 0.0, 1.0]), joints, fps), Ks, kind)
    if kind in ("front", "side"):
        eye_dir = np.array([0.0, 0.0, 1.0] if kind == "front" else [1.0, 0.0, 0.0])
        return CameraPath(np.repeat(_fixed(eye_dir, joints)[None], T, 0), Ks, kind)
    pts = joints.reshape(-1, 3)
    lo, hi = pts.min(0) - PAD, pts.max(0) + PAD
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    radius = max(half[0], half[2])
    dist = max(radius, half[1]) / FIT_TAN + radius
    angles = 2 * math.pi * np.arange(T) / max(T, 1)
    views = np.stack([look_at(centre + dist * np.array([math.sin(a), 0.0, math.cos(a)]), centre) for a in angles])
    return CameraPath(views, Ks, kind)


# --------------------------------------------------------------------------------- given cameras


def _matrix(value, shape, where):
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        m = None
    if m is None or m.shape != shape or not np.all(np.isfinite(m)):
        raise UsageError(f"{where}: expected {'x'.join(map(str, shape))} finite numbers, got {value!r:.80}")
    return m


def _view(R, t, where):
    if abs(np.linalg.det(R) - 1) > 1e-3 or np.abs(R @ R.T - np.eye(3)).max() > 1e-3:
        raise UsageError(f"{where}: R must be a rotation (orthonormal, determinant 1)")
    V = np.eye(4)
    V[:3, :3], V[:3, 3] = R, t
    return V


def load_camera_file(path, frames: int) -> CameraPath:
    """A camera JSON: {"K": 3x3, "R": 3x3, "t": 3}, or {"frames": [such objects]} with one per
    output frame. K in pixels at the output size; R, t world to camera (OpenCV axes: x right,
    y down, z forward) in our world frame (SMPL axes, Y up, metres)."""
    path = Path(path)
    try:
        spec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UsageError(f"--camera {path}: not a readable camera JSON ({e})") from None
    items = spec.get("frames") if isinstance(spec, dict) and "frames" in spec else [spec]
    if not isinstance(items, list) or not items or not all(isinstance(c, dict) for c in items):
        raise UsageError(f"--camera {path}: expected an object with K, R, t, or {{\"frames\": [objects]}}")
    if len(items) not in (1, frames):
        raise UsageError(f"--camera {path}: {len(items)} cameras for {frames} output frames "
                         "(give one camera, or one per frame at the output frame rate)")
    views, Ks = [], []
    for i, c in enumerate(items):
        where = f"--camera {path}" + (f", frames[{i}]" if len(items) > 1 else "")
        missing = [k for k in ("K", "R", "t") if k not in c]
        if missing:
            raise UsageError(f"{where}: missing {', '.join(missing)}")
        K = _matrix(c["K"], (3, 3), f"{where}, K")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise UsageError(f"{where}, K: focal lengths must be positive, got {K[0, 0]:g}, {K[1, 1]:g}")
        views.append(_view(_matrix(c["R"], (3, 3), f"{where}, R"), _matrix(c["t"], (3,), f"{where}, t"), where))
        Ks.append(K)
    reps = frames if len(items) == 1 else 1
    return CameraPath(np.repeat(np.stack(views), reps, 0), np.repeat(np.stack(Ks), reps, 0), "file")


def dataset_camera(spec: str, frames: int, size: int) -> CameraPath:
    """`DATA:N`: camera N of a ZJU-MoCap (numbered from 1, as Camera_B1...) or ARAH (named in
    cam_params.json) folder. The image is fitted into size² (K scaled by size / the larger
    side, centred); lens distortion is not rendered."""
    from avatar.capture.data import camera_keys, load_dataset  # reads image files: only for DATA:N

    root, _, name = spec.rpartition(":")
    ds = load_dataset(root, pelvis=np.zeros(3), cameras=camera_keys(root, [name], f"--camera {spec}"),
                      frames=slice(0, 1))
    c = ds.cameras[0]
    w, h = c.size
    s = size / max(w, h)
    K = c.K.copy()
    K[:2] *= s
    K[0, 2] += (size - w * s) / 2
    K[1, 2] += (size - h * s) / 2
    return CameraPath(np.repeat(c.viewmat[None], frames, 0), np.repeat(K[None], frames, 0), f"dataset {c.name}")


def resolve_camera(spec: str, joints: np.ndarray, fps: float, size: int) -> CameraPath:
    """`--camera`: a name in CAMERAS, a .json file, or DATA:N."""
    if spec in CAMERAS:
        return camera_path(spec, joints, fps, size)
    if spec.lower().endswith(".json"):
        return load_camera_file(spec, len(joints))
    root = spec.rpartition(":")[0]
    if root and Path(root).is_dir():
        return dataset_camera(spec, len(joints), size)
    raise UsageError(f"--camera: expected one of {', '.join(CAMERAS)}, CAMERA.json or DATA:N, got {spec!r}")
