"""Framing (auto, given cameras), the floor, and sample grids."""

from __future__ import annotations

import json

import numpy as np
import pytest

from avatar.render.cameras import camera_path, load_camera_file, look_at, resolve_camera, standing_fill
from avatar.cli import main
from avatar.model.default import build_default_avatar
from avatar.demo import procedural_walk, walk_about
from avatar.render.motion import draw, prepare, render_motion
from bridge.errors import UsageError
from media import video_frames

cv2 = pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def avatar():
    return build_default_avatar(num_gaussians=6000)


def figure_heights(scene, avatar, frames):
    """Measured share of the frame's height the figure's alpha covers, per frame."""
    out = []
    for t in frames:
        layer = draw(scene, avatar, t, transparent=True)[0]
        rows = np.nonzero((layer[..., 3] > 0.5).any(1))[0]
        out.append((rows[-1] - rows[0] + 1) / scene.height if len(rows) else 0.0)
    return np.array(out)


def test_auto_frames_a_travelling_walk_large_in_every_frame(avatar):
    scene = prepare(walk_about(), avatar, size=64, fps=30.0, camera="auto", floor="none")
    assert scene.path.kind == "auto: follow"
    heights = figure_heights(scene, avatar, range(0, scene.num_frames, 10))
    assert heights.min() >= 0.45, heights
    front = prepare(walk_about(), avatar, size=64, fps=30.0, camera="front", floor="none")
    assert figure_heights(front, avatar, range(0, front.num_frames, 30)).min() < 0.3  # the old default


def test_auto_keeps_a_still_camera_for_a_motion_on_the_spot(avatar):
    m = procedural_walk(seconds=2.0)
    m.trans[:] = m.trans[:1]  # walking on the spot
    scene = prepare(m, avatar, size=64, fps=30.0, camera="auto", floor="none")
    assert scene.path.kind == "auto: fixed"
    assert np.allclose(scene.path.views, scene.path.views[:1])
    assert standing_fill(scene.path, scene.joints, 64).min() >= 0.5
    assert figure_heights(scene, avatar, range(0, scene.num_frames, 15)).min() >= 0.45


def test_auto_faces_the_person(avatar):
    """A figure facing +x is seen from +x: the camera looks along -x."""
    m = procedural_walk(seconds=0.5)
    m.trans[:] = 0
    m.poses[:, 0] = [0.0, np.pi / 2, 0.0]
    path = camera_path("auto", prepare(m, avatar, size=64, fps=30.0, floor="none").joints, 30.0, 64)
    forward = path.views[0, 2, :3]  # the camera's z axis in the world
    assert forward[0] < -0.9


def test_camera_json_one_or_per_frame(tmp_path, avatar):
    m = procedural_walk(seconds=0.1)  # 3 frames
    V = look_at([0.0, 1.0, 4.0], [0.0, 0.9, 0.0])
    K = [[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]]
    one = tmp_path / "cam.json"
    one.write_text(json.dumps({"K": K, "R": V[:3, :3].tolist(), "t": V[:3, 3].tolist()}))
    path = load_camera_file(one, 3)
    assert path.views.shape == (3, 4, 4) and np.allclose(path.views[2], V) and np.allclose(path.K[0], K)
    assert np.allclose(path.centres()[0], [0.0, 1.0, 4.0])
    per = tmp_path / "per.json"
    per.write_text(json.dumps({"frames": [{"K": K, "R": V[:3, :3].tolist(), "t": (V[:3, 3] + [i, 0, 0]).tolist()}
                                          for i in range(3)]}))
    assert np.allclose(load_camera_file(per, 3).views[:, 0, 3], V[0, 3] + np.arange(3))
    with pytest.raises(UsageError, match="3 cameras for 5 output frames"):
        load_camera_file(per, 5)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"K": K, "R": (2 * V[:3, :3]).tolist(), "t": [0, 0, 0]}))
    with pytest.raises(UsageError, match="R must be a rotation"):
        load_camera_file(bad, 3)
    bad.write_text(json.dumps({"K": K, "t": [0, 0, 0]}))
    with pytest.raises(UsageError, match="missing R"):
        load_camera_file(bad, 3)
    # the render uses the given camera: the figure projects where K, R, t say
    scene = prepare(m, avatar, size=64, fps=30.0, camera=str(one), floor="none")
    layer = draw(scene, avatar, 0, transparent=True)[0]
    ys, xs = np.nonzero(layer[..., 3] > 0.5)
    pelvis = scene.joints[0, 0]
    cam = V[:3, :3] @ pelvis + V[:3, 3]
    u = 80.0 * cam[0] / cam[2] + 32
    assert abs(xs.mean() - u) < 4


