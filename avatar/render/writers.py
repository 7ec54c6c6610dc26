"""Frame writers, one per output kind: H.264 .mp4 and VP9 .webm (PyAV's FFmpeg), a .png contact
sheet, and a folder of PNG frames with alpha (+ EXR frames). Each writes under a temporary name
beside its target (`bridge.outputs`) until `close()`; `abort()` removes everything written.

`frame_writer(out, ...)` picks the writer from OUT's extension and checks the target before any
frame is rendered: a file output never replaces a folder, a folder output must be new, empty or
one of ours, and no output may be one of the verb's inputs.
"""

from __future__ import annotations

import re
from fractions import Fraction
from pathlib import Path

import numpy as np

from bridge import outputs
from bridge.errors import UsageError

SHEET_FRAMES = 8  # a .png output is a contact sheet of this many frames, evenly spaced
FRAME_NAME = re.compile(r"^\d{6}\.(png|exr)$")  # what a folder of frames holds (besides the marker)
# codec, pixel format, options: H.264 for players everywhere (browsers, QuickTime, chat tools);
# VP9 in WebM for browsers. CRF picks the quality; faststart puts the index first for streaming.
# One encoder thread: the encoder shares the machine with the renderer drawing the next frame,
# and its own threads only add their overhead (x264: 16 -> 11 ms of CPU a 512² frame). x264's
# ultrafast motion search with CABAC, the deblocking filter, B-frames and 4x4 intra partitions
# turned back on: 5 ms of CPU a frame against veryfast's 11 (superfast: 7), and at CRF 23 a
# closer match to the frames than veryfast at 20 (44.0 against 42.6 dB PSNR), in files 1.8
# times larger (benchmarks/RESULTS.md, rendering, 2026-12-15).
VIDEO = {
    ".mp4": ("libx264", "yuv420p", {"crf": "23", "preset": "ultrafast", "threads": "1",
                                     "x264-params": "cabac=1:deblock=1:bframes=3:partitions=i4x4"}),
    ".webm": ("libvpx-vp9", "yuv420p", {"crf": "32", "b": "0", "deadline": "realtime", "cpu-used": "8",
                                         "row-mt": "1", "threads": "1"}),
}


def is_frame(name: str) -> bool:
    return FRAME_NAME.match(name) is not None


def _rgb8(image: np.ndarray) -> np.ndarray:
    """uint8 rgb of a float image in [0, 1] (H, W, 3 or 4), rounded and saturated in one pass."""
    import cv2

    return cv2.convertScaleAbs(np.ascontiguousarray(image[..., :3]), alpha=255.0)


class VideoWriter:
    """H.264 (.mp4) or VP9 (.webm), 8-bit 4:2:0; odd sizes are padded by a repeated edge row or
    column (4:2:0 needs even ones)."""

    def __init__(self, out: Path, width: int, height: int, fps: float, quality: int | None = None):
        import av

        codec, pix_fmt, options = VIDEO[out.suffix.lower()]
        options = dict(options)
        if quality is not None:
            options["crf"] = str(quality)
        self.out, self.tmp = out, outputs.temp_path(out, out.suffix)
        self.count = 0
        mp4 = out.suffix.lower() == ".mp4"
        self.container = av.open(str(self.tmp), mode="w", format="mp4" if mp4 else "webm",
                                 options={"movflags": "+faststart"} if mp4 else {})
        try:
            rate = Fraction(fps).limit_denominator(1001)
            self.stream = self.container.add_stream(codec, rate=rate, options=options)
            self.stream.width, self.stream.height = width + width % 2, height + height % 2
            self.stream.pix_fmt = pix_fmt
        except Exception as e:  # noqa: BLE001 - the codec refused the settings
            self.abort()
            raise UsageError(f"{out}: cannot encode {out.suffix} at {width}x{height}, {fps:g} fps ({e})") from None

    def write(self, image, layer=None, depth=None) -> None:
        """image: (H, W, 3 or 4) float in [0, 1]; layer and depth are for EXR frames only."""
        import av
        import cv2

        rgb = _rgb8(image)
        if rgb.shape[0] % 2 or rgb.shape[1] % 2:
            rgb = np.pad(rgb, ((0, rgb.shape[0] % 2), (0, rgb.shape[1] % 2), (0, 0)), mode="edge")
        # OpenCV's BT.601 limited-range 4:2:0 conversion, the same as swscale's default here,
        # in a third of its time
        yuv = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)
        for packet in self.stream.encode(av.VideoFrame.from_ndarray(yuv, format="yuv420p")):
            self.container.mux(packet)
        self.count += 1

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()
        outputs.publish(self.tmp, self.out)

    def abort(self) -> None:
        try:
            self.container.close()
        except Exception:  # noqa: BLE001 - closing a half-written file may fail; it is removed anyway
            pass
        outputs.remove(self.tmp)


