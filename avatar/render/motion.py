"""Render a motion on a Gaussian avatar to video or image frames, streaming frame by frame.

A motion is first made a `Scene` (retimed, posed on the avatar's skeleton, framed by a camera
path from `avatar.render.cameras`, with a floor from `avatar.render.floor`). Per frame: pose the avatar's
Gaussians, rasterize them with splat_cpu, composite the figure over the floor and its contact
shadows, hand the frame to the writer. Only one frame is in memory at a time; the output
appears under its final name only once complete (`avatar.render.writers`). `render_grid` draws many
scenes as the tiles of one output.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from bridge.errors import UsageError
from bridge.motion import Motion, MotionFormatError
from bridge.rotations import axis_angle_to_matrix
from bridge.skeleton import forward_kinematics

from avatar.render.cameras import CAMERAS, CameraPath, resolve_camera
from avatar.body.motion import body_trans
from avatar.render.floor import Backdrop, floor_level
from avatar.render.writers import BackgroundWriter, frame_writer

MAX_SIZE = 8192
FLOORS = ("checker", "none")
BLOCK = 256  # frames whose skinning transforms are computed at once (`Scene.transforms`)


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
    raise UsageError(f"--background: expected white, black, transparent or #rrggbb, got {text!r}")


# --------------------------------------------------------------------------------- scenes


def motion_joints(motion: Motion, avatar, trans: np.ndarray) -> np.ndarray:
    R = axis_angle_to_matrix(np.asarray(motion.poses, dtype=np.float32))
    return forward_kinematics(R, avatar.body.arrays["rest_joints"], np.asarray(trans, dtype=np.float32))[1]


@dataclass
class Scene:
    """One motion made ready to draw: its poses, joints, camera path and backdrop."""

    poses: np.ndarray  # (T, 24, 3) float32
    trans: np.ndarray  # (T, 3) SMPL transl for the avatar's body
    joints: np.ndarray  # (T, 24, 3)
    path: CameraPath
    backdrop: Backdrop
    width: int
    height: int
    _block: tuple = (-1, None)  # (block number, its skinning transforms)

    @property
    def num_frames(self) -> int:
        return len(self.joints)

    def transforms(self, avatar, t: int):
        """The avatar's skinning transforms (24, 4, 4) at frame t, computed for BLOCK frames at a
        time: one batched pass costs about what a single frame's does (the kinematic chain is
        24 small steps either way)."""
        b = t // BLOCK
        if self._block[0] != b:
            self._block = (b, avatar.body_transforms(self.poses[b * BLOCK:(b + 1) * BLOCK]))
        return self._block[1][t - b * BLOCK]


def prepare(motion: Motion, avatar, *, size: int, fps: float, camera: str = "auto",
            background=(1.0, 1.0, 1.0), floor: str = "checker") -> Scene:
    """Retime `motion` to `fps`, pose its skeleton on the avatar's body and frame it."""
    if motion.num_frames == 0:
        raise MotionFormatError("the motion has no frames")
    if floor not in FLOORS:
        raise UsageError(f"--floor: expected one of {', '.join(FLOORS)}, got {floor!r}")
    if abs(motion.fps - fps) > 1e-6:
        motion = motion.resample(fps)
    trans = body_trans(motion, avatar.body)
    joints = motion_joints(motion, avatar, trans)
    path = resolve_camera(camera, joints, fps, size)
    level = None
    if floor == "checker":
        body = avatar.body
        a = body.arrays
        level = floor_level(joints, float(a["v_template"][:, 1].min() - a["rest_joints"][[7, 8, 10, 11], 1].min()))
    return Scene(np.asarray(motion.poses, dtype=np.float32), np.asarray(trans, dtype=np.float32),
                 joints, path, Backdrop(background, level), size, size)


def draw(scene: Scene, avatar, t: int, transparent: bool = False, depth: bool = False):
    """Frame t of a scene: (image, the figure's straight-colour RGBA layer, depth (H, W) or
    None), numpy float32. The image is rgb (H, W, 3) over the backdrop, or with `transparent`
    the layer itself; the layer is computed only for `transparent` or `depth` (EXR).
    `rasterize`, then `finish`."""
    return finish(scene, t, *rasterize(scene, avatar, t, depth), transparent)


def rasterize(scene: Scene, avatar, t: int, depth: bool = False):
    """The figure alone at frame t: premultiplied rgb (H, W, 3), alpha (H, W, 1), and with
    `depth` its expected depth (H, W) (else None), numpy float32 arrays of their own."""
    V, K = scene.path.views[t], scene.path.K[t]
    gaussians = avatar.frame(scene.poses[t], scene.trans[t], -(V[:3, :3].T @ V[:3, 3]), scene.transforms(avatar, t))
    img, alpha = splat_frame(gaussians, V, K, scene.width, scene.height, "RGB+ED" if depth else "RGB")
    return img[..., :3], alpha, img[..., 3] if depth else None


