"""Rendering many motions: `motion2avatar batch`, on a local pool of processes or on Ray.

A batch is a list of `Job`s (one per input file, or per (sample, repetition) of an MDM results
file), planned by `plan`, each rendered by `run_job`: the one job function both executors
call, so a job gives the same output wherever it runs. Jobs whose complete output exists are
skipped (outputs appear only when complete, so existence means complete); a failing job
records its error and the batch goes on. Every finished job appends one line to
DIR/manifest.jsonl: input, sample, repetition, output, status (ok, failed, skipped), seconds,
frames, error, worker.

Local: `--workers N` long-lived processes (warp kernels load and the avatar is built once per
process), at most two jobs in flight per worker, so memory does not grow with the job count.
Ray: the same jobs on actors spread over a cluster (`avatar.batch_ray`).
"""

from __future__ import annotations

import glob
import json
import os
import signal
import sys
import time
from pathlib import Path

from bridge.errors import UsageError

from avatar.jobs import Job, Options, run_job

MOTION_SUFFIXES = (".npy", ".npz", ".pkl", ".bvh", ".csv")  # .txt only named: folders hold other texts
EXTS = (".mp4", ".webm", ".png", "folder", ".glb", ".fbx")
MANIFEST = "manifest.jsonl"


# --------------------------------------------------------------------------------- planning


def expand_inputs(inputs) -> list[Path]:
    """Files, folders (every motion file below them) and globs, in order, without repeats."""
    found, seen = [], set()
    for text in inputs:
        if any(c in text for c in "*?["):
            matches = sorted(glob.glob(text, recursive=True))
            if not matches:
                raise UsageError(f"{text}: the pattern matches no file")
            paths = [Path(m) for m in matches]
        elif Path(text).is_dir():
            paths = sorted(p for p in Path(text).rglob("*") if p.suffix.lower() in MOTION_SUFFIXES and p.is_file())
            if not paths:
                raise UsageError(f"{text}: the folder holds no motion file ({', '.join(MOTION_SUFFIXES)})")
        elif Path(text).exists():
            paths = [Path(text)]
        else:
            raise UsageError(f"{text}: no such file, folder or pattern")
        for p in paths:
            key = p.resolve()
            if p.is_file() and key not in seen:
                seen.add(key)
                found.append(p)
    return found


def _mdm_layout(path: Path):
    """(samples, repetitions, prompts) if `path` is an MDM results file, else None. A file that
    cannot be read is left for its job to fail on."""
    from bridge.formats import mdm_layout

    try:
        return mdm_layout(path)
    except Exception:  # noqa: BLE001 - the job reports it
        return None


def plan(inputs, out_dir, ext: str = ".mp4", grid: bool = False) -> list[Job]:
    """The batch's jobs. Outputs are named from the input's stem (plus _sS_rR for one MDM
    sample); inputs with the same stem are told apart by their parent folders."""
    if ext not in EXTS:
        raise UsageError(f"--ext: expected one of {', '.join(EXTS)}, got {ext!r}")
    if grid and ext in (".glb", ".fbx"):
        raise UsageError(f"--grid renders videos and sheets; --ext {ext} writes one animated file per motion")
    out_dir = Path(out_dir)
    files = expand_inputs(inputs)
    names = _unique_names(files)
    jobs = []
    for path, name in zip(files, names):
        layout = None if grid else _mdm_layout(path)
        suffix = "" if ext == "folder" else ext
        if layout is None:
            jobs.append(Job(str(path), str(out_dir / f"{name}{suffix}"), grid=grid))
            continue
        samples, reps, _ = layout
        for r in range(reps):
            for s in range(samples):
                jobs.append(Job(str(path), str(out_dir / f"{name}_s{s}_r{r}{suffix}"), s, r))
    return jobs


def _unique_names(files: list[Path]) -> list[str]:
    """A name per file: its stem, or parent_stem (then grandparent_parent_stem ...) where stems
    repeat. Bailando's `*.pkl.npy` keep their inner suffix off too."""
    def stem(p: Path, depth: int) -> str:
        base = p.name
        for suffix in MOTION_SUFFIXES:  # x.pkl.npy -> x
            while base.lower().endswith(suffix) and len(base) > len(suffix):
                base = base[: -len(suffix)]
        parts = list(p.resolve().parent.parts[-depth:]) if depth else []
        return "_".join(parts + [base])

    depth = [0] * len(files)
    for _ in range(64):
        names = [stem(p, d) for p, d in zip(files, depth)]
        clashes = {n for n in names if names.count(n) > 1}
        if not clashes:
            return names
        for i, n in enumerate(names):
            if n in clashes:
                depth[i] += 1
    raise UsageError(f"inputs whose names cannot be told apart: {sorted(clashes)[:3]}")


