"""Render a motion on a Gaussian avatar to video or image frames, streaming frame by frame.

Per frame: pose the avatar (LBS of centres and covariances), add soft contact-shadow
Gaussians on the floor, rasterize with splat_cpu, composite the background, hand the frame
to the writer. Only one frame is in memory at a time; the output appears under its final
name only once complete (temporary name beside it, renamed at the end, removed on failure).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from bridge.motion import Motion, MotionFormatError
from bridge.skeleton import forward_kinematics
from bridge.rotations import axis_angle_to_matrix

from .export import body_trans
from .writers import frame_writer

CAMERAS = ("front", "side", "orbit", "follow")
MAX_SIZE = 8192
FOCAL = 1.2  # focal length in units of the image size (about 45° field of view)


def parse_background(text: str):
    """'white', 'black', '#rrggbb' or 'transparent' -> (rgb in [0, 1], transparent?)."""
    named = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0), "transparent": (0.0, 0.0, 0.0)}
    if text in named:
        return named[text], text == "transparent"
    if len(text) == 7 and text[0] == "#":
        try:
            return tuple(int(text[i:i + 2], 16) / 255.0 for i in (1, 3, 5)), False
        except ValueError:
            pass
    raise MotionFormatError(f"--background: expected white, black, transparent or #rrggbb, got {text!r}")


# --------------------------------------------------------------------------------- cameras


def look_at(eye, target):
    """World-to-camera 4x4 (OpenCV: x right, y down, z forward), world up +Y."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    view = np.eye(4)
    view[:3, :3] = np.stack([r, d, f])
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with edge padding."""
    if sigma_frames <= 0 or len(x) < 2:
        return x
    r = int(3 * sigma_frames) + 1
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    return np.stack([np.convolve(pad[:, c], k, mode="valid") for c in range(x.shape[1])], 1)


def camera_path(kind: str, joints: np.ndarray, fps: float):
    """World-to-camera matrices (T, 4, 4) framing the motion. joints: (T, 24, 3).

    front / side / orbit fit the whole motion's bounding volume (joints padded by the body's
    extent around them); follow tracks the smoothed root and fits one pose.
    """
    if kind not in CAMERAS:
        raise MotionFormatError(f"--camera: expected one of {', '.join(CAMERAS)}, got {kind!r}")
    T = len(joints)
    pad = 0.25
    lo, hi = joints.reshape(-1, 3).min(0) - pad, joints.reshape(-1, 3).max(0) + pad
    centre = (lo + hi) / 2
    half = (hi - lo) / 2
    fit = 0.85 * 0.5 / FOCAL  # tan of the half-angle the framed extent may use
    if kind == "follow":
        root = smooth(joints[:, 0], 0.5 * fps)
        height = (joints[..., 1].max(1) - joints[..., 1].min(1)).max() + 2 * pad
        dist = (height / 2) / fit + 0.5
        views = [look_at(p + [0.0, 0.0, dist], p) for p in root + [0.0, 0.1, 0.0]]
        return np.stack(views)
    if kind == "front":
        dist = max(half[0], half[1]) / fit + half[2]
        return np.repeat(look_at(centre + [0.0, 0.0, dist], centre)[None], T, 0)
    if kind == "side":
        dist = max(half[2], half[1]) / fit + half[0]
        return np.repeat(look_at(centre + [dist, 0.0, 0.0], centre)[None], T, 0)
    radius = max(half[0], half[2])
    dist = max(radius, half[1]) / fit + radius
    angles = 2 * math.pi * np.arange(T) / max(T, 1)
    return np.stack([look_at(centre + dist * np.array([math.sin(a), 0.0, math.cos(a)]), centre)
                     for a in angles])


# --------------------------------------------------------------------------------- render


def motion_joints(motion: Motion, avatar, trans: np.ndarray) -> np.ndarray:
    R = axis_angle_to_matrix(torch.as_tensor(motion.poses, dtype=torch.float32))
    return forward_kinematics(R, avatar.body.rest_joints, torch.as_tensor(trans, dtype=torch.float32))[1].numpy()


def shadow_gaussians(joints: np.ndarray, floor: float):
    """Soft contact shadows for one frame: flat dark discs on the floor under the pelvis and
    the feet, fading with their height above the floor. Returns (means, covars, opacity)."""
    spots = [(0, 0.22, 0.45), (7, 0.07, 0.5), (8, 0.07, 0.5), (10, 0.06, 0.5), (11, 0.06, 0.5)]
    means, covs, ops = [], [], []
    for j, radius, strength in spots:
        h = max(joints[j, 1] - floor, 0.0)
        means.append([joints[j, 0], floor + 1e-3, joints[j, 2]])
        r = radius * (1 + h)
        covs.append(np.diag([r * r, 1e-6, r * r]))
        ops.append(strength * math.exp(-3.0 * h))
    return np.array(means), np.array(covs), np.array(ops)


def render_motion(motion: Motion, avatar, out, *, size: int = 512, fps: float = 30.0,
                  camera: str = "front", background: str = "white", exr: bool = False,
                  progress: bool = True, timings: dict | None = None, inputs=(), quality: int | None = None) -> int:
    """Render `motion` on `avatar` to `out` (.mp4, .webm, a folder of PNG frames with alpha,
    plus EXR frames with `exr`, or a .png contact sheet of 8 frames), retimed to `fps`.
    `avatar`: anything with `.body` and `.frame(poses (24, 3), trans (3,), camera centre (3,))`
    returning means, covariances, colours and opacities (the default avatar, a fitted one).
    `inputs`: paths the output must not be (the motion and avatar files); `quality`: the
    video's CRF (`avatar.writers`).
    Returns the number of frames rendered. `timings`, if given, accumulates seconds spent
    posing, rasterizing and encoding."""
    import time

    from tqdm import tqdm

    import splat_cpu

    if motion.num_frames == 0:
        raise MotionFormatError("the motion has no frames")
    if not 16 <= size <= MAX_SIZE:
        raise MotionFormatError(f"--size: expected 16 to {MAX_SIZE} pixels, got {size}")
    bg, transparent = parse_background(background)
    if abs(motion.fps - fps) > 1e-6:
        motion = motion.resample(fps)
    trans = body_trans(motion, avatar.body)
    joints = motion_joints(motion, avatar, trans)
    views = camera_path(camera, joints, fps)
    sole = float(avatar.body.v_template[:, 1].min() - avatar.body.rest_joints[[7, 8, 10, 11], 1].min())
    floor = float(joints[:, [7, 8, 10, 11], 1].min()) + sole
    K = torch.tensor([[FOCAL * size, 0.0, size / 2], [0.0, FOCAL * size, size / 2], [0.0, 0.0, 1.0]])[None]
    bg = np.asarray(bg, dtype=np.float32)
    shadow_color = torch.tensor([[0.1, 0.1, 0.12]])
    poses = torch.as_tensor(motion.poses, dtype=torch.float32)
    trans_t = torch.as_tensor(trans, dtype=torch.float32)
    writer = frame_writer(out, size, fps, exr=exr, total=motion.num_frames, inputs=inputs, quality=quality)
    try:
        with torch.no_grad():
            clock = {"pose": 0.0, "raster": 0.0, "encode": 0.0} if timings is None else timings
            for t in tqdm(range(motion.num_frames), desc="render", unit="frame", disable=not progress):
                t0 = time.perf_counter()
                V = torch.from_numpy(views[t]).float()
                means, covs, colors, opacities = avatar.frame(poses[t], trans_t[t], -(V[:3, :3].T @ V[:3, 3]))
                sm, sc, so = shadow_gaussians(joints[t], floor)
                all_means = torch.cat([means, torch.from_numpy(sm).float()])
                all_covs = torch.cat([covs, torch.from_numpy(sc).float()])
                ops = torch.cat([opacities, torch.from_numpy(so).float()])
                cols = torch.cat([colors, shadow_color.expand(len(so), 3)])
                t1 = time.perf_counter()
                img, alpha, _ = splat_cpu.rasterization(
                    all_means, None, None, ops, cols, V[None], K,
                    size, size, render_mode="RGB+ED" if exr else "RGB", covars=all_covs)
                t2 = time.perf_counter()
                premul, a = img[0, ..., :3].numpy(), alpha[0].numpy()
                straight = premul / np.maximum(a, 1e-6)
                layer = np.concatenate([straight, a], -1)
                frame = layer if transparent else np.concatenate(
                    [premul + bg * (1 - a), np.ones_like(a)], -1)
                writer.write(frame, layer, img[0, ..., 3].numpy() if exr else None)
                t3 = time.perf_counter()
                for key, dt in (("pose", t1 - t0), ("raster", t2 - t1), ("encode", t3 - t2)):
                    clock[key] = clock.get(key, 0.0) + dt
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return writer.count