def splat_frame(gaussians, V: np.ndarray, K: np.ndarray, width: int, height: int, render_mode: str = "RGB"):
    """Rasterize an avatar's `frame` (means, covariances, colours, opacities) from one camera
    (V (4, 4), K (3, 3) numpy): (image (H, W, 3 or 4), alpha (H, W, 1)) numpy float32. The
    avatar's arrays set the kind the rasterizer works in: the default avatar's numpy (no
    torch), a fitted one's torch tensors."""
    import splat_cpu

    means, covs, colors, opacities = gaussians
    V, K = V.astype(np.float32)[None], K.astype(np.float32)[None]
    if not isinstance(means, np.ndarray):
        import torch

        V, K = torch.from_numpy(V), torch.from_numpy(K)
    img, alpha, _ = splat_cpu.rasterization(means, None, None, opacities, colors, V, K, width, height,
                                            render_mode=render_mode, covars=covs)
    return np.asarray(img[0]), np.asarray(alpha[0])


def finish(scene: Scene, t: int, premul: np.ndarray, alpha: np.ndarray, z: np.ndarray | None,
           transparent: bool = False):
    """`draw`'s result from frame t's figure (`rasterize`): the layer, and the figure over the
    backdrop unless `transparent`."""
    layer = np.concatenate([premul / np.maximum(alpha, 1e-6), alpha], -1) if transparent or z is not None else None
    if transparent:
        return layer, layer, z
    return scene.backdrop.composite(premul, alpha, scene.path.views[t], scene.path.K[t], scene.joints[t]), layer, z


def check_size(size) -> None:
    """UsageError unless 16 <= size <= MAX_SIZE."""
    if not 16 <= size <= MAX_SIZE:
        raise UsageError(f"--size: expected 16 to {MAX_SIZE} pixels, got {size}")


# --------------------------------------------------------------------------------- render


def render_motion(motion: Motion, avatar, out, *, size: int = 512, fps: float = 30.0,
                  camera: str = "auto", background: str = "white", floor: str = "checker", exr: bool = False,
                  progress: bool = True, timings: dict | None = None, inputs=(), quality: int | None = None,
                  on_frame=None) -> int:
    """Render `motion` on `avatar` to `out` (.mp4, .webm, a folder of PNG frames with alpha,
    plus EXR frames with `exr`, or a .png contact sheet of 8 frames), retimed to `fps`.
    `avatar`: anything with `.body`, `.body_transforms(poses (T, 24, 3))` giving its skinning
    transforms (T, 24, 4, 4), and `.frame(poses (24, 3), trans (3,), camera centre (3,),
    transforms (24, 4, 4))` returning means, covariances, colours and opacities (the default
    avatar, a fitted one).
    `camera`: a name in CAMERAS, a camera .json or DATA:N (`avatar.render.cameras`); `floor`:
    'checker' (a ground plane with contact shadows behind the figure) or 'none'; with a
    transparent background the frames hold the figure alone.
    `inputs`: paths the output must not be (the motion and avatar files); `quality`: the
    video's CRF (`avatar.render.writers`).
    `on_frame(done, total)`, if given, is called after each frame is drawn (a GUI's progress).
    Returns the number of frames written (a contact sheet's 8). `timings`, if given, accumulates seconds spent
    drawing the figure (posing, rasterizing: 'draw') and waiting for the writer's thread,
    which meanwhile composites the previous frame over the floor and encodes it ('encode')."""
    from tqdm import tqdm

    check_size(size)
    bg, transparent = parse_background(background)
    scene = prepare(motion, avatar, size=size, fps=fps, camera=camera, background=bg,
                    floor="none" if transparent else floor)
    # each figure is a new array, so it can be finished (composited over the floor) and
    # encoded on the writer's thread while the next is rasterized
    writer = BackgroundWriter(frame_writer(out, size, size, fps, exr=exr, total=scene.num_frames, inputs=inputs,
                                           quality=quality))
    clock = {"draw": 0.0, "encode": 0.0} if timings is None else timings
    try:
        frames = writer.keeps or range(scene.num_frames)  # a contact sheet draws its 8 frames only
        for t in tqdm(frames, desc="render", unit="frame", disable=not progress):
            t0 = time.perf_counter()
            figure = rasterize(scene, avatar, t, exr)
            t1 = time.perf_counter()
            writer.submit(finish, scene, t, *figure, transparent)
            t2 = time.perf_counter()
            for key, dt in (("draw", t1 - t0), ("encode", t2 - t1)):
                clock[key] = clock.get(key, 0.0) + dt
            if on_frame is not None:
                on_frame(writer.count, len(frames))
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return writer.count


# --------------------------------------------------------------------------------- grids


def grid_shape(samples: int, repetitions: int) -> tuple[int, int, bool]:
    """(columns, rows, samples run across?) for samples x repetitions tiles: whichever
    orientation is nearer 16:9."""
    across = abs(math.log(samples / repetitions / (16 / 9)))
    down = abs(math.log(repetitions / samples / (16 / 9)))
    return (samples, repetitions, True) if across <= down else (repetitions, samples, False)


