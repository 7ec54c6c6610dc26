"""The viewer's figures in a real headless Chromium (software WebGL), one JSON line each.

- start_to_first_frame_s: `motion2avatar view` launched (kernels compiled) -> the first frame
  the browser composites with the figure in it, by the browser's own frame times (CDP
  screencast), split into the command's start to its URL and the page's navigation to that
  frame. "first_visit": the first page of the viewer in a browser that was already running (its
  launch, browser_launch_s, is not counted); "repeat_visit": `view` run again on the same port
  and the page opened again in that browser, as when the day's next samples are looked at;
- all_mode: the 30 motions of ../shared's MDM results: load (read + IK + pose) seconds, and
  playback rate in "All samples" against the motions' fps;
- page_draws_per_s_playing: animation frames the page draws per second while a figure plays
  (software WebGL in a 1100×700 window: the browser's side of playback);
- avatar_view_fps: server images (512², default avatar) reaching the page per second, playing;
- paused_cpu: the server's CPU (share of one core) over 10 s, paused, page open;
- unwatched_cpu: the same over 5 s, playing "All samples" of 31 motions (../shared's 30 and a
  walk) after the last page closed: the server idles until a page opens;
- memory: the server's peak RSS with the 30 motions on stage.

Run: python benchmarks/view.py [--unwatched]   (needs chromium, chromium-driver, selenium; ../shared for all_mode)
"""

from __future__ import annotations

import json
import resource
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "fixtures" / "mdm_humanml3d_results.npy"


