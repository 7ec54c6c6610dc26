"""`motion2avatar view`: look at motions in a browser, on a local viser server.

Built on viser (its React client and websocket, skinned meshes, GUI and camera), a dependency
of the package: it is small (pure Python plus a prebuilt client) and the viewer needs nothing
else. What the page shows:

- each motion as the body's skinned mesh, one mesh per segment coloured like the default
  avatar, posed in the browser: every frame sends 24 bone transforms per figure, not vertices
  (more than three figures on stage are drawn as one decimated mesh each);
- with "Avatar view" on, the avatar as our renderer draws it: splat_cpu renders the current
  frame from the browser's camera on the server and the page shows it as a JPEG background
  image (the meshes hide meanwhile);
- a floor grid, the root's path as a line, the prompt of an MDM sample as a label (on a stage
  of several figures, each figure's number, and the prompts by number in the panel);
- with no page open, the server idles: the timeline waits where it was;
- play / pause, a frame slider, speed (0.25-2x), loop; for MDM results a sample and repetition
  picker and "All samples", which lays every sample side by side in sync; several files side by
  side; camera presets (front, side, follow the root) besides the user's own orbit; "Render
  video", which renders the selection from the current camera through `render`'s path and
  offers the .mp4 as a download.
"""

from __future__ import annotations

import json
import math
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bridge.errors import UsageError
from bridge.motion import Motion
from bridge.rotations import axis_angle_to_matrix, matrix_to_quat
from bridge.skeleton import forward_kinematics

from avatar.body.model import SEGMENT_COLOURS, SEGMENT_NAMES, BodyModel
from avatar.body.motion import body_trans

SPACING = 1.2  # metres between figures side by side
SEGMENTED_UP_TO = 3  # figures drawn as one mesh per coloured segment; more on stage get one mesh each
CROWD_FACES = 3000  # faces of that one mesh (the body has 13,776-27,420)
AVATAR_SIZE = 512  # the avatar view's longer side, pixels
CAPTION_HEIGHT = 0.7  # metres at most: a figure's number on a stage of several; "30" stays within SPACING


@dataclass
class Clip:
    """One motion, posed for the browser: per frame each bone's world rotation (w, x, y, z) and
    position (the body's 24 joints, or a --character's skin joints), and the SMPL translation
    on the viewer's body (for the avatar view)."""

    name: str
    motion: Motion
    wxyz: np.ndarray  # (T, bones, 4)
    positions: np.ndarray  # (T, bones, 3)
    trans: np.ndarray  # (T, 3)
    root: int = 0  # the bone whose way the path draws

    @classmethod
    def of(cls, name: str, motion: Motion, body: BodyModel, character=None) -> "Clip":
        trans = body_trans(motion, body)
        if character is not None:
            from avatar.export.character import posed

            R, P, root = posed(motion, character)
            return cls(name, motion, matrix_to_quat(R), P, trans, root)
        R = axis_angle_to_matrix(np.asarray(motion.poses, np.float64))
        G, P = forward_kinematics(R, body.arrays["rest_joints"].astype(np.float64), trans)
        return cls(name, motion, matrix_to_quat(G), P, trans)

    @property
    def num_frames(self) -> int:
        return len(self.positions)


@dataclass
class Entry:
    """A MOTION argument: its clips by (sample, repetition), one clip (0, 0) for other files."""

    path: Path
    clips: dict
    samples: int = 1
    repetitions: int = 1


def load_entries(paths, body: BodyModel, prepare=None, character=None, **options) -> list[Entry]:
    """Read and pose every motion before a server starts: a bad file is a UserError here.
    `prepare`: optional Motion -> Motion applied to each (cleaning); `character`: a
    :class:`avatar.export.character.Character` to pose instead of the body."""
    from bridge.formats import load_motion as read

    from bridge.formats import mdm_layout

    def load_motion(*a, **k):
        m = read(*a, **k)
        return m if prepare is None else prepare(m)

    rest = body.arrays["rest_joints"]
    entries = []
    for p in paths:
        layout = mdm_layout(p)
        if layout is None:
            m = load_motion(p, rest_joints=rest, **options)
            entries.append(Entry(Path(p), {(0, 0): Clip.of(m.text or Path(p).stem, m, body, character)}))
            continue
        samples, reps, prompts = layout
        clips = {}
        for r in range(reps):
            for s in range(samples):
                m = load_motion(p, sample=s, repetition=r, rest_joints=rest, **options)
                clips[(s, r)] = Clip.of(f"{m.text} (sample {s}, repetition {r})", m, body, character)
        entries.append(Entry(Path(p), clips, samples, reps))
    return entries


