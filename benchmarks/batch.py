"""`motion2avatar batch` against a shell loop of `motion2avatar render`, locally and on Ray.

Prints JSON lines:
- loop: `render` once per job in a fresh process, as a shell loop does (the first --loop-jobs
  jobs; throughput per job extrapolates, since every call pays the same start-up);
- local: the same jobs (100 MDM motions: the fixture's 30 per file, repeated) through
  `batch` with the default workers; jobs per minute and the ratio to the loop;
- local_1: the same with --workers 1 (for choosing the default);
- ray: the same through `--ray auto` on this machine; ratio to local;
- overhead: per-job cost beyond rendering frames, from tiny jobs (4 frames at 64²) with one
  in-process worker: (wall − frames × per-frame time) / jobs;
- resume: a batch SIGKILLed half-way, then re-run: jobs redone whose output was complete, and
  partial files left;
- many: N tiny jobs (default 10,000) locally: peak RSS of the driver and the workers at a
  quarter and at the end, and whether the manifest has every job.

Run: python benchmarks/batch.py [--jobs 100] [--loop-jobs 10] [--many 10000] [--skip ray ...]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "fixtures" / "mdm_humanml3d_results.npy"
CLI = [sys.executable, "-m", "avatar.cli"]
RENDER = ["--size", "256", "--fps", "20"]


def inputs(tmp: Path, jobs: int) -> list[Path]:
    """Copies of the fixture (30 motions each) in a scratch folder, enough for `jobs`."""
    files = []
    for i in range(-(-jobs // 30)):
        p = tmp / f"results{i}.npy"
        shutil.copy(SHARED, p)
        files.append(p)
    return files


def manifest(out: Path) -> list[dict]:
    path = out / "manifest.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def batch(files, out, *extra, jobs=None):
    """Run batch on `files`, stopping the job list at `jobs` with a glob-free list of inputs."""
    t = time.perf_counter()
    subprocess.run(CLI + ["batch", *map(str, files), "--out", str(out), *RENDER, *extra], check=False,
                   capture_output=True)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=100)
    ap.add_argument("--loop-jobs", type=int, default=10)
    ap.add_argument("--many", type=int, default=10_000)
    ap.add_argument("--skip", nargs="*", default=[], choices=["loop", "local", "local_1", "ray", "overhead",
                                                                "resume", "many"])
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        files = inputs(tmp, args.jobs)
        # exactly `jobs` jobs: the last copy trimmed to the remainder through a results file of its own
        keep = args.jobs - 30 * (len(files) - 1)
        if keep < 30:
            import numpy as np

            d = np.load(files[-1], allow_pickle=True).item()
            n = keep
            d = {**d, "motion": d["motion"][:n], "lengths": d["lengths"][:n], "text": d["text"][:n],
                 "num_samples": n, "num_repetitions": 1}
            np.save(files[-1], d, allow_pickle=True)
        results = {}
        if "loop" not in args.skip:
            t = time.perf_counter()
            for k in range(args.loop_jobs):
                s, r = k % 10, k // 10 % 3
                subprocess.run(CLI + ["render", str(files[0]), "--sample", str(s), "--repetition", str(r),
                                      "--out", str(tmp / f"loop{k}.mp4"), *RENDER], check=True, capture_output=True)
            per_job = (time.perf_counter() - t) / args.loop_jobs
            results["loop"] = per_job
            print(json.dumps({"bench": "loop", "jobs": args.loop_jobs, "s_per_job": round(per_job, 2),
                              "jobs_per_min": round(60 / per_job, 1)}), flush=True)
        for name, extra in (("local", []), ("local_1", ["--workers", "1"]), ("ray", ["--ray", "auto"])):
            if name in args.skip:
                continue
            out = tmp / name
            wall = batch(files, out, *extra)
            rec = manifest(out)
            ok = sum(r["status"] == "ok" for r in rec)
            frames = sum(r["frames"] for r in rec)
            results[name] = wall / max(ok, 1)
            line = {"bench": name, "jobs": len(rec), "ok": ok, "frames": frames, "wall_s": round(wall, 1),
                    "jobs_per_min": round(60 * ok / wall, 1), "frames_per_s": round(frames / wall, 1)}
            if "loop" in results:
                line["vs_loop"] = round(results["loop"] / results[name], 2)
            if name == "ray" and "local" in results:
                line["vs_local"] = round(results["local"] / results[name], 2)
            print(json.dumps(line), flush=True)
        if "overhead" not in args.skip:
            print(json.dumps(overhead(tmp)), flush=True)
        if "resume" not in args.skip:
            print(json.dumps(resume(tmp, files[0])), flush=True)
        if "many" not in args.skip:
            print(json.dumps(many(tmp, args.many)), flush=True)


def _tiny(path: Path, frames=4):
    import numpy as np

    from bridge.skeleton import NEUTRAL_REST_JOINTS

    j = NEUTRAL_REST_JOINTS[None, :22] + np.linspace(0, 0.1, frames)[:, None, None] * [0, 0, 1]
    np.save(path, j)


def overhead(tmp: Path, n: int = 40) -> dict:
    """Tiny jobs in this process (workers=1): the per-frame cost measured on one long render."""
    import torch

    from avatar.batch import Options, plan, run_batch
    from avatar.jobs import _avatar
    from avatar.demo import procedural_walk
    from avatar.render.motion import render_motion

    src = tmp / "tiny"
    src.mkdir()
    for i in range(n):
        _tiny(src / f"t{i}.npy")
    opts = Options(size=64, fps=20.0)
    avatar = _avatar(opts)
    render_motion(procedural_walk(seconds=0.3), avatar, tmp / "warm.mp4", size=64, progress=False)
    t = time.perf_counter()
    frames = render_motion(procedural_walk(seconds=5.0, fps=20.0), avatar, tmp / "long.mp4", size=64, progress=False)
    per_frame = (time.perf_counter() - t) / frames
    jobs = plan([str(src)], tmp / "tiny_out")
    t = time.perf_counter()
    run_batch(jobs, opts, tmp / "tiny_out", workers=1, progress=False)
    wall = time.perf_counter() - t
    total_frames = sum(r["frames"] for r in manifest(tmp / "tiny_out"))
    del torch
    return {"bench": "overhead", "jobs": n, "frames_per_job": total_frames / n, "per_frame_ms": round(1e3 * per_frame, 2),
            "per_job_overhead_s": round((wall - total_frames * per_frame) / n, 3)}


def resume(tmp: Path, results: Path) -> dict:
    out = tmp / "resume"
    cmd = CLI + ["batch", str(results), "--out", str(out), *RENDER, "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    while len(manifest(out)) < 15:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, as an OOM killer or kill -9 would
    proc.wait()
    first = manifest(out)
    complete = {r["output"] for r in first if r["status"] == "ok"}
    left = [p.name for p in out.iterdir() if p.name.startswith(".")]
    subprocess.run(cmd, check=False, capture_output=True)
    second = manifest(out)[len(first):]
    redone = [r["output"] for r in second if r["status"] == "ok" and r["output"] in complete]
    partial = [p.name for p in out.iterdir() if p.name.startswith(".")]
    return {"bench": "resume", "jobs": 30, "done_before_kill": len(complete), "temporaries_after_kill": len(left),
            "redone_after_resume": len(redone), "partial_files_after_resume": len(partial),
            "all_done": sum(r["status"] in ("ok", "skipped") for r in second) == 30}


def many(tmp: Path, n: int) -> dict:
    src = tmp / "many"
    src.mkdir()
    _tiny(src / "seed.npy")
    for i in range(n):
        os.link(src / "seed.npy", src / f"m{i:05d}.npy")
    (src / "seed.npy").unlink()
    out = tmp / "many_out"
    cmd = CLI + ["batch", str(src), "--out", str(out), "--size", "64", "--ext", ".png", "--floor", "none"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    samples = []
    t = time.perf_counter()
    while proc.poll() is None:
        time.sleep(2.0)
        samples.append((len(manifest(out)), _rss_tree(proc.pid)))
    wall = time.perf_counter() - t
    rec = manifest(out)
    quarter = next((m for k, m in samples if k >= n // 4), None)
    return {"bench": "many", "jobs": n, "wall_s": round(wall, 1), "manifest_lines": len(rec),
            "ok": sum(r["status"] == "ok" for r in rec), "rss_mb_at_quarter": quarter,
            "rss_mb_at_end": samples[-2][1] if len(samples) > 1 else None,
            "rss_mb_max": max(m for _, m in samples) if samples else None}


def _rss_tree(pid: int) -> float:
    """Resident MB of a process and its children (from /proc)."""
    total = 0
    pids = [pid]
    try:
        children = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
        pids += [int(c) for c in children]
    except OSError:
        pass
    for p in pids:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
        except OSError:
            pass
    return round(total / 1024, 1)


if __name__ == "__main__":
    main()