# --------------------------------------------------------------------------------- local pool


_busy = False  # a pool process: whether a job is under way


def _worker_init(threads: int) -> None:
    """A pool process: its share of the cores; Ctrl-C is the driver's to handle (it stops the
    pool). SIGTERM from the driver unwinds the job under way, which removes its temporaries,
    and ends the process (`_pool_job`); an idle process just ends."""
    from bridge.errors import interrupt

    def stop(signum, frame):
        if not _busy:
            os._exit(128 + signum)
        interrupt(signum, frame)

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, stop)
    from splat_cpu import configure_threads

    configure_threads(wait_policy=None, torch_threads=threads, warp_threads=threads)


def _pool_job(job: Job, options: Options) -> dict:
    global _busy
    from bridge.errors import Interrupted

    _busy = True
    try:
        return run_job(job, options)
    except Interrupted as e:  # unwound (temporaries removed): end here, not with the next queued job
        os._exit(128 + e.signum)
    finally:
        _busy = False


def default_workers() -> int:
    """Measured on the 2-vCPU machines (benchmarks/batch.py): one process per core, each on
    one thread, beats one process on two threads, because posing, IK and encoding leave a
    single process's second core idle much of the time."""
    return max(1, os.cpu_count() or 1)


class Manifest:
    """DIR/manifest.jsonl, appended and flushed one line per finished job."""

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / MANIFEST
        self.f = open(self.path, "a", encoding="utf-8")

    def write(self, record: dict) -> None:
        self.f.write(json.dumps(record) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self) -> None:
        self.f.close()


def run_batch(jobs: list[Job], options: Options, out_dir, *, workers: int | None = None, ray: str | None = None,
              progress: bool = True) -> list[dict]:
    """Run `jobs`, appending each record to DIR/manifest.jsonl as it finishes; returns the
    failed jobs' records. Local processes unless `ray` (an address, or 'auto')."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out {out_dir}: exists and is not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(out_dir)
    failed, frames, t0 = [], 0, time.perf_counter()
    bar = tqdm(total=len(jobs), desc="batch", unit="job", disable=not progress)
    try:
        if ray is not None:
            from avatar.batch_ray import run_on_ray

            results = run_on_ray(jobs, options, ray, workers)
        else:
            results = _run_local(jobs, options, workers or default_workers())
        for record in results:
            manifest.write(record)
            if record["status"] == "failed":
                failed.append(record)
            frames += record["frames"]
            bar.update(1)
            bar.set_postfix({"frames/s": f"{frames / max(time.perf_counter() - t0, 1e-9):.1f}",
                             "failed": len(failed)}, refresh=False)
    finally:
        bar.close()
        manifest.close()
    return failed


def _run_local(jobs, options, workers):
    """Yields records as jobs finish; at most 2 jobs per worker in flight."""
    if workers == 1:  # in this process: no start-up, same job function
        for job in jobs:
            yield run_job(job, options)
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    threads = max(1, (os.cpu_count() or 1) // workers)
    # the workers load torch before their initializer runs (unpickling the job function does),
    # so their OpenMP wait policy comes from the environment they inherit
    from splat_cpu import WAIT_POLICY

    os.environ.setdefault("OMP_WAIT_POLICY", WAIT_POLICY)
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                               initargs=(threads,))
    pending = {}  # future: its job

    def done():
        finished, _ = wait(pending, return_when=FIRST_COMPLETED)
        for f in finished:
            del pending[f]
        return finished

    try:
        for job in jobs:
            pending[pool.submit(_pool_job, job, options)] = job
            if len(pending) >= 2 * workers:
                for f in done():
                    yield f.result()
        while pending:
            for f in done():
                yield f.result()
        pool.shutdown()
    except BaseException:
        # Ctrl-C or a signal: stop the workers; each removes its temporaries as it unwinds
        for proc in list(getattr(pool, "_processes", {}).values()):  # the executor does not expose them
            proc.terminate()  # SIGTERM
        pool.shutdown(wait=True, cancel_futures=True)
        # and whatever a worker could not remove (a signal that landed in its own clean-up, say):
        # the workers have ended, so every temporary of an unfinished job is an orphan now
        from bridge.outputs import sweep_temporaries

        for job in pending.values():
            sweep_temporaries(Path(job.output))
        raise


def summary(failed: list[dict], out=None) -> None:
    """One line per failed job on stderr."""
    for r in failed:
        where = f"sample {r['sample']}, repetition {r['repetition']}: " if r["sample"] is not None else ""
        error = r["error"] if r["input"] in r["error"] else f"{r['input']}: {r['error']}"
        print(f"failed: {where}{error}", file=out or sys.stderr)
