"""Multi-view datasets for fitting: ZJU-MoCap's raw layout and the 3DGS-Avatar/ARAH layout.

Both load as a `MultiViewDataset`: cameras (OpenCV K and world-to-camera 4×4, in metres),
and per (camera, frame) an image with its mask, undistorted, resized, with the background
replaced as 3DGS-Avatar does; and per frame the SMPL pose in this project's convention
(root orientation in poses[0], SMPL `transl`).

ZJU raw: annots.npy (cams K, D, R, T in millimetres; ims), Camera_B*/..jpg, mask_cihp/..png,
params/{i}.npy with Rh, Th, poses, shapes in EasyMocap's convention (world vertices =
R(Rh)·v + Th, v posed with a zero root rotation and no translation). SMPL puts the posed root
rotation about the rest pelvis J0, so transl = Th + R(Rh)·J0 − J0 for a body whose rest pelvis
is J0.
ARAH/3DGS-Avatar: cam_params.json (all_cam_names; per camera K, D, R, T in metres),
{camera}/{i:06d}.jpg and .png masks, models/{i:06d}.npz (root_orient, pose_body, pose_hand,
trans, betas, ...).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge.errors import UsageError
from bridge.motion import MotionFormatError
from bridge.rotations import axis_angle_to_matrix
from bridge.safe_pickle import load_npy, load_npz


class DatasetError(MotionFormatError):
    """A dataset folder is missing files or holds inconsistent ones."""


def look_at(eye, target):
    """World-to-camera 4x4 (OpenCV: x right, y down, z forward), world up +Y, for eyes and
    targets (..., 3): (..., 4, 4)."""
    eye, target = np.broadcast_arrays(np.asarray(eye, float), np.asarray(target, float))
    f = target - eye
    f = f / np.linalg.norm(f, axis=-1, keepdims=True)
    # f x (0, 1, 0), written out: np.cross costs 0.3 ms a call, which a camera per frame of a
    # long motion turned into half a second
    r = np.stack([-f[..., 2], np.zeros_like(f[..., 0]), f[..., 0]], -1)
    r = r / np.linalg.norm(r, axis=-1, keepdims=True)
    d = np.cross(f, r)
    view = np.zeros(eye.shape[:-1] + (4, 4))
    view[..., :3, :3] = np.stack([r, d, f], -2)
    view[..., :3, 3] = -(view[..., :3, :3] @ eye[..., None])[..., 0]
    view[..., 3, 3] = 1.0
    return view


@dataclass
class Camera:
    name: str
    K: np.ndarray  # (3, 3) after resizing
    D: np.ndarray  # distortion of the original images
    viewmat: np.ndarray  # (4, 4) world to camera, metres
    size: tuple[int, int]  # (width, height) after resizing


@dataclass
class MultiViewDataset:
    root: Path
    layout: str
    cameras: list[Camera]
    frames: list[int]
    poses: np.ndarray  # (T, 24, 3)
    trans: np.ndarray  # (T, 3) SMPL transl for the body whose rest pelvis is `pelvis`
    betas: np.ndarray  # (T, S)
    images: dict = field(repr=False)  # (camera index, frame index) -> (image path, mask path)
    scale: float = 1.0
    background: tuple = (0.0, 0.0, 0.0)

    def input_files(self) -> list[Path]:
        """Every file of the dataset this selection reads: outputs must not be one of them."""
        files = [p for pair in self.images.values() for p in pair]
        files += [self.root / "annots.npy", self.root / "cam_params.json"]
        return files + sorted((self.root / "params").glob("*.npy")) + sorted((self.root / "models").glob("*.npz"))

    def load(self, cam: int, frame: int, raw: bool = False):
        """(image (H, W, 3) float32 in [0, 1] with the background replaced (`raw`: as the
        camera saw it), mask (H, W) bool)."""
        import cv2

        image_path, mask_path = self.images[(cam, frame)]
        img = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{image_path}: not a readable image")
        mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
        if mask is None:
            raise DatasetError(f"{mask_path}: not a readable mask")
        if mask.shape != img.shape[:2]:
            raise DatasetError(f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]}, "
                               f"its image {img.shape[1]}x{img.shape[0]}")
        c = self.cameras[cam]
        K0 = c.K.copy()
        K0[:2] /= self.scale
        if np.any(c.D):
            img = cv2.undistort(img, K0, c.D)
            mask = cv2.undistort(mask, K0, c.D)
        if c.size != (img.shape[1], img.shape[0]):
            img = cv2.resize(img, c.size, interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask, c.size, interpolation=cv2.INTER_NEAREST)
        rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
        m = mask > 127
        if not raw:
            rgb[~m] = self.background
        return rgb, m


def _camera(name, K, D, R, T_m, size, scale):
    K = np.array(K, dtype=np.float64).reshape(3, 3).copy()
    K[:2] *= scale
    V = np.eye(4)
    V[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    V[:3, 3] = np.asarray(T_m, dtype=np.float64).reshape(3)
    return Camera(name, K, np.asarray(D, dtype=np.float64).reshape(-1), V, size)


def _image_size(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: not a readable image")
    return img.shape[1], img.shape[0]


def _output_size(w0: int, h0: int, size, max_size):
    """(scale, (width, height)): `size` is the output width (None: the images' own, reduced to
    `max_size` when wider); the height keeps the aspect."""
    if size is None:
        size = w0 if max_size is None else min(w0, max_size)
    scale = size / w0
    return scale, (int(size), max(1, round(h0 * scale)))


def _select(items, wanted, what, path):
    """`wanted`: None (all), a slice of the items, or a list of them."""
    if wanted is None:
        return list(items)
    if isinstance(wanted, slice):
        return list(items)[wanted]
    missing = [w for w in wanted if w not in items]
    if missing:
        raise DatasetError(f"{path}: {what} {missing} not in the dataset (it has {list(items)})")
    return list(wanted)


def load_zju(root, *, pelvis, cameras=None, frames=None, size=None, max_size=None, background=(0.0, 0.0, 0.0)):
    """ZJU-MoCap's raw layout. `pelvis`: rest pelvis (3,) of the body that will be posed;
    cameras: 0-based indices; frames: indices into annots' `ims` (a list or a slice); size:
    output width (the height follows the aspect; None: the images' own, at most `max_size`)."""
    root = Path(root)
    annots_path = root / "annots.npy"
    if not annots_path.exists():
        raise DatasetError(f"{root}: no annots.npy (not a ZJU-MoCap raw folder)")
    annots = load_npy(annots_path)
    try:
        cams, ims = annots["cams"], annots["ims"]
        Ks, Ds, Rs, Ts = (cams[k] for k in ("K", "D", "R", "T"))
    except (KeyError, TypeError) as e:
        raise DatasetError(f"{annots_path}: expected {{'cams': {{K, D, R, T}}, 'ims': [...]}} ({e})") from None
    n_cams = len(Ks)
    if not (len(Ds) == len(Rs) == len(Ts) == n_cams):
        raise DatasetError(f"{annots_path}: cams has {len(Ks)} K, {len(Ds)} D, {len(Rs)} R, {len(Ts)} T")
    for i, entry in enumerate(ims):
        if len(entry["ims"]) != n_cams:
            raise DatasetError(f"{annots_path}: ims[{i}] lists {len(entry['ims'])} images for {n_cams} cameras")
    if cameras is not None and not isinstance(cameras, slice):
        outside = [c + 1 for c in cameras if not 0 <= c < n_cams]
        if outside:  # users number ZJU's cameras from 1, as its folders do
            raise DatasetError(f"{root}: cameras {outside} not in the dataset (it has cameras 1 to {n_cams}, "
                               f"Camera_B1 to Camera_B{n_cams})")
    cam_ids = _select(range(n_cams), cameras, "cameras", root)
    frame_ids = _select(range(len(ims)), frames, "frames", root)
    if not frame_ids:
        raise DatasetError(f"{root}: the frame selection {frames} is empty (the dataset has {len(ims)})")
    first = root / ims[frame_ids[0]]["ims"][cam_ids[0]]
    if not first.exists():
        raise DatasetError(f"{first}: image listed in annots.npy is missing")
    scale, out_size = _output_size(*_image_size(first), size, max_size)
    camera_list = [_camera(f"Camera_B{c + 1}", Ks[c], Ds[c], Rs[c], np.asarray(Ts[c]) / 1000.0, out_size, scale)
                   for c in cam_ids]
    images, poses, trans, betas = {}, [], [], []
    pelvis = np.asarray(pelvis, dtype=np.float64)
    for k, f in enumerate(frame_ids):
        for j, c in enumerate(cam_ids):
            rel = Path(ims[f]["ims"][c])
            image = root / rel
            mask = root / "mask_cihp" / rel.with_suffix(".png")
            for p in (image, mask):
                if not p.exists():
                    raise DatasetError(f"{p}: missing (frame {f}, camera {c + 1})")
            images[(j, k)] = (image, mask)
        params_path = root / "params" / f"{f}.npy"
        if not params_path.exists():
            raise DatasetError(f"{params_path}: missing SMPL parameters for frame {f}")
        p = load_npy(params_path)
        try:
            Rh, Th = np.asarray(p["Rh"], float).reshape(3), np.asarray(p["Th"], float).reshape(3)
            pose = np.asarray(p["poses"], float).reshape(-1)[:72].reshape(24, 3).copy()
            shapes = np.asarray(p.get("shapes", np.zeros(10)), float).reshape(-1)
        except (KeyError, ValueError) as e:
            raise DatasetError(f"{params_path}: expected Rh (3), Th (3), poses (72), shapes ({e})") from None
        pose[0] = Rh
        R = axis_angle_to_matrix(Rh)
        poses.append(pose)
        trans.append(Th + R @ pelvis - pelvis)
        betas.append(shapes)
    return MultiViewDataset(root, "zju", camera_list, frame_ids, np.array(poses), np.array(trans),
                            np.array(betas), images, scale, tuple(background))


def load_arah(root, *, cameras=None, frames=None, size=None, max_size=None, background=(0.0, 0.0, 0.0)):
    """The 3DGS-Avatar/ARAH preprocessed layout. cameras: names from cam_params.json; frames:
    the numbers in models/%06d.npz (a list, or a slice of the sorted ones)."""
    root = Path(root)
    params_path = root / "cam_params.json"
    if not params_path.exists():
        raise DatasetError(f"{root}: no cam_params.json (not a 3DGS-Avatar/ARAH folder)")
    cams = json.loads(params_path.read_text())
    names = [str(n) for n in cams.get("all_cam_names", [])]
    if not names:
        raise DatasetError(f"{params_path}: all_cam_names is missing or empty")
    cam_names = _select(names, cameras, "cameras", root)
    models = sorted((root / "models").glob("*.npz"))
    if not models:
        raise DatasetError(f"{root / 'models'}: no per-frame SMPL files")
    available = [int(m.stem) for m in models]
    frame_ids = _select(available, frames, "frames", root)
    if not frame_ids:
        raise DatasetError(f"{root}: the frame selection {frames} is empty")
    first = root / cam_names[0] / f"{frame_ids[0]:06d}.jpg"
    if not first.exists():
        raise DatasetError(f"{first}: missing")
    scale, out_size = _output_size(*_image_size(first), size, max_size)
    camera_list = []
    for n in cam_names:
        c = cams.get(n)
        if c is None or any(k not in c for k in ("K", "D", "R", "T")):
            raise DatasetError(f"{params_path}: camera {n} needs K, D, R, T")
        camera_list.append(_camera(n, c["K"], c["D"], c["R"], c["T"], out_size, scale))
    images, poses, trans, betas = {}, [], [], []
    for k, f in enumerate(frame_ids):
        for j, n in enumerate(cam_names):
            image, mask = root / n / f"{f:06d}.jpg", root / n / f"{f:06d}.png"
            for p in (image, mask):
                if not p.exists():
                    raise DatasetError(f"{p}: missing (frame {f}, camera {n})")
            images[(j, k)] = (image, mask)
        z = load_npz(root / "models" / f"{f:06d}.npz")
        try:
            pose = np.concatenate([z["root_orient"], z["pose_body"], z["pose_hand"]]).reshape(24, 3)
            trans.append(np.asarray(z["trans"], float).reshape(3))
            betas.append(np.asarray(z["betas"], float).reshape(-1))
        except (KeyError, ValueError) as e:
            raise DatasetError(f"{root / 'models' / f'{f:06d}.npz'}: expected root_orient (3), pose_body (63), "
                               f"pose_hand (6), trans (3), betas ({e})") from None
        poses.append(pose)
    return MultiViewDataset(root, "arah", camera_list, frame_ids, np.array(poses), np.array(trans),
                            np.array(betas), images, scale, tuple(background))


def camera_keys(root, names: list[str], flag: str) -> list:
    """Cameras as users number them, as `load_dataset` takes them: ZJU-MoCap's from 1, as its
    folders are (Camera_B1 is 1), to 0-based indices; ARAH's names as they are."""
    if not (Path(root) / "annots.npy").exists():
        return list(names)
    try:
        return [int(n) - 1 for n in names]
    except ValueError:
        raise UsageError(f"{flag}: ZJU-MoCap cameras are numbers from 1, got {', '.join(map(str, names))}") from None


def load_dataset(root, **kw) -> MultiViewDataset:
    """Either layout, detected from its files."""
    root = Path(root)
    if (root / "annots.npy").exists():
        return load_zju(root, **kw)
    if (root / "cam_params.json").exists():
        kw.pop("pelvis", None)
        return load_arah(root, **kw)
    raise DatasetError(f"{root}: neither ZJU-MoCap (annots.npy) nor 3DGS-Avatar/ARAH (cam_params.json)")
