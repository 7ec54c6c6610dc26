"""One rendering job of `motion2avatar batch`: what it is (`Job`, `Options`) and `run_job`, the one
job function that the local pool and the Ray actors both call, so a job gives the same output
wherever it runs."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Job:
    input: str
    output: str  # the output's path (a folder for "folder")
    sample: int | None = None  # MDM results: one (sample, repetition); None for other files
    repetition: int | None = None
    grid: bool = False


@dataclass(frozen=True)
class Options:
    """render's options, the same for every job of a batch."""

    avatar: str = "default"
    size: int = 256
    fps: float = 30.0
    camera: str = "auto"
    floor: str = "checker"
    background: str = "white"
    quality: int | None = None
    gaussians: int | None = None
    character: str | None = None  # .glb jobs: the user's own character instead of the body
    clean: bool = False  # each motion cleaned first (the clean verb's defaults)


_AVATARS: dict = {}  # per process: the avatar of each option set, built once


def _avatar(options: Options):
    key = (options.avatar, options.gaussians, options.size)
    if key not in _AVATARS:
        if options.avatar == "default":
            from avatar.model.default import build_default_avatar, default_gaussians

            _AVATARS[key] = build_default_avatar(num_gaussians=options.gaussians or default_gaussians(options.size))
        else:
            from avatar.fit.train import FittedAvatar, load_avatar

            _AVATARS[key] = FittedAvatar(load_avatar(options.avatar))
    return _AVATARS[key]


def done(job: Job) -> bool:
    """Whether the job's complete output exists (outputs are only ever renamed in complete)."""
    from bridge import outputs

    out = Path(job.output)
    return out.is_file() or (out.is_dir() and (out / outputs.MARKER).exists())


def run_job(job: Job, options: Options, worker: str = "") -> dict:
    """Render one job; returns its manifest record. Errors of the job (a bad input, an output
    that cannot be written, a bug) are recorded, not raised; interruptions are raised."""
    record = {"input": job.input, "sample": job.sample, "repetition": job.repetition, "output": job.output,
              "status": "ok", "seconds": 0.0, "frames": 0, "error": None, "worker": worker or f"pid {os.getpid()}"}
    if done(job):
        record["status"] = "skipped"
        return record
    t = time.perf_counter()
    try:
        record["frames"] = _render(job, options)
    except Exception as e:  # noqa: BLE001 - the job fails, the batch goes on
        from bridge.errors import UserError

        # a user error's message names the file and the problem; anything else is a bug: say what
        record.update(status="failed", error=str(e) if isinstance(e, UserError) else f"{type(e).__name__}: {e}")
    record["seconds"] = round(time.perf_counter() - t, 3)
    return record


def _body(options: Options):
    """The body animated files carry: the fitted avatar's, or the default body (no Gaussians built)."""
    if options.avatar == "default":
        from avatar.body import BodyModel

        return BodyModel.default()
    return _avatar(options).body


def _load(job: Job, options: Options, body):
    """The job's motion, solved on `body`'s skeleton (cleaned on it with options.clean)."""
    from bridge.formats import load_motion

    motion = load_motion(job.input, sample=job.sample or 0, repetition=job.repetition or 0,
                         rest_joints=body.arrays["rest_joints"])
    return _clean(motion, options, body)


def _clean(motion, options: Options, body):
    if not options.clean:
        return motion
    from avatar.body.motion import clean_on_body

    return clean_on_body(motion, body, contacts=motion.contacts)[0]


def _render(job: Job, options: Options) -> int:
    from avatar.render.motion import mdm_grid, render_grid, render_motion

    if Path(job.output).suffix in (".glb", ".fbx"):
        from avatar.export.gltf import save_animation

        body = _body(options)
        motion = _load(job, options, body)
        inputs = [job.input, None if options.avatar == "default" else options.avatar]
        if options.character:
            from avatar.export.character import load_character, save_on_character

            save_on_character([(motion.text or Path(job.input).stem, motion)], load_character(options.character),
                              job.output, inputs)
            return motion.num_frames
        save_animation([(motion.text or Path(job.input).stem, motion)], body, job.output, inputs=inputs)
        return motion.num_frames
    avatar = _avatar(options)
    rest = avatar.body.arrays["rest_joints"]
    inputs = [job.input, None if options.avatar == "default" else options.avatar]
    common = dict(size=options.size, fps=options.fps, camera=options.camera, background=options.background,
                  floor=options.floor, progress=False, inputs=inputs, quality=options.quality)
    if job.grid:
        tiles, columns = mdm_grid(job.input, rest, prepare=lambda m: _clean(m, options, avatar.body))
        return render_grid(tiles, avatar, job.output, columns=columns, **common)
    motion = _load(job, options, avatar.body)
    return render_motion(motion, avatar, job.output, **common)