def caption_mask(lines: list[str], size: int) -> np.ndarray:
    """Coverage (size, size, 1) float32 of caption lines written at a tile's top, wrapped and
    cut to its width (non-ASCII characters shown as '?')."""
    import cv2

    font, scale, thick = cv2.FONT_HERSHEY_SIMPLEX, max(size / 640, 0.3), 1
    wrapped = []
    for line in lines:
        cur = ""
        for word in line.encode("ascii", "replace").decode().split():
            trial = f"{cur} {word}".strip()
            if cur and cv2.getTextSize(trial, font, scale, thick)[0][0] > size - 8:
                wrapped.append(cur)
                cur = word
            else:
                cur = trial
        wrapped.append(cur)
    mask = np.zeros((size, size), dtype=np.uint8)
    line_h = int(cv2.getTextSize("Ag", font, scale, thick)[0][1] * 1.6) + 2
    for i, text in enumerate(wrapped[:3]):
        cv2.putText(mask, text, (4, 2 + line_h * (i + 1) - line_h // 4), font, scale, 255, thick, cv2.LINE_AA)
    return (mask.astype(np.float32) / 255)[..., None]


def mdm_grid(path, rest_joints, samples=None, repetitions=None, prepare=None, **load_options):
    """The tiles of a grid of an MDM results file: ([(Motion, caption lines)], columns), every
    sample x repetition or the given indices, laid out by `grid_shape`. `rest_joints`: the
    skeleton the joint positions are solved on; `prepare`: optional Motion -> Motion applied to
    each (cleaning); `load_options` go to `load_motion`."""
    from bridge.formats import load_motion, mdm_layout

    layout = mdm_layout(path)
    if layout is None:
        raise UsageError(f"--grid: {path} is not an MDM results file with samples and repetitions")
    n_samples, n_reps, prompts = layout
    samples = list(range(n_samples)) if samples is None else samples
    repetitions = list(range(n_reps)) if repetitions is None else repetitions
    for flag, picks, n in (("--samples", samples, n_samples), ("--repetitions", repetitions, n_reps)):
        if not picks or any(not 0 <= p < n for p in picks):
            raise UsageError(f"{flag}: expected indices 0 to {n - 1}, got {picks}")
    columns, _, across = grid_shape(len(samples), len(repetitions))
    order = ([(s, r) for r in repetitions for s in samples] if across else
             [(s, r) for s in samples for r in repetitions])
    prepare = prepare or (lambda m: m)
    tiles = [(prepare(load_motion(path, sample=s, repetition=r, rest_joints=rest_joints, **load_options)),
              [prompts[r * n_samples + s], f"sample {s}, repetition {r}"]) for s, r in order]
    return tiles, columns


def render_grid(tiles: list, avatar, out, *, columns: int, size: int = 256, fps: float = 30.0,
                camera: str = "auto", background: str = "white", floor: str = "checker",
                progress: bool = True, inputs=(), quality: int | None = None) -> int:
    """Render several motions side by side into one output, `columns` tiles a row. `tiles`:
    [(Motion, caption lines)]. Each tile is framed on its own motion (camera names only) and
    captioned; shorter motions hold their last frame. Returns the number of frames."""
    from tqdm import tqdm

    check_size(size)
    if camera not in CAMERAS:
        raise UsageError(f"--camera {camera}: a grid frames each tile itself; use one of {', '.join(CAMERAS)}")
    bg, transparent = parse_background(background)
    scenes = [prepare(m, avatar, size=size, fps=fps, camera=camera, background=bg,
                      floor="none" if transparent else floor) for m, _ in tiles]
    rows = -(-len(scenes) // columns)
    T = max(s.num_frames for s in scenes)
    W, H = columns * size, rows * size
    writer = frame_writer(out, W, H, fps, total=T, inputs=inputs, quality=quality)
    canvas = np.zeros((H, W, 4 if transparent else 3), dtype=np.float32)
    canvas[..., :3] = 0 if transparent else bg
    masks = [caption_mask(lines, size) for _, lines in tiles]
    # dark text on light backgrounds, light on dark; opaque on transparent tiles
    ink = np.float32(0.1 if sum(bg) > 1.5 else 0.95)
    ink = np.array([ink] * 3 + ([1.0] if transparent else []), dtype=np.float32)
    try:
        shown = [-1] * len(scenes)  # the frame each tile shows
        for t in tqdm(getattr(writer, "keeps", None) or range(T), desc="render grid", unit="frame",
                      disable=not progress):
            for i, (scene, mask) in enumerate(zip(scenes, masks)):
                k = min(t, scene.num_frames - 1)  # shorter motions hold their last frame
                if k == shown[i]:
                    continue
                shown[i] = k
                frame = draw(scene, avatar, k, transparent)[0]
                y, x = (i // columns) * size, (i % columns) * size
                canvas[y:y + size, x:x + size] = frame + mask * (ink - frame)
            writer.write(canvas)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return writer.count