def test_dataset_camera_renders_from_the_capture_camera(tmp_path, avatar):
    from avatar.capture.data import load_dataset
    from avatar.capture.synth import write_synthetic

    root = tmp_path / "subject"
    write_synthetic(root, procedural_walk(seconds=0.2, fps=15.0), cameras=3, size=48, frames=1, progress=False)
    path = resolve_camera(f"{root}:2", np.zeros((4, 24, 3)), 30.0, 96)
    cam = load_dataset(root, pelvis=np.zeros(3), cameras=[1], frames=slice(0, 1)).cameras[0]
    assert path.kind == "dataset Camera_B2" and path.views.shape == (4, 4, 4)
    assert np.allclose(path.views[0], cam.viewmat) and np.isclose(path.K[0, 0, 0], cam.K[0, 0] * 2)
    with pytest.raises(UsageError, match="numbers from 1"):
        resolve_camera(f"{root}:B2", np.zeros((4, 24, 3)), 30.0, 96)
    with pytest.raises(UsageError, match="expected one of auto"):
        resolve_camera("overhead", np.zeros((4, 24, 3)), 30.0, 96)


def test_floor_is_behind_the_figure_only(avatar):
    """The floor changes the backdrop, never the figure: where the figure is opaque the frame
    is the same with and without it, the alpha is the same, and the floor is visible below
    the feet as two checker tones, darker under the feet (contact shadows)."""
    m = procedural_walk(seconds=0.1)
    with_floor = prepare(m, avatar, size=96, fps=30.0, camera="front", floor="checker")
    without = prepare(m, avatar, size=96, fps=30.0, camera="front", floor="none")
    a, _, _ = draw(with_floor, avatar, 1, transparent=True)
    img_floor = draw(with_floor, avatar, 1)[0]
    img_plain = draw(without, avatar, 1)[0]
    opaque = a[..., 3] > 0.995
    assert np.abs(img_floor[opaque] - img_plain[opaque]).max() < 0.01
    assert np.allclose(img_plain[a[..., 3] < 1e-4], 1.0)  # white background
    rows = np.nonzero(opaque.any(1))[0]
    below = img_floor[rows[-1] + 3:, :, 0]
    assert below.size and below.min() < 0.95 and np.unique(np.round(below, 2)).size > 5
    assert np.allclose(img_floor[: rows[0] - 3], 1.0, atol=0.02)  # above the horizon: background


def test_grid_renders_every_sample_and_repetition(tmp_path):
    """An MDM results file with 2 samples x 2 repetitions of different lengths: one video of
    2x2 tiles whose length is the longest motion's (shorter tiles hold their last frame)."""
    from bridge.skeleton import NEUTRAL_REST_JOINTS

    rng = np.random.default_rng(0)
    motion = np.zeros((4, 22, 3, 12), dtype=np.float32)
    for i in range(4):
        drift = np.linspace(0, 0.1 * (i + 1), 12)[:, None, None] * [1, 0, 0]
        motion[i] = (NEUTRAL_REST_JOINTS[None, :22] + drift + 0.003 * rng.standard_normal((12, 22, 3))).transpose(1, 2, 0)
    results = {"motion": motion, "text": ["a person waves", "a person walks"], "lengths": np.array([12, 6, 8, 12]),
               "num_samples": 2, "num_repetitions": 2}
    src = tmp_path / "results.npy"
    np.save(src, results, allow_pickle=True)
    args = ["render", str(src), "--grid", "--size", "48", "--gaussians", "2000", "--fps", "20"]
    assert main(args + ["--out", str(tmp_path / "grid.mp4")]) == 0
    frames = video_frames(tmp_path / "grid.mp4")
    assert len(frames) == 12 and frames[0].shape == (96, 96, 3)
    # sample 1, repetition 0 (6 frames) is the top right tile: still after frame 5
    tile = lambda f: f[:48, 48:].astype(float)  # noqa: E731
    assert np.abs(tile(frames[11]) - tile(frames[6])).mean() < 1.0
    assert np.abs(tile(frames[5]) - tile(frames[0])).mean() > 0.05
    out = tmp_path / "frames"
    assert main(args + ["--out", str(out), "--samples", "1", "--repetitions", "0,1"]) == 0
    assert len(list(out.glob("*.png"))) == 12 and cv2.imread(str(out / "000000.png")).shape == (48, 96, 3)
    assert main(args + ["--out", str(tmp_path / "g.png"), "--samples", "5"]) == 2
    assert main(["render", str(src), "--out", str(tmp_path / "x.mp4"), "--samples", "1"]) == 2


def test_render_defaults_to_auto_with_a_floor(tmp_path, avatar):
    out = tmp_path / "walk.png"
    render_motion(procedural_walk(seconds=0.3), avatar, out, size=48, progress=False)
    sheet = cv2.imread(str(out))
    assert sheet is not None and (sheet < 250).mean() > 0.1  # figure and floor, not a white page
