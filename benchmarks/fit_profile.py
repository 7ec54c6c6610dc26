"""Where a fitting iteration's time goes: the hard protocol's default fit, profiled by torch.

Fits the hard protocol's capture (written by `benchmarks/fit.py --data DIR --protocol hard`) on
its four even training cameras with the defaults, runs `--start` iterations unprofiled (the
Gaussians have grown and the pose corrections learn by then), profiles the next `--count`
and stops. Prints one JSON line for the fit's own phases (`fit(timings=)`, seconds over all
the iterations run) and one per operator among the `--top` by self time: milliseconds and
calls per profiled iteration. The rasterizer's kernels show as its autograd functions
(Projection, Composite and their backward), the posing kernels as SkinGaussians and
ViewColors, the isometry losses as _Aiap.

Run: python benchmarks/fit_profile.py --data DIR [--start 420] [--count 40] [--top 25]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fit import LAYOUTS, hard_body  # noqa: E402


class _Enough(Exception):
    pass


def main():
    import torch

    from avatar.capture.data import load_zju
    from avatar.fit.train import fit

    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, help="benchmarks/fit.py's --data folder, with the hard protocol's capture")
    ap.add_argument("--start", type=int, default=420)
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    folder = Path(args.data)
    body, source = hard_body(folder)
    train = load_zju(folder / "hard" / "subject", pelvis=body.arrays["rest_joints"][0], cameras=LAYOUTS["even"][0],
                     frames=list(range(30)))
    profiler = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU])
    marks, timings = {}, {}

    def log(it, losses, psnr, model):
        if it == args.start - 1:
            marks["t0"] = time.perf_counter()
            profiler.__enter__()
        elif it == args.start + args.count - 1:
            profiler.__exit__(None, None, None)
            marks["wall"] = time.perf_counter() - marks["t0"]
            marks["gaussians"] = model.num_gaussians
            raise _Enough

    with tempfile.TemporaryDirectory() as tmp:
        try:
            fit(train, body, Path(tmp) / "a.pt", progress=False, log=log, timings=timings, body_source=source)
        except _Enough:
            pass
    n = args.count
    print(json.dumps({"bench": "fit_profile", "iterations_profiled": n, "gaussians": marks["gaussians"],
                      "ms_per_it_profiled": round(1000 * marks["wall"] / n, 1),
                      "phase_s_all_iterations": {k: round(v, 1) for k, v in timings.items()}}), flush=True)
    events = sorted(profiler.key_averages(), key=lambda e: -e.self_cpu_time_total)
    for e in events[:args.top]:
        print(json.dumps({"bench": "fit_profile_op", "op": e.key, "self_ms_per_it": round(e.self_cpu_time_total / 1000 / n, 2),
                          "calls_per_it": round(e.count / n, 1)}), flush=True)


if __name__ == "__main__":
    main()
