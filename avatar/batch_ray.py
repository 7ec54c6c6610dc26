"""`motion2avatar batch --ray`: the batch's jobs on Ray actors, across a cluster.

Nothing needs a filesystem shared between the nodes. The avatar file goes through Ray's
object store once; each job's input file goes through it as bytes; an actor renders the job
with `avatar.jobs.run_job` (the local pool's job function) into its own temporary folder and
returns the output's bytes, which the driver writes where the user said, atomically. One
actor per CPU of the cluster (or `--workers`), each keeping its avatar and warp kernels for
every job it runs.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

from bridge.errors import UsageError

from avatar.jobs import Job, Options, done, run_job


def _import_ray():
    try:
        import ray
    except ImportError:
        raise UsageError("--ray needs Ray, an optional extra: pip install 'motion2avatar[ray]'") from None
    return ray


def connect(address: str):
    """Join the cluster at `address`; 'auto' joins a running one, or starts a local one."""
    ray = _import_ray()
    if ray.is_initialized():
        return ray
    kw = {"log_to_driver": False, "include_dashboard": False}
    if address == "auto":
        try:
            ray.init(address="auto", **kw)
        except ConnectionError:  # no cluster running: start one on this machine
            ray.init(**kw)
    else:
        try:
            ray.init(address=address, **kw)
        except ConnectionError as e:
            raise UsageError(f"--ray {address}: no Ray cluster answers there ({e})") from None
    return ray


class Renderer:
    """A Ray actor: renders jobs from bytes to bytes in its own temporary folder."""

    def __init__(self, options: Options, avatar_bytes: bytes | None):
        from splat_cpu import configure_threads

        # one CPU per actor, as Ray reserved it
        configure_threads(torch_threads=1, warp_threads=1)
        self.tmp = Path(tempfile.mkdtemp(prefix="m2a-ray-"))
        if avatar_bytes is not None:
            (self.tmp / "avatar.pt").write_bytes(avatar_bytes)
            options = replace(options, avatar=str(self.tmp / "avatar.pt"))
        self.options = options
        import ray

        self.node = ray.get_runtime_context().get_node_id()

    def close(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def run(self, job: Job, data: bytes) -> tuple[Job, dict, dict]:
        """(the job, its record, {name: bytes} of its output: one file under "", or a folder's
        files)."""
        work = Path(tempfile.mkdtemp(dir=self.tmp))
        try:
            src = work / Path(job.input).name
            src.write_bytes(data)
            out = work / "out" / Path(job.output).name
            out.parent.mkdir()
            record = run_job(replace(job, input=str(src), output=str(out)), self.options,
                             worker=f"ray node {self.node[:12]} pid {os.getpid()}")
            record.update(input=job.input, output=job.output)
            files = {}
            if out.is_file():
                files[""] = out.read_bytes()
            elif out.is_dir():
                files = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
            return job, record, files
        finally:
            shutil.rmtree(work, ignore_errors=True)


def _write(job: Job, files: dict) -> None:
    """The output as the actor made it, written atomically where the user said."""
    from bridge import outputs
    from avatar.render.writers import is_frame

    if "" in files:
        with outputs.atomic_output(job.output, [job.input]) as tmp:
            tmp.write_bytes(files[""])
        return
    with outputs.atomic_folder(job.output, is_frame, [job.input]) as tmp:
        for name, data in files.items():
            if name != outputs.MARKER:
                (tmp / name).write_bytes(data)


def run_on_ray(jobs: list[Job], options: Options, address: str, workers: int | None = None):
    """Yields each job's record as it finishes (skipped jobs first, without leaving the driver)."""
    ray = connect(address)
    from ray.util import ActorPool

    todo = []
    for job in jobs:
        if done(job):
            yield run_job(job, options, worker="driver")  # records the skip
        else:
            todo.append(job)
    if not todo:
        return
    n = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    avatar_bytes = None if options.avatar == "default" else Path(options.avatar).read_bytes()
    avatar_ref = ray.put(avatar_bytes)
    actor = ray.remote(num_cpus=1)(Renderer)
    actors = [actor.remote(options, avatar_ref) for _ in range(min(n, len(todo)))]
    pool = ActorPool(actors)

    def submit(a, job):
        return a.run.remote(job, ray.put(Path(job.input).read_bytes()))

    try:
        for job, record, files in pool.map_unordered(submit, todo):
            if record["status"] == "ok":
                try:
                    _write(job, files)
                except Exception as e:  # noqa: BLE001 - this job's output failed, the batch goes on
                    record.update(status="failed", error=f"{type(e).__name__}: {e}")
            yield record
    finally:
        try:
            ray.get([a.close.remote() for a in actors], timeout=30)
        except Exception:  # noqa: BLE001 - an actor that died has nothing left to remove
            pass
        for a in actors:
            ray.kill(a)
        ray.shutdown()  # disconnects from a cluster we joined; stops one we started