def _rgb255(segment: str) -> tuple:
    """A segment's colour as viser takes it, 0-255 integers."""
    return tuple(int(round(255 * c)) for c in SEGMENT_COLOURS[segment])


def _segment_meshes(body: BodyModel):
    """Per segment (name, vertices, faces, skin weights, colour 0-255): the body split so each
    mesh has one colour, vertices re-indexed to those its faces use."""
    v, f, w = body.arrays["v_template"], body.arrays["faces"], body.arrays["weights"]
    seg = body.arrays["segments"][f[:, 0]] if body.arrays["segments"] is not None else np.zeros(len(f), int)
    out = []
    for k, name in enumerate(SEGMENT_NAMES if body.arrays["segments"] is not None else ("skin",)):
        faces = f[seg == k]
        if not len(faces):
            continue
        used, inverse = np.unique(faces, return_inverse=True)
        out.append((name, v[used], inverse.reshape(-1, 3), w[used], _rgb255(name)))
    return out


def _crowd_mesh(body: BodyModel):
    """The body as one mesh of CROWD_FACES faces, for stages of many figures: (name, vertices,
    faces, skin weights, colour 0-255). Quadric edge collapses (fast-simplification); each new
    vertex takes the skin weights of the body's vertex nearest to it. With software WebGL 30
    full bodies drew 0.33 times a second, 30 of these about once (benchmarks/view.py)."""
    import fast_simplification
    from scipy.spatial import cKDTree

    v, f, w = body.arrays["v_template"], body.arrays["faces"], body.arrays["weights"]
    v2, f2 = fast_simplification.simplify(v.astype(np.float64), f.astype(np.int64), target_count=CROWD_FACES)
    nearest = cKDTree(v).query(v2)[1]
    return "body", v2.astype(np.float32), f2, w[nearest], _rgb255("upper_clothing")


def _distance(figures: int) -> float:
    """How far the front camera stands from a stage of this many figures side by side: the row
    fills about two thirds of a landscape page at viser's 75-degree field of view."""
    return max(3.5, 0.65 * SPACING * figures)


def camera_matrices(position, wxyz, fov: float, width: int, height: int):
    """viser's camera (camera-to-world pose in OpenCV axes, vertical fov in radians) as our
    world-to-camera 4×4 and pinhole K at width × height."""
    from bridge.rotations import quat_to_matrix

    R = quat_to_matrix(np.asarray(wxyz, np.float64))
    V = np.eye(4)
    V[:3, :3] = R.T
    V[:3, 3] = -R.T @ np.asarray(position, np.float64)
    f = 0.5 * height / math.tan(0.5 * fov)
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    return V, K


