"""`motion2avatar view` in a real headless Chromium (Debian's chromium and chromium-driver, through
selenium): the figure is on the page, playing changes it, pausing stops it, the sample picker
changes it, and Ctrl-C stops the server at once with status 0. Skips, saying why, where the
browser or its driver cannot be had; the user-error tests need no browser."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from avatar.cli import main
from avatar.demo import procedural_walk, walk_about

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")


def _results(tmp_path: Path) -> Path:
    """An MDM results file of two different motions, both on the spot so that they stay in the
    first framing whatever the frame (the screenshots look at the middle of the page only): a
    walk, and a wander turned a quarter about the vertical."""

    def on_the_spot(joints):
        joints = joints[:, :22].copy()
        joints[..., [0, 2]] -= joints[:, :1, [0, 2]]
        return joints

    a = on_the_spot(procedural_walk(seconds=3.0, fps=20.0).joints())
    b = on_the_spot(walk_about(seconds=3.0, fps=20.0).joints())[..., [2, 1, 0]] * [1, 1, -1]  # 90° about y
    motion = np.stack([a.transpose(1, 2, 0), b.transpose(1, 2, 0)]).astype(np.float32)
    path = tmp_path / "results.npy"
    np.save(path, {"motion": motion, "text": ["a person walks", "a person wanders"], "lengths": np.array([60, 60]),
                   "num_samples": 2, "num_repetitions": 1}, allow_pickle=True)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreadable_motion_fails_before_any_server(tmp_path, capsys):
    bad = tmp_path / "bad.npy"
    bad.write_bytes(b"not a motion")
    assert main(["view", str(bad), "--port", str(_free_port())]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.npy" in err[0]


def test_a_port_in_use_is_named(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["view", str(_results(tmp_path)), "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--port {port}" in err[0]


def test_the_port_of_a_view_just_stopped_can_be_used_again():
    # a server that closed its connections first leaves them in TIME_WAIT on its port for a
    # minute: running `view` again at once, on the same (default) port, must work. The listener
    # is made as asyncio makes viser's (SO_REUSEADDR, which its connections inherit).
    from avatar.view import check_port

    with socket.socket() as listener:
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        client = socket.create_connection(("127.0.0.1", port))
        served, _ = listener.accept()
        served.close()
        time.sleep(0.05)
        client.close()
    check_port("127.0.0.1", port)


def _figure(png: np.ndarray) -> np.ndarray:
    """The middle of the scene, where the figure stands: not the GUI panel on the right, nor
    the client's software-WebGL notice (top left) or axes (bottom left), which are colourful too."""
    w = png.shape[1]
    return png[:, int(w * 0.3): int(w * 0.68)].astype(float)


def _colourful(img: np.ndarray) -> int:
    """Pixels of the figure's colours: saturated, unlike the white page and grey grid."""
    mx, mn = img.max(-1), img.min(-1)
    return int(((mx - mn) > 60).sum())


def _ctrl_c_as_usual():
    """In the child: Ctrl-C raises KeyboardInterrupt even where this test runs with SIGINT
    ignored (a background job of a non-interactive shell passes that on, and Python then
    installs no handler of its own)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@contextlib.contextmanager
def _view_in_browser(motion: Path, *flags):
    """(headless Chromium's driver on a page of `view MOTION`, the view process)."""
    if CHROMIUM is None or DRIVER is None:
        pytest.skip("Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
    from selenium.webdriver.chrome.service import Service

    port = _free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "avatar.cli", "view", str(motion), "--port", str(port), *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            preexec_fn=_ctrl_c_as_usual)
    deadline = time.time() + 120
    line = ""
    while time.time() < deadline and "motion2avatar view: http" not in line:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            pytest.fail("view exited before serving")
    options = webdriver.ChromeOptions()
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
              "--enable-unsafe-swiftshader", "--window-size=1100,700"):
        options.add_argument(a)
    options.binary_location = CHROMIUM
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    try:
        driver.get(f"http://127.0.0.1:{port}")
        yield driver, proc
    finally:
        driver.quit()
        if proc.poll() is None:
            proc.kill()