def port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def browser():
    """Headless Chromium with software WebGL, on an empty tab (first_figure_frame navigates it)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    o = webdriver.ChromeOptions()
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
              "--enable-unsafe-swiftshader", "--window-size=1100,700"):
        o.add_argument(a)
    o.binary_location = shutil.which("chromium")
    d = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=o)
    d.get("about:blank")
    return d


def figure_pixels(img: np.ndarray) -> int:
    """Figure-coloured pixels of a BGR page image: saturated ones in the middle of the scene
    (the client's software-WebGL notice, top left, and its axes, bottom left, are colourful too,
    and were counted as the figure before commit d1ac8fa)."""
    img = img[:, int(img.shape[1] * 0.3): int(img.shape[1] * 0.68)].astype(int)
    return int(((img.max(-1) - img.min(-1)) > 60).sum())


def first_figure_frame(driver, url: str, timeout: float = 60.0, pixels: int = 400) -> tuple[float, float] | None:
    """Navigate `driver`'s tab to `url`; (wall time of the navigation, seconds from it to the
    first frame the browser composited with the figure: `pixels` figure_pixels), None when
    none within `timeout`.

    The frames come from a screencast on a DevTools connection of our own beside chromedriver's,
    each with its swap time. A screenshot cannot time this: it asks the page for a new frame,
    and a page busy compiling shaders took 3-6 s to give one (the figures measured before commit
    653ccda include that wait)."""
    import base64
    import urllib.request

    import cv2
    from websockets.sync.client import connect

    devtools = driver.capabilities["goog:chromeOptions"]["debuggerAddress"]
    with urllib.request.urlopen(f"http://{devtools}/json") as r:
        page = next(t for t in json.load(r) if t["type"] == "page")
    with connect(page["webSocketDebuggerUrl"], max_size=None) as ws:
        ids = iter(range(1, 1 << 30))

        def send(method, **params):
            ws.send(json.dumps({"id": next(ids), "method": method, "params": params}))

        send("Page.enable")
        send("Page.startScreencast", format="jpeg", quality=80)
        t_nav = time.time()
        send("Page.navigate", url=url)
        while (left := timeout - (time.time() - t_nav)) > 0:
            try:
                m = json.loads(ws.recv(timeout=left))
            except TimeoutError:
                break
            if m.get("method") != "Page.screencastFrame":
                continue
            frame = m["params"]
            send("Page.screencastFrameAck", sessionId=frame["sessionId"])
            img = cv2.imdecode(np.frombuffer(base64.b64decode(frame["data"]), np.uint8), cv2.IMREAD_COLOR)
            if frame["metadata"]["timestamp"] > t_nav and figure_pixels(img) >= pixels:
                send("Page.stopScreencast")
                return t_nav, frame["metadata"]["timestamp"] - t_nav
    return None


# animation frames the page gets in 3 s, per second: how often software WebGL draws the scene
DRAWS = """return await new Promise(done => { let n = 0; const t0 = performance.now();
  function tick() { n++; if (performance.now() - t0 < 3000) requestAnimationFrame(tick); else done(n / 3); }
  requestAnimationFrame(tick); });"""


def start_to_first_frame(motion: Path, visits: int = 3) -> list[dict]:
    """One browser, launched and left to settle as a user's is; `visits` times: `view` started
    on the same port, the page opened, its first figure frame timed, the server stopped with
    Ctrl-C and the tab left (about:blank), as a user moves on to the next motion."""
    import signal

    p = port()
    t = time.perf_counter()
    d = browser()
    launch = time.perf_counter() - t
    time.sleep(3.0)  # a user's browser is not starting up beside the command
    out = []
    for visit in range(visits):
        t0 = time.time()
        proc = subprocess.Popen([sys.executable, "-m", "avatar.cli", "view", str(motion), "--port", str(p)],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        while "motion2avatar view: http" not in proc.stdout.readline():
            if proc.poll() is not None:
                raise RuntimeError(f"view exited with {proc.returncode}: {proc.stdout.read()}")
        t1 = time.time()
        shown = first_figure_frame(d, f"http://127.0.0.1:{p}")
        row = {"visit": "first_visit" if visit == 0 else "repeat_visit", "start_to_url_s": round(t1 - t0, 2),
               "browser_launch_s": round(launch, 2)}
        if shown is None:
            row["start_to_first_frame_s"] = None
        else:
            t_nav, seconds = shown
            row.update(start_to_first_frame_s=round(t_nav + seconds - t0, 2), page_to_figure_s=round(seconds, 2))
        out.append(row)
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        proc.wait()
        d.get("about:blank")
        time.sleep(1.0)
    d.quit()
    return out


def in_process(paths, all_samples: bool, wait_s: float = 120.0):
    """Serve in this process; returns (viewer, driver, load seconds, seconds from the page's
    navigation to the first frame with the figures, None when there was none within `wait_s`)."""
    from avatar.model.default import build_default_avatar
    from avatar.view import serve

    avatar = build_default_avatar()
    box, p = {}, port()
    t0 = time.perf_counter()
    threading.Thread(target=serve, args=(paths,), kwargs=dict(avatar=avatar, body=avatar.body, port=p,
                                                              ready=lambda v: box.update(viewer=v)),
                     daemon=True).start()
    while "viewer" not in box:
        time.sleep(0.01)
    load = time.perf_counter() - t0
    viewer = box["viewer"]
    if all_samples:
        viewer.all.value = True
        viewer._reselect()
    d = browser()
    # framed to hold 30 figures 1.2 m apart, each is a few pixels wide: 30 of them make about 400
    shown = first_figure_frame(d, f"http://127.0.0.1:{p}", timeout=wait_s, pixels=200 if all_samples else 400)
    return viewer, d, load, None if shown is None else round(shown[1], 1)


def unwatched_cpu(walk: Path) -> dict:
    viewer, d, _, _ = in_process([SHARED, walk], all_samples=True)
    d.quit()  # the last page closes (a page navigated away from may stay in the browser's back cache)
    time.sleep(2)
    frame, c0, t0 = viewer.frame, time.process_time(), time.perf_counter()
    time.sleep(5)
    share = (time.process_time() - c0) / (time.perf_counter() - t0)
    row = {"bench": "view", "unwatched_cpu_share_of_one_core": round(share, 4), "motions": 31,
           "frame_held": viewer.frame == frame}
    viewer.stop.set()
    return row


def main():
    from avatar.demo import procedural_walk

    tmp = Path("/tmp/m2a-view-bench")
    tmp.mkdir(exist_ok=True)
    walk = procedural_walk(seconds=10, fps=30).joints()[:, :22]
    walk[..., [0, 2]] -= walk[:, :1, [0, 2]]  # on the spot: in the middle of the page at every frame
    np.save(tmp / "walk.npy", walk.astype(np.float32))
    if "--unwatched" in sys.argv:  # this figure alone
        print(json.dumps(unwatched_cpu(tmp / "walk.npy")), flush=True)
        return
    for _ in range(3):
        for row in start_to_first_frame(tmp / "walk.npy"):
            print(json.dumps({"bench": "view", **row}), flush=True)
    if SHARED.exists():
        viewer, d, load, shown = in_process([SHARED], all_samples=True)
        p0, u0, t0 = viewer.played, viewer.updates, time.perf_counter()
        time.sleep(5)
        dt = time.perf_counter() - t0
        print(json.dumps({"bench": "view", "all_mode_figures": len(viewer.figures), "load_s": round(load, 2),
                          "page_to_figures_s": shown,
                          "playback_frames_per_s": round((viewer.played - p0) / dt, 1),
                          "poses_sent_per_s": round((viewer.updates - u0) / dt, 1), "motion_fps": viewer.fps,
                          "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)}),
              flush=True)
        d.quit()
        viewer.stop.set()
        print(json.dumps(unwatched_cpu(tmp / "walk.npy")), flush=True)
    viewer, d, _, _ = in_process([tmp / "walk.npy"], all_samples=False)
    time.sleep(3)
    print(json.dumps({"bench": "view", "page_draws_per_s_playing": round(d.execute_script(DRAWS), 1)}), flush=True)
    viewer.avatar_view.value = True
    time.sleep(5)  # the first seconds come slower (14.3 images/s, then 15.6-15.8 in a run alone)
    n0, t0 = viewer.avatar_frames, time.perf_counter()
    time.sleep(10)
    fps = (viewer.avatar_frames - n0) / (time.perf_counter() - t0)
    print(json.dumps({"bench": "view", "avatar_view_fps": round(fps, 1), "size": 512}), flush=True)
    viewer.avatar_view.value = False
    viewer.playing = False
    time.sleep(2)
    c0, t0 = time.process_time(), time.perf_counter()
    time.sleep(10)
    print(json.dumps({"bench": "view", "paused_cpu_share_of_one_core":
                      round((time.process_time() - c0) / (time.perf_counter() - t0), 3)}), flush=True)
    d.quit()


if __name__ == "__main__":
    main()