class Viewer:
    """The server's state and its loops. `entries` as `load_entries` gives; `avatar` draws the
    avatar view and the videos (the default avatar, or a fitted one), or is a function that
    makes it, called the first time it is needed (the page opens without waiting for it)."""

    def __init__(self, entries: list[Entry], body: BodyModel, avatar, server, character=None):
        self.entries, self.body, self._avatar, self.server = entries, body, avatar, server
        self.character = character
        self.frame, self.playing, self.lock = 0, True, threading.Lock()
        self.figures = []  # (clip, [mesh handles, then the path's and caption's], offset)
        # skinned meshes by (figure number, segmented?), hidden when not on stage and reused:
        # viser's client (1.1.1) throws while removing a skinned mesh ("Cannot read properties of
        # null (reading 'remove')"), and the WebGL context it then loses leaves the page blank
        self._pool = {}
        self.avatar_frames = 0  # avatar images sent (benchmarks/view.py counts them)
        self.played = 0  # frames of playback time that passed, and the updates sent for them
        self.updates = 0
        self.stop = threading.Event()
        self._meshes = _segment_meshes(body)
        self._crowd = None  # made when a crowd is first on stage
        self._bones = np.tile([1.0, 0, 0, 0], (24, 1)), body.arrays["rest_joints"]  # the skin's rest, viser's way
        if character is not None:  # the character's own skinned mesh, in one colour, on stage at any count
            from avatar.export.character import display

            v, f, w, R, P, colour = display(character)
            self._meshes = self._crowd = [("character", v.astype(np.float32), f, w.astype(np.float32),
                                           tuple(int(round(255 * c)) for c in colour))]
            self._bones = matrix_to_quat(R), P
        self._hidden = False
        sc = server.scene
        sc.set_up_direction("+y")
        # No environment map: viser's client prefilters its default one in the browser, and with
        # software WebGL that alone held the first figure back by 12 s (benchmarks/view.py). A
        # hemisphere light stands in for its ambient part, beside viser's two default lights.
        sc.configure_environment_map(None)
        sc.add_light_hemisphere("/ambient", sky_color=(255, 255, 255), ground_color=(120, 110, 100), intensity=2.5)
        # the floor under the feet: the lowest ankle of the first figure's first frame, less the
        # body's ankle height at rest
        first = entries[0].clips[next(iter(entries[0].clips))]
        self.floor_y = 0.0 if character is not None else float(
            first.positions[:, [7, 8], 1].min() + body.arrays["v_template"][:, 1].min()
            - body.arrays["rest_joints"][[7, 8], 1].min())
        widest = sum(len(e.clips) for e in entries) * SPACING + 6.0  # every sample side by side
        sc.add_grid("/floor", width=max(20.0, widest), height=20, plane="xz", cell_size=0.5, section_size=1.0,
                    position=(0.0, self.floor_y, 0.0))
        self._gui()
        self._show()
        server.initial_camera.up = (0.0, 1.0, 0.0)
        self._frame_new_pages()
        server.on_client_connect(self._connect)
        self._threads = [threading.Thread(target=self._play, daemon=True),
                         threading.Thread(target=self._avatar_loop, daemon=True)]
        for t in self._threads:
            t.start()

    def close(self) -> None:
        """Stop the playback and avatar threads and wait for them (up to 2 s each), so that none
        of them sends a GUI update after the server has stopped."""
        self.stop.set()
        for t in self._threads:
            t.join(timeout=2.0)

    @property
    def avatar(self):
        if callable(self._avatar):
            self._avatar = self._avatar()
        return self._avatar

    # ------------------------------------------------------------------ what is shown

    def selection(self) -> list[tuple[Clip, float]]:
        """The clips on stage and their x offsets: per file the picked sample (or all)."""
        clips = []
        for e in self.entries:
            if e.samples * e.repetitions > 1 and self.all.value:
                clips += list(e.clips.values())
            else:
                key = (min(int(self.sample.value), e.samples - 1), min(int(self.repetition.value), e.repetitions - 1))
                clips.append(e.clips[key])
        return [(c, (k - (len(clips) - 1) / 2) * SPACING) for k, c in enumerate(clips)]

    def _show(self) -> None:
        sc = self.server.scene
        for _, handles, _ in self.figures:
            for h in handles[:self._skinned]:
                h.visible = False
            for h in handles[self._skinned:]:
                h.remove()
        self.figures = []
        clips = self.selection()
        # every mesh costs 48 bone messages a frame, every triangle a software WebGL's time: with
        # many figures on stage, one lighter mesh each
        segmented = len(clips) <= SEGMENTED_UP_TO or self.character is not None
        if not segmented and self._crowd is None:
            self._crowd = _crowd_mesh(self.body)
        meshes = self._meshes if segmented else [self._crowd]
        self._skinned = len(meshes)
        for k, (clip, dx) in enumerate(clips):
            handles = self._pool.get((k, segmented))
            if handles is None:
                handles = self._pool[(k, segmented)] = [sc.add_mesh_skinned(
                    f"/figure{k}/{'segments' if segmented else 'whole'}/{name}", v, f,
                    bone_wxyzs=self._bones[0], bone_positions=self._bones[1], skin_weights=w, color=colour)
                    for name, v, f, w, colour in meshes]
            for h in handles:
                h.position = (dx, 0.0, 0.0)
                h.visible = True
            handles = list(handles)
            path = clip.positions[:, clip.root].copy()
            path[:, 1] = self.floor_y + 0.01
            if len(path) > 1:
                handles.append(sc.add_spline_catmull_rom(f"/figure{k}/path", path, thickness=0.01,
                                                         color=(230, 120, 40), position=(dx, 0.0, 0.0)))
            handles.append(self._caption(k, clip, len(clips), (dx + path[0, 0], 2.0, path[0, 2])))
            self.figures.append((clip, handles, dx))
        self.legend.content = "\n".join(f"**{k + 1}** {c.name}  " for k, (c, _) in enumerate(clips))
        self.legend.visible = len(clips) > 1
        self._hidden = False  # new meshes start visible
        longest = max(c.num_frames for c, _ in clips)
        self.slider.max = max(longest - 1, 1)
        self.fps = clips[0][0].motion.fps
        self._pose()

    def _caption(self, k: int, clip: Clip, count: int, position):
        """One figure's caption: its prompt for a figure alone; on a stage of several, its number
        (the panel lists the prompts by number), sized in the scene, so that it never grows
        wider than the 1.2 m between figures: readable at the framing, larger as one zooms in."""
        sc = self.server.scene
        if count == 1:
            return sc.add_label(f"/figure{k}/caption", clip.name, position=position, anchor="bottom-center")
        height = min(CAPTION_HEIGHT, 0.06 * _distance(count))
        return sc.add_label(f"/figure{k}/caption", str(k + 1), position=position, anchor="bottom-center",
                            font_size_mode="scene", font_scene_height=height)

    def _pose(self) -> None:
        """Send frame `self.frame` of every figure: 24 bone transforms a mesh, queued as viser's
        own bone messages (its per-bone setters cost four times as much: casts and comparisons)."""
        from viser import _messages

        hide = bool(self.avatar_view.value)
        with self.server.atomic():
            for clip, handles, dx in self.figures:
                t = min(self.frame, clip.num_frames - 1)
                wxyz, pos = clip.wxyz[t].tolist(), clip.positions[t].tolist()
                for h in handles[:self._skinned]:
                    queue, name = h._impl.api._queue_scene_message, h.name
                    for j in range(len(wxyz)):
                        queue(_messages.SetBoneOrientationMessage(name, j, tuple(wxyz[j])))
                        queue(_messages.SetBonePositionMessage(name, j, tuple(pos[j])))
                    if hide != self._hidden:
                        h.visible = not hide
            self._hidden = hide

    # ------------------------------------------------------------------ controls

    def _gui(self) -> None:
        gui = self.server.gui
        self.play_button = gui.add_button("Pause")
        self.slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0)
        self.speed = gui.add_slider("Speed", min=0.25, max=2.0, step=0.25, initial_value=1.0)
        self.loop = gui.add_checkbox("Loop", initial_value=True)
        mdm = [e for e in self.entries if e.samples * e.repetitions > 1]
        samples = max((e.samples for e in mdm), default=1)
        reps = max((e.repetitions for e in mdm), default=1)
        self.sample = gui.add_dropdown("Sample", [str(s) for s in range(samples)], visible=bool(mdm))
        self.repetition = gui.add_dropdown("Repetition", [str(r) for r in range(reps)], visible=bool(mdm))
        self.all = gui.add_checkbox("All samples", initial_value=False, visible=bool(mdm))
        self.preset = gui.add_button_group("Camera", ("front", "side", "follow"))
        self.avatar_view = gui.add_checkbox("Avatar view", initial_value=False)
        self.render_button = gui.add_button("Render video")
        self.legend = gui.add_markdown("", visible=False)  # the prompts of the figures' numbers
        self.progress = gui.add_progress_bar(0.0, visible=False)

        @self.play_button.on_click
        def _(_):
            self.playing = not self.playing
            self.play_button.label = "Pause" if self.playing else "Play"

        @self.slider.on_update
        def _(_):
            if int(self.slider.value) != self.frame:
                self.frame = int(self.slider.value)
                self._pose()

        for control in (self.sample, self.repetition, self.all):
            control.on_update(lambda _: self._reselect())

        @self.preset.on_click
        def _(event):
            self.follow = event.target.value == "follow"
            for client in self.server.get_clients().values():
                self._frame_camera(client, event.target.value)

        @self.render_button.on_click
        def _(event):
            threading.Thread(target=self._render_video, args=(event.client,), daemon=True).start()

        self.follow = False

    def _reselect(self) -> None:
        """Show the new selection; a stage with more or fewer figures is framed anew on every
        page (the user's own orbit is kept while the count stays, as between samples)."""
        with self.lock:
            before = len(self.figures)
            self._show()
            if len(self.figures) != before:
                self._frame_new_pages()
                for client in self.server.get_clients().values():
                    self._frame_camera(client, "follow" if self.follow else "front")

    def _frame_new_pages(self) -> None:
        """Every page that opens from now on starts framed on the stage from the front (the
        client applies viser's initial camera on connecting)."""
        cam = self.server.initial_camera
        cam.look_at, cam.position = self._framing("front")

    def _connect(self, client) -> None:
        client.camera.up_direction = (0.0, 1.0, 0.0)

    def _framing(self, preset: str):
        """(look-at point, camera position) for a preset: front and side frame every figure at
        the current frame; follow stands behind-front of the first figure's root."""
        clips = self.figures if preset != "follow" else self.figures[:1]
        centre = np.mean([c.positions[min(self.frame, c.num_frames - 1), c.root] + [dx, 0, 0] for c, _, dx in clips], 0)
        dist = _distance(len(clips))
        if preset == "front" and len(clips) > SEGMENTED_UP_TO:
            # a long row: look right of its middle, so that it stands clear of the panel on the right
            centre = centre + [0.4 * dist, 0.0, 0.0]
        offset = {"front": (0.0, 0.5, dist), "side": (dist, 0.5, 0.0), "follow": (0.0, 0.6, 3.5)}[preset]
        return tuple(float(x) for x in centre), tuple(float(x) for x in centre + np.array(offset))

    def _frame_camera(self, client, preset: str) -> None:
        look, position = self._framing(preset)
        with client.atomic():
            client.camera.up_direction = (0.0, 1.0, 0.0)
            client.camera.position = position
            client.camera.look_at = look

    # ------------------------------------------------------------------ loops

    def _play(self) -> None:
        last = time.perf_counter()
        while not self.stop.is_set():
            watched = bool(self.server.get_clients())
            time.sleep(0.005 if self.playing and watched else 0.05)  # paused or unwatched: nearly idle
            now = time.perf_counter()
            if not (self.playing and watched):  # the timeline waits where it is for the next page
                last = now
                continue
            step = 1.0 / (self.fps * float(self.speed.value))
            n = int((now - last) / step)  # frames due: when posing falls behind, skip, keep time
            if n == 0:
                continue
            last += n * step
            self.played += n
            self.updates += 1
            with self.lock:
                nxt = self.frame + n
                if nxt > self.slider.max:
                    nxt = nxt % (self.slider.max + 1) if self.loop.value else int(self.slider.max)
                if nxt != self.frame:
                    self.frame = nxt
                    self.slider.value = nxt
                    self._pose()
                    if self.follow:
                        for client in self.server.get_clients().values():
                            self._frame_camera(client, "follow")

    def _avatar_image(self, client) -> np.ndarray:
        """The avatar of the first figure at the current frame from the client's camera."""
        from avatar.render.motion import splat_frame

        cam = client.camera
        aspect = max(float(cam.aspect), 1e-3)
        W, H = (AVATAR_SIZE, max(16, round(AVATAR_SIZE / aspect))) if aspect >= 1 else \
            (max(16, round(AVATAR_SIZE * aspect)), AVATAR_SIZE)
        V, K = camera_matrices(cam.position, cam.wxyz, float(cam.fov), W, H)
        rgb = np.ones((H, W, 3), np.float32)
        for clip, _, dx in self.figures:
            t = min(self.frame, clip.num_frames - 1)
            poses = np.asarray(clip.motion.poses[t], dtype=np.float32)
            trans = np.asarray(clip.trans[t] + [dx, 0, 0], dtype=np.float32)
            gaussians = self.avatar.frame(poses, trans, (-(V[:3, :3].T @ V[:3, 3])).astype(np.float32))
            img, alpha = splat_frame(gaussians, V, K, W, H)
            rgb = img + (1 - alpha) * rgb
        return np.clip(rgb, 0, 1)

    def _avatar_loop(self) -> None:
        shown = False
        drawn = {}  # client id -> what its last image showed: nothing new, nothing drawn
        while not self.stop.is_set():
            if not self.avatar_view.value:
                if shown:
                    self.server.scene.set_background_image(None)
                    with self.lock:
                        self._pose()
                    shown = False
                time.sleep(0.05)
                continue
            if not shown:
                with self.lock:
                    self._pose()
                shown = True
            busy = False
            for cid, client in list(self.server.get_clients().items()):
                cam = client.camera
                key = (self.frame, id(self.figures), tuple(np.round(cam.position, 5)), tuple(np.round(cam.wxyz, 5)),
                       round(float(cam.fov), 5), round(float(cam.aspect), 4))
                if drawn.get(cid) == key:
                    continue
                img = self._avatar_image(client)
                client.scene.set_background_image((img * 255).astype(np.uint8), format="jpeg", jpeg_quality=85)
                drawn[cid] = key
                self.avatar_frames += 1
                busy = True
            if not busy:
                time.sleep(0.01 if self.server.get_clients() else 0.05)

    def _render_video(self, client) -> None:
        """The selection (its first figure) from the client's camera through `render`'s path."""
        from avatar.render.motion import render_motion

        clip = self.figures[0][0]
        size = AVATAR_SIZE
        V, K = camera_matrices(client.camera.position, client.camera.wxyz, float(client.camera.fov), size, size)
        self.progress.visible, self.progress.value = True, 0.0
        with tempfile.TemporaryDirectory(prefix="m2a-view-") as work:
            cam = Path(work) / "camera.json"
            cam.write_text(json.dumps({"K": K.tolist(), "R": V[:3, :3].tolist(), "t": V[:3, 3].tolist()}))
            out = Path(work) / "motion.mp4"

            def tick(done, total):
                self.progress.value = 100.0 * done / max(total, 1)

            render_motion(clip.motion, self.avatar, out, size=size, fps=clip.motion.fps, camera=str(cam),
                          progress=False, on_frame=tick)
            name = "".join(ch if ch.isalnum() else "_" for ch in clip.name)[:60].strip("_") or "motion"
            client.send_file_download(f"{name}.mp4", out.read_bytes())
        self.progress.visible = False


def check_port(host: str, port: int) -> None:
    """UsageError naming --port when the port cannot be bound (viser would pick another). The
    probe binds as the server will (asyncio sets SO_REUSEADDR on POSIX): connections of the
    last `view` on this port, closed but in TIME_WAIT, do not hold it; a listener does."""
    import os
    import socket

    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        if os.name == "posix":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            raise UsageError(f"--port {port}: cannot listen on {host}:{port} ({e.strerror}); pass another --port")


def serve(paths, *, avatar, body: BodyModel, host: str = "127.0.0.1", port: int = 8080, ready=None,
          prepare=None, character=None, **options) -> None:
    """Load the motions (each through `prepare`, a Motion -> Motion, when given; posed on
    `character` when given), start the server, print its URL and serve until Ctrl-C."""
    import viser

    entries = load_entries(paths, body, prepare=prepare, character=character, **options)
    check_port(host, port)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    viewer = Viewer(entries, body, avatar, server, character)
    print(f"motion2avatar view: http://{host}:{port} (Ctrl-C to stop)", flush=True)
    if ready is not None:
        ready(viewer)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
        server.stop()
