"""Rendering motions on the default avatar: outputs, framing, atomicity, user errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar.cli import main
from avatar.model.default import build_default_avatar
from avatar.demo import procedural_walk
from avatar.render.motion import render_motion
from media import video_frames

cv2 = pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def avatar():
    return build_default_avatar(num_gaussians=8000)


@pytest.fixture(scope="module")
def walk():
    return procedural_walk(seconds=0.1, fps=30.0)  # 3 frames


def test_default_avatar_skins_like_the_body(avatar):
    """Gaussian centres follow the body's LBS: a Gaussian sitting on a vertex moves with it."""
    body = avatar.body
    poses = torch.zeros(1, 24, 3)
    poses[0, 18] = torch.tensor([0.0, -1.2, 0.0])
    poses[0, 0] = torch.tensor([0.0, 0.7, 0.0])
    means, covs = avatar.pose(poses, torch.tensor([[0.1, 0.0, 0.5]]))
    assert isinstance(means, np.ndarray) and means.dtype == np.float32  # the default avatar is numpy
    # one vertex-coincident Gaussian per segment check: rebuild with the body's own vertices
    out = body.forward(poses, torch.tensor([[0.1, 0.0, 0.5]]))
    d = torch.cdist(torch.from_numpy(avatar.means), body.v_template)
    i = d.min(1).values.argmin()
    j = d[i].argmin()
    assert d[i, j] < 2e-3
    assert np.linalg.norm(means[0, i] - out.vertices[0, j].numpy()) < 0.01
    assert np.isfinite(covs).all() and (np.linalg.eigvalsh(covs[0].astype(np.float64)) > -1e-9).all()


@pytest.mark.parametrize("ext", [".mp4", ".webm"])
def test_video_has_expected_size_and_frames(tmp_path, avatar, walk, ext):
    out = tmp_path / f"walk{ext}"
    assert render_motion(walk, avatar, out, size=64, fps=30.0, progress=False) == 3
    frames = video_frames(out)
    assert len(frames) == 3 and frames[0].shape == (64, 64, 3)
    assert not list(tmp_path.glob(".*"))  # no temporary file left


@pytest.mark.parametrize("ext", [".mp4", ".webm"])
def test_video_colours_match_the_frames(tmp_path, avatar, walk, ext):
    """A decoded video frame is the PNG frame of the same render, to within the codec's loss."""
    render_motion(walk, avatar, tmp_path / f"walk{ext}", size=96, fps=30.0, progress=False, quality=10)
    render_motion(walk, avatar, tmp_path / "frames", size=96, fps=30.0, progress=False)
    video = video_frames(tmp_path / f"walk{ext}")[1].astype(float)
    png = cv2.imread(str(tmp_path / "frames" / "000001.png"), cv2.IMREAD_COLOR).astype(float)
    assert np.abs(video - png).mean() < 2.0
    assert np.abs(video.mean((0, 1)) - png.mean((0, 1))).max() < 1.0  # no colour cast


def test_png_frames_have_alpha_and_a_person_in_frame(tmp_path, avatar, walk):
    out = tmp_path / "frames"
    render_motion(walk, avatar, out, size=64, camera="follow", background="transparent", progress=False)
    files = sorted(out.glob("*.png"))
    assert [f.name for f in files] == ["000000.png", "000001.png", "000002.png"]
    for f in files:
        rgba = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        assert rgba.shape == (64, 64, 4)
        covered = (rgba[..., 3] > 128).mean()
        assert 0.03 < covered < 0.6
        border = np.concatenate([rgba[0, :, 3], rgba[-1, :, 3], rgba[:, 0, 3], rgba[:, -1, 3]])
        assert border.max() < 128  # the whole person stays inside the frame


def test_exr_frames_have_rgba_and_depth(tmp_path, avatar, walk):
    OpenEXR = pytest.importorskip("OpenEXR")
    out = tmp_path / "exr"
    render_motion(walk, avatar, out, size=32, exr=True, progress=False)
    f = OpenEXR.File(str(out / "000001.exr"), separate_channels=True)
    channels = f.channels()
    assert set(channels) == {"R", "G", "B", "A", "Z"}
    a, z = channels["A"].pixels, channels["Z"].pixels
    assert a.dtype == np.float32 and a.max() > 0.9 and a.min() == 0
    assert 1.0 < z[a > 0.9].mean() < 20.0  # metres from the camera


def test_interrupted_render_leaves_nothing(tmp_path, avatar, walk, monkeypatch):
    import splat_cpu

    real = splat_cpu.rasterization
    calls = []

    def failing(*args, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(splat_cpu, "rasterization", failing)
    for out in (tmp_path / "x.mp4", tmp_path / "frames"):
        calls.clear()
        with pytest.raises(KeyboardInterrupt):
            render_motion(walk, avatar, out, size=32, progress=False)
        assert list(tmp_path.iterdir()) == []


def test_render_verb_and_user_errors(tmp_path, capsys):
    from bridge.skeleton import NEUTRAL_REST_JOINTS

    joints = NEUTRAL_REST_JOINTS[None, :22] + np.linspace(0, 0.2, 3)[:, None, None] * [0, 0, 1]
    np.save(tmp_path / "j.npy", joints)
    args = ["render", str(tmp_path / "j.npy"), "--size", "32", "--gaussians", "2000"]
    assert main(args + ["--out", str(tmp_path / "j.mp4")]) == 0
    assert "4 frames at 30 fps" in capsys.readouterr().out  # 3 frames at 20 fps, retimed
    assert main(args + ["--out", str(tmp_path / "j.gif")]) == 2
    assert "unknown output extension '.gif'" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "missing" / "j.mp4")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "j.webm"), "--background", "pink"]) == 2
    assert "--background" in capsys.readouterr().err
    np.save(tmp_path / "empty.npy", np.zeros((0, 22, 3)))
    assert main(["render", str(tmp_path / "empty.npy"), "--out", str(tmp_path / "e.mp4")]) == 2
    assert "empty.npy: array: expected at least one frame" in capsys.readouterr().err