@pytest.fixture
def browser_session(tmp_path):
    with _view_in_browser(_results(tmp_path), "--gaussians", "8000") as session:
        yield session


def _shot(driver) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(driver.get_screenshot_as_png(), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]


def _click(driver, text: str) -> None:
    """Click a button by its text, waiting for it: the panel redraws after a change."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, 30).until(
        expected_conditions.element_to_be_clickable((By.XPATH, f"//button[normalize-space()='{text}']"))).click()


def test_the_viewer_in_a_real_browser(browser_session, tmp_path):
    driver, proc = browser_session
    # the figure appears
    deadline = time.time() + 90
    while time.time() < deadline and _colourful(_figure(_shot(driver))) < 400:
        time.sleep(0.5)
    first = _figure(_shot(driver))
    assert _colourful(first) >= 400, "no figure on the page"
    # paused: nothing changes
    _click(driver, "Pause")
    time.sleep(1.0)
    a = _figure(_shot(driver))
    time.sleep(1.0)
    b = _figure(_shot(driver))
    assert np.abs(a - b).mean() < 0.01
    # the sample picker changes the figure
    from selenium.webdriver.common.by import By

    field = driver.find_element(By.XPATH, "//label[normalize-space()='Sample']/following::*[self::input or self::select][1]")
    if field.tag_name == "select":
        from selenium.webdriver.support.ui import Select

        Select(field).select_by_visible_text("1")
    else:
        field.click()
        time.sleep(0.3)
        driver.find_element(By.XPATH, "//*[@role='option' and normalize-space()='1']").click()
    # the new figure's meshes are uploaded and drawn by software WebGL: the page may be blank a while
    deadline = time.time() + 60
    while True:
        time.sleep(1.0)
        shot = _shot(driver)
        c = _figure(shot)
        if (_colourful(c) >= 400 and np.abs(c - b).mean() > 0.05) or time.time() > deadline:
            break
    assert _colourful(c) >= 400 and np.abs(c - b).mean() > 0.05
    # the client threw nothing (removing a skinned mesh made viser's throw and lose its WebGL context)
    errors = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, errors
    # playing: two screenshots a second apart differ
    _click(driver, "Play")
    time.sleep(1.0)
    first = _figure(_shot(driver))
    time.sleep(1.0)
    second = _figure(_shot(driver))
    assert np.abs(second - first).mean() > 0.05
    import cv2

    cv2.imwrite(str(tmp_path / "view.png"), shot[..., ::-1])
    if os.environ.get("M2A_VIEW_SCREENSHOT"):
        shutil.copyfile(tmp_path / "view.png", os.environ["M2A_VIEW_SCREENSHOT"])
    # a browser that goes away leaves the server serving; Ctrl-C then stops it at once, status 0
    driver.get("about:blank")
    time.sleep(1.0)
    assert proc.poll() is None
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=10) == 0


def test_avatar_view_and_render_video_from_a_camera(tmp_path):
    """The avatar view draws the figure from the client's camera (viser's: camera-to-world in
    OpenCV axes, vertical fov), and "Render video" sends an .mp4 of the selection rendered from
    that camera; with a fake client, no browser."""
    import viser

    from avatar.body import BodyModel
    from avatar.model.default import build_default_avatar
    from avatar.view import Viewer, load_entries
    from bridge.rotations import matrix_to_quat

    body = BodyModel.default()
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        viewer = Viewer(load_entries([_results(tmp_path)], body), body, lambda: build_default_avatar(num_gaussians=8000),
                        server)
        viewer.playing = False
        look, eye = viewer._framing("front")
        f = np.asarray(look) - np.asarray(eye)
        f /= np.linalg.norm(f)
        r = np.cross(f, [0.0, 1.0, 0.0])
        r /= np.linalg.norm(r)
        c2w = np.stack([r, np.cross(f, r), f], 1)  # columns: camera x (right), y (down), z (forward)

        class Camera:
            position, wxyz, fov, aspect = eye, matrix_to_quat(c2w), 0.8, 1.5

        class Client:
            camera = Camera()
            sent = {}

            def send_file_download(self, name, content):
                self.sent[name] = content

        img = viewer._avatar_image(Client())
        assert img.shape == (341, 512, 3)
        dark = (img.max(-1) - img.min(-1)) > 0.2  # the figure's colours on the white page
        ys, xs = np.nonzero(dark)
        assert dark.sum() > 2000 and abs(xs.mean() - 256) < 40  # framed in the middle, as the mesh is
        client = Client()
        viewer._render_video(client)
        (name, content), = client.sent.items()
        assert name.endswith(".mp4") and content[4:8] == b"ftyp" and len(content) > 10_000
        viewer.close()
    finally:
        server.stop()


def test_a_new_stage_is_framed_and_a_new_sample_keeps_the_users_camera(tmp_path, monkeypatch):
    """"All samples" puts more figures on stage: every page's camera, and those of pages opened
    later, are framed on them; picking another sample leaves the camera where the user orbited it."""
    import contextlib

    import viser

    from avatar.body import BodyModel
    from avatar.view import Viewer, load_entries

    class Camera:
        def __init__(self):
            self.positions = []

        def __setattr__(self, name, value):
            if name == "position":
                self.positions.append(value)
            object.__setattr__(self, name, value)

    class Client:
        camera = Camera()

        def atomic(self):
            return contextlib.nullcontext()

    monkeypatch.setattr("avatar.view.SPACING", 5.0)  # two figures then need a wider framing than one
    body = BodyModel.default()
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        viewer = Viewer(load_entries([_results(tmp_path)], body), body, None, server)
        viewer.playing = False
        one = np.array(server.initial_camera.position)
        client = Client()
        server.get_clients = lambda: {1: client}
        viewer.sample.value = "1"
        viewer._reselect()
        assert client.camera.positions == []
        viewer.all.value = True
        viewer._reselect()
        assert len(viewer.figures) == 2 and client.camera.positions[-1] == viewer._framing("front")[1]
        two = np.array(server.initial_camera.position)  # for pages opened later
        assert np.allclose(two, viewer._framing("front")[1]) and np.linalg.norm(two - one) > 1.0
        viewer.close()
    finally:
        server.stop()


def test_the_crowd_mesh_poses_like_the_body():
    """Figures of a crowd ("All samples") are a decimated body: posed, it stays on the body's
    posed surface."""
    from scipy.spatial import cKDTree

    from avatar.body import BodyModel
    from avatar.view import CROWD_FACES, _crowd_mesh

    body = BodyModel.default()
    _, v, f, w, _ = _crowd_mesh(body)
    assert len(f) <= CROWD_FACES and f.max() < len(v) and np.allclose(w.sum(1), 1, atol=1e-5)
    A = body.transforms(np.random.default_rng(0).normal(0, 0.5, (1, 24, 3)))[0]

    def posed(vertices, weights):
        T = np.einsum("vj,jab->vab", weights, A)
        return np.einsum("vab,vb->va", T[:, :3, :3], vertices) + T[:, :3, 3]

    d = cKDTree(posed(body.arrays["v_template"], body.arrays["weights"])).query(posed(v, w))[0]
    assert np.percentile(d, 95) < 0.015 and d.max() < 0.03


def _caption_blobs(png: np.ndarray) -> list:
    """Bounding boxes (x, y, w, h) of the captions over a row of figures, left to right: grey
    text in the band just above the figures' tops, left of the panel, each caption's glyphs
    merged by a small dilation. Captions that overlap merge into one box."""
    import cv2

    H, W = png.shape[:2]
    scene = png[int(0.3 * H):int(0.9 * H), :int(0.68 * W)].astype(int)
    mx, mn = scene.max(-1), scene.min(-1)
    top = np.nonzero(((mx - mn) > 60).sum(1) > 3)[0][0]  # the figures' colours begin
    band = scene[max(top - 60, 0):top]
    text = ((band.max(-1) < 200) & (np.ptp(band, -1) < 30)).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(cv2.dilate(text, np.ones((3, 5), np.uint8)), 8)
    return sorted((tuple(int(v) for v in st[:4]) for st in stats[1:] if st[4] >= 15), key=lambda b: b[0])


def test_all_samples_captions_can_each_be_read(tmp_path):
    """30 samples side by side: each figure's number stands over it, apart from its neighbours'
    (the prompts, 1.2 m apart at the heads, overlapped into one line), and the panel lists the
    prompts by those numbers."""
    from selenium.webdriver.common.by import By

    J = procedural_walk(seconds=2.0, fps=20.0).joints()[:, :22]
    J[..., [0, 2]] -= J[:, :1, [0, 2]]
    n = 30
    np.save(tmp_path / "r.npy", {"motion": np.stack([J.transpose(1, 2, 0)] * n).astype(np.float32),
                                 "text": [f"a person walks, take {i}" for i in range(n)],
                                 "lengths": np.array([len(J)] * n), "num_samples": n, "num_repetitions": 1},
            allow_pickle=True)
    with _view_in_browser(tmp_path / "r.npy") as (driver, _):
        _click(driver, "Pause")
        deadline = time.time() + 60
        while time.time() < deadline and "All samples" not in driver.page_source:
            time.sleep(0.5)
        driver.find_element(By.XPATH, "//*[normalize-space(text())='All samples']").click()
        deadline = time.time() + 120
        blobs = []
        while time.time() < deadline and len(blobs) != n:
            time.sleep(2.0)
            try:
                blobs = _caption_blobs(_shot(driver))
            except IndexError:  # no figure drawn yet
                blobs = []
        assert len(blobs) == n, blobs  # thirty captions, none merged with another
        assert all(a[0] + a[2] < b[0] for a, b in zip(blobs, blobs[1:]))
        assert "a person walks, take 29" in driver.page_source  # the panel's list


def test_with_no_page_open_the_timeline_waits(tmp_path):
    """No page connected: the play loop sends nothing and the frame stays; a page that connects
    sees playback go on from there."""
    import viser

    from avatar.body import BodyModel
    from avatar.view import Viewer, load_entries

    body = BodyModel.default()
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        clients = {}
        server.get_clients = lambda: clients
        viewer = Viewer(load_entries([_results(tmp_path)], body), body, None, server)
        time.sleep(0.5)
        frame, updates = viewer.frame, viewer.updates
        time.sleep(0.5)
        assert viewer.frame == frame and viewer.updates == updates
        clients[1] = object()  # a page opens
        time.sleep(0.5)
        assert viewer.updates > updates and viewer.frame != frame
        viewer.close()
    finally:
        server.stop()


def test_a_character_in_the_viewer(tmp_path):
    """`view --character`: the user's own character (here one standing on Z, as a Blender rig
    exported without its axis conversion) drawn upright on the floor and animated by the
    motion, in a real browser."""
    sys.path.insert(0, str(Path(__file__).parent))
    from characters import mixamo_character

    mixamo_character(tmp_path / "char.glb", z_up=True)
    with _view_in_browser(_results(tmp_path), "--character", str(tmp_path / "char.glb")) as (driver, proc):
        deadline = time.time() + 90
        while time.time() < deadline and _colourful(_figure(_shot(driver))) < 400:
            time.sleep(0.5)
        first = _shot(driver)
        assert _colourful(_figure(first)) >= 400, "no character on the page"
        rows = np.flatnonzero(((_figure(first).max(-1) - _figure(first).min(-1)) > 60).sum(1))
        assert rows[-1] - rows[0] > 0.25 * first.shape[0]  # standing, taller than it is wide: not lying on Z
        time.sleep(1.0)
        assert np.abs(_figure(_shot(driver)) - _figure(first)).mean() > 0.05  # it moves
        errors = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
        if os.environ.get("M2A_CHARACTER_SCREENSHOT"):
            import cv2

            cv2.imwrite(os.environ["M2A_CHARACTER_SCREENSHOT"], first[..., ::-1])
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