class SheetWriter:
    """A .png contact sheet of `SHEET_FRAMES` frames evenly spaced over `total`, 4 a row.
    `keeps` lists those frames: the caller draws and writes only them, in that order."""

    def __init__(self, out: Path, total: int):
        self.out, self.tmp = out, outputs.temp_path(out, ".png")
        picks = np.linspace(0, max(total - 1, 0), min(SHEET_FRAMES, max(total, 1))).round()
        self.keeps = sorted({int(i) for i in picks})
        self.tiles = []
        self.count = 0

    def write(self, image, layer=None, depth=None) -> None:
        self.tiles.append(_rgb8(image))
        self.count += 1

    def close(self) -> None:
        import cv2

        tiles = self.tiles
        cols = min(4, len(tiles))
        rows = [np.concatenate(tiles[i:i + cols] + [np.full_like(tiles[0], 255)] * (cols - len(tiles[i:i + cols])), 1)
                for i in range(0, len(tiles), cols)]
        cv2.imwrite(str(self.tmp), cv2.cvtColor(np.concatenate(rows, 0), cv2.COLOR_RGB2BGR))
        outputs.publish(self.tmp, self.out)

    def abort(self) -> None:
        outputs.remove(self.tmp)


class FolderWriter:
    """%06d.png frames with alpha, and with `exr` %06d.exr frames: linear, premultiplied RGBA
    and Z depth in metres, as compositors expect. The folder carries `outputs.MARKER`."""

    def __init__(self, out: Path, exr: bool = False):
        self.out, self.tmp, self.exr = out, outputs.temp_path(out), exr
        self.tmp.mkdir()
        (self.tmp / outputs.MARKER).write_text("frames written by motion2avatar render\n")
        self.count = 0

    def write(self, image, layer=None, depth=None) -> None:
        import cv2

        name = str(self.tmp / f"{self.count:06d}.png")
        if image.shape[-1] == 4:
            cv2.imwrite(name, cv2.cvtColor(cv2.convertScaleAbs(np.ascontiguousarray(image), alpha=255.0),
                                           cv2.COLOR_RGBA2BGRA))
        else:
            cv2.imwrite(name, cv2.cvtColor(_rgb8(image), cv2.COLOR_RGB2BGR))
        if self.exr:
            self._write_exr(layer, depth)
        self.count += 1

    def _write_exr(self, rgba, depth):
        import OpenEXR

        a = rgba[..., 3].astype(np.float32)
        c = np.clip(rgba[..., :3], 0, 1)
        lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)
        channels = {"R": lin[..., 0] * a, "G": lin[..., 1] * a, "B": lin[..., 2] * a, "A": a,
                    "Z": (depth if depth is not None else np.zeros_like(a)).astype(np.float32)}
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        OpenEXR.File(header, channels).write(str(self.tmp / f"{self.count:06d}.exr"))

    def close(self) -> None:
        outputs.publish(self.tmp, self.out, is_frame)

    def abort(self) -> None:
        outputs.remove(self.tmp)


class BackgroundWriter:
    """Finishes and writes each frame on one background thread, so that compositing and
    encoding (which release the GIL in warp, OpenCV and FFmpeg) overlap the drawing of the
    next frame. At most one frame is in flight; the caller must not change what it has
    submitted. An error in the thread is raised by the next `submit` or by `close`; `abort`
    waits for the frame in flight, then aborts the writer."""

    def __init__(self, writer):
        from concurrent.futures import ThreadPoolExecutor

        self.writer = writer
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="m2a-writer")
        self._pending = None

    @property
    def count(self) -> int:
        return self.writer.count

    @property
    def keeps(self):
        """The frames the writer keeps (a contact sheet's), or None for every frame."""
        return getattr(self.writer, "keeps", None)

    def _wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def _finish_and_write(self, make, args) -> None:
        self.writer.write(*make(*args))

    def submit(self, make, *args) -> None:
        """Queue a frame: make(*args) -> (image, layer, depth) runs on the thread, then the
        frame goes to the writer."""
        self._wait()
        self._pending = self._pool.submit(self._finish_and_write, make, args)

    def close(self) -> None:
        self._wait()
        self._pool.shutdown()
        self.writer.close()

    def abort(self) -> None:
        try:
            self._wait()
        except BaseException:  # noqa: BLE001 - the frame's own error; the output goes anyway
            pass
        self._pool.shutdown()
        self.writer.abort()


def frame_writer(out, width: int, height: int, fps: float, exr: bool = False, total: int = 0, inputs=(),
                 quality: int | None = None):
    """The writer for OUT: .mp4, .webm, .png (contact sheet), or no extension (a folder of
    frames), for frames of width x height. `inputs`: paths the output must not be. `quality`:
    the video's CRF (lower is better; defaults 23 for H.264, 32 for VP9)."""
    out = Path(out)
    suffix = out.suffix.lower()
    if quality is not None and not 0 <= quality <= 63:
        raise UsageError(f"--quality: expected a CRF from 0 to 63, got {quality}")
    if suffix and suffix not in VIDEO and suffix != ".png":
        raise UsageError(f"{out}: unknown output extension '{out.suffix}'; use .mp4, .webm, .png (a contact "
                         "sheet), or a folder for PNG frames")
    if exr and suffix:
        raise UsageError("--exr writes frames into a folder: give a folder as OUT")
    if suffix:
        outputs.check_file_target(out, inputs)
    else:
        outputs.check_folder_target(out, is_frame, inputs)
    outputs.sweep_temporaries(out)
    if suffix in VIDEO:
        return VideoWriter(out, width, height, fps, quality)
    if suffix == ".png":
        return SheetWriter(out, total)
    return FolderWriter(out, exr)