@pytest.mark.parametrize("ext, codec", [(".mp4", "h264"), (".webm", "vp9")])
def test_videos_play_in_browsers(tmp_path, avatar, walk, ext, codec):
    """H.264 in MP4 with its index first (faststart), VP9 in WebM, both 4:2:0; odd sizes padded."""
    av = pytest.importorskip("av")
    out = tmp_path / f"walk{ext}"
    render_motion(walk, avatar, out, size=33, fps=30.0, progress=False)
    with av.open(str(out)) as f:
        s = f.streams.video[0]
        assert s.codec_context.name == codec and s.codec_context.pix_fmt == "yuv420p"
        assert (s.codec_context.width, s.codec_context.height) == (34, 34)
        assert sum(1 for _ in f.decode(s)) == 3
    if ext == ".mp4":
        data = out.read_bytes()
        assert data.index(b"moov") < data.index(b"mdat")


def test_background_writer_keeps_order_and_reports_errors():
    """Frames reach the writer in order; a failed frame's error comes out of the next call,
    and abort still aborts the writer."""
    from avatar.render.writers import BackgroundWriter

    class Recorder:
        def __init__(self, fail_at=None):
            self.count, self.seen, self.fail_at, self.ended = 0, [], fail_at, None

        def write(self, image, layer=None, depth=None):
            if self.count == self.fail_at:
                raise OSError("disk full")
            self.seen.append(int(image[0, 0, 0]))
            self.count += 1

        def close(self):
            self.ended = "closed"

        def abort(self):
            self.ended = "aborted"

    ok = Recorder()
    w = BackgroundWriter(ok)
    for i in range(20):
        w.submit(lambda v: (np.full((2, 2, 3), v, np.float32), None, None), i)
    w.close()
    assert ok.seen == list(range(20)) and ok.ended == "closed" and w.count == 20

    bad = Recorder(fail_at=3)
    w = BackgroundWriter(bad)
    with pytest.raises(OSError, match="disk full"):
        for i in range(10):
            w.submit(lambda: (np.zeros((2, 2, 3), np.float32), None, None))
        w.close()
    w.abort()
    assert bad.ended == "aborted" and bad.count == 3


def test_joint_files_in_mm_or_z_up_render_the_same_figure(tmp_path, capsys):
    """The two dangerous almost-right inputs: joints in millimetres and joints with Z up render
    the figure at the height and place of the metre, Y-up original (within 2 % of the frame),
    with one line saying what was inferred."""
    from bridge.skeleton import UP_TO_Y

    J = procedural_walk(seconds=1.0, fps=10.0).joints()[:, :22]
    files = {"m": J, "mm": J * 1000.0, "zup": J @ UP_TO_Y["z"]}
    boxes = {}
    for name, arr in files.items():
        np.save(tmp_path / f"{name}.npy", arr.astype(np.float32))
        out = tmp_path / name
        code = main(["render", str(tmp_path / f"{name}.npy"), "--out", str(out), "--size", "96", "--fps", "10",
                     "--gaussians", "4000", "--background", "transparent", "--floor", "none"])
        err = [x for x in capsys.readouterr().err.splitlines() if x.strip() and "%|" not in x]
        assert code == 0
        assert len(err) == (0 if name == "m" else 1), err
        if name != "m":
            assert ("millimetres" if name == "mm" else "Z up") in err[0]
        rows = []
        for png in sorted(out.glob("*.png")):
            alpha = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[..., 3] > 128
            ys, xs = np.nonzero(alpha)
            rows.append([ys.min(), ys.max(), xs.min(), xs.max()])
        boxes[name] = np.array(rows, float) / 96
    for name in ("mm", "zup"):
        assert np.abs(boxes[name] - boxes["m"]).max() <= 0.02, name


def test_contact_sheet_draws_only_its_frames(tmp_path, avatar, monkeypatch):
    """A .png contact sheet of a long motion draws its 8 evenly spaced frames and no others,
    and each tile is the frame a full render draws at that time."""
    import avatar.render.motion as rm

    walk = procedural_walk(seconds=3.0, fps=10.0)  # 30 frames
    drawn = []
    real = rm.rasterize
    monkeypatch.setattr(rm, "rasterize", lambda scene, av, t, depth=False: drawn.append(t) or real(scene, av, t, depth))
    assert render_motion(walk, avatar, tmp_path / "sheet.png", size=64, fps=10.0, progress=False, floor="none") == 8
    assert drawn == [0, 4, 8, 12, 17, 21, 25, 29]
    kept = list(drawn)
    render_motion(walk, avatar, tmp_path / "frames", size=64, fps=10.0, progress=False, floor="none",
                  background="white")
    sheet = cv2.imread(str(tmp_path / "sheet.png")).astype(float)
    assert sheet.shape == (128, 256, 3)
    for k, t in enumerate(kept):
        tile = sheet[(k // 4) * 64:(k // 4 + 1) * 64, (k % 4) * 64:(k % 4 + 1) * 64]
        frame = cv2.imread(str(tmp_path / "frames" / f"{t:06d}.png")).astype(float)
        assert np.abs(tile - frame).mean() < 1.0, t
