"""Speed on a busy machine: fit, render and the rasterizer, quiet and beside one CPU-bound
process (a plain Python busy loop, started and stopped here), under candidate thread settings.

Settings (environment of the measured process, as `splat_cpu.configure_threads` sets them):
- default: nothing set (libgomp spins its idle workers, torch and warp use every core);
- passive: OMP_WAIT_POLICY=PASSIVE (idle OpenMP workers sleep at once);
- passive-1: that, and torch on one thread;
- passive-warp1: OMP_WAIT_POLICY=PASSIVE and SPLAT_CPU_THREADS=1;
- spin10k: GOMP_SPINCOUNT=10000 (idle workers spin briefly, then sleep; libgomp's default
  without a wait policy is 300,000 spins);
- torch1: torch on one thread, nothing else set;
- warp1: the rasterizer on one thread, nothing else set;
- spin1k-warp1: GOMP_SPINCOUNT=1000 and the rasterizer on one thread;
- cli: what the motion2avatar command sets for the verb (avatar.cli.THREADS; the raster
  workload takes render's).

The machine's own speed drifts by ±20 % over minutes, so settings are measured back to back:
for each workload and condition, every setting in turn.

Workloads, each in a fresh process:
- fit: 60 iterations of `avatar.fit.train.fit` (lean model) on a 4-camera x 10-frame synthetic
  dataset at 256² (made once here); iterations per second after the first 10;
- render: 120 frames of the procedural walk at 512² to .mp4 on the default avatar; frames/s;
- raster: in a process that runs torch ops between calls (as fit does), the body shell of
  benchmarks/raster.py, 100k Gaussians at 512² forward and backward, and 10k at 256² forward:
  median of 3 after one warm-up, in ms; then the same without the torch ops between calls.

Prints one JSON line per (setting, workload, condition) and a summary line per setting with
loaded / quiet ratios. Run: python benchmarks/load.py [--settings default passive ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SETTINGS = {
    "default": {},
    "passive": {"OMP_WAIT_POLICY": "PASSIVE"},
    "passive-1": {"OMP_WAIT_POLICY": "PASSIVE", "M2A_TORCH_THREADS": "1"},
    "passive-warp1": {"OMP_WAIT_POLICY": "PASSIVE", "SPLAT_CPU_THREADS": "1"},
    "spin10k": {"GOMP_SPINCOUNT": "10000"},
    "torch1": {"M2A_TORCH_THREADS": "1"},
    "warp1": {"SPLAT_CPU_THREADS": "1"},
    "spin1k-warp1": {"GOMP_SPINCOUNT": "1000", "SPLAT_CPU_THREADS": "1"},
    "cli": {"M2A_CLI_THREADS": "1"},  # what the motion2avatar command sets for that verb
}
CLI_VERB = {"fit": "fit", "render": "render", "raster": "render"}


def _torch_threads(work):
    if os.environ.get("M2A_CLI_THREADS"):
        from avatar.cli import THREADS
        from splat_cpu import configure_threads

        configure_threads(**THREADS.get(CLI_VERB[work], {}))
        return
    import torch

    if os.environ.get("M2A_TORCH_THREADS"):
        torch.set_num_threads(int(os.environ["M2A_TORCH_THREADS"]))


def work_fit(data: str) -> dict:
    _torch_threads("fit")
    from avatar.body.model import BodyModel
    from avatar.capture.data import load_dataset
    from avatar.fit.train import fit

    body = BodyModel.default()
    ds = load_dataset(data, pelvis=body.arrays["rest_joints"][0])
    marks = []

    def log(it, *rest):
        marks.append((it, time.perf_counter()))

    with tempfile.TemporaryDirectory() as tmp:
        fit(ds, body, Path(tmp) / "a.pt", iterations=60, num_gaussians=8000, progress=False, log=log)
    (i0, t0), (i1, t1) = marks[10], marks[-1]
    return {"it_per_s": round((i1 - i0) / (t1 - t0), 2)}


def work_render(_data) -> dict:
    _torch_threads("render")
    from avatar.model.default import build_default_avatar
    from avatar.demo import procedural_walk
    from avatar.render.motion import render_motion

    avatar = build_default_avatar()
    with tempfile.TemporaryDirectory() as tmp:
        render_motion(procedural_walk(seconds=0.3), avatar, Path(tmp) / "w.mp4", size=64, progress=False)
        t = time.perf_counter()
        n = render_motion(procedural_walk(seconds=4.0), avatar, Path(tmp) / "walk.mp4", size=512, progress=False)
        return {"frames_per_s": round(n / (time.perf_counter() - t), 2)}


def work_raster(_data) -> dict:
    _torch_threads("raster")
    import torch

    import splat_cpu
    sys.path.append(str(HERE))
    from raster import make_scene

    def timed(n, size, backward, busy=True):
        means, quats, scales, ops, colors, V, K, W, H = make_scene("body_shell", n, size)
        means.requires_grad_(True)
        colors.requires_grad_(True)
        fwd, bwd = [], []
        x = torch.randn(256, 256)
        for _ in range(4):
            if busy:
                (x @ x).relu_().sum()  # torch work between calls wakes its OpenMP pool, as fit's losses do
            t = time.perf_counter()
            img, _, _ = splat_cpu.rasterization(means, quats, scales, ops, colors, V, K, W, H)
            fwd.append(time.perf_counter() - t)
            if backward:
                loss = img.square().sum()
                if busy:
                    (x @ x).relu_().sum()
                t = time.perf_counter()
                loss.backward()
                bwd.append(time.perf_counter() - t)
        med = lambda v: round(1e3 * sorted(v[1:])[1], 1)  # noqa: E731 - median of 3 after a warm-up
        return med(fwd), (med(bwd) if backward else None)

    f100, b100 = timed(100_000, 512, True)
    f10, _ = timed(10_000, 256, False)
    c100, cb100 = timed(100_000, 512, True, busy=False)
    c10, _ = timed(10_000, 256, False, busy=False)
    return {"fwd_100k_512_ms": f100, "bwd_100k_512_ms": b100, "fwd_10k_256_ms": f10,
            "no_torch_ops_fwd_100k_512_ms": c100, "no_torch_ops_bwd_100k_512_ms": cb100,
            "no_torch_ops_fwd_10k_256_ms": c10}


WORK = {"fit": work_fit, "render": work_render, "raster": work_raster}


def run(setting: str, work: str, loaded: bool, data: str) -> dict:
    # not benchmarks/ itself on the path: its encodings.py would shadow the standard library's
    env = {**os.environ, **SETTINGS[setting], "PYTHONPATH": str(HERE.parent)}
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if loaded else None
    try:
        out = subprocess.run([sys.executable, __file__, "--worker", work, "--data", data], env=env,
                             capture_output=True, text=True, check=True).stdout
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    return json.loads(out.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--work", nargs="+", default=list(WORK), choices=list(WORK))
    ap.add_argument("--worker", choices=list(WORK), help=argparse.SUPPRESS)
    ap.add_argument("--data", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(WORK[args.worker](args.data)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "subject")
        if "fit" in args.work:
            sys.path.insert(0, str(HERE.parent))
            from avatar.demo import procedural_walk
            from avatar.capture.synth import write_synthetic

            write_synthetic(data, procedural_walk(seconds=1.0, fps=15.0), cameras=4, size=256, frames=10,
                            progress=False)
        for work in args.work:
            got = {}
            for loaded in (False, True):
                for setting in args.settings:
                    got[setting, loaded] = run(setting, work, loaded, data)
            for setting in args.settings:
                quiet, busy = got[setting, False], got[setting, True]
                print(json.dumps({"bench": "load", "setting": setting, "work": work, "quiet": quiet, "loaded": busy,
                                  "loaded_over_quiet": {k: round(busy[k] / quiet[k], 2) for k in quiet if quiet[k]},
                                  "quiet_over_default": {k: round(quiet[k] / got["default", False][k], 2)
                                                         for k in quiet if "default" in args.settings}}),
                      flush=True)


if __name__ == "__main__":
    main()
