"""Fitting quality and speed on synthetic data (the issue's protocol).

`motion2avatar synth`-style data at 256²: 6 cameras on a ring (4 train, 2 held out), 40
frames of the built-in walk (30 train, 10 held out). Fits for `--iters` iterations (default
3000) and prints JSON lines: the fit's wall time and it/s, and PSNR / SSIM (full image and
inside the mask) on held-out views (held-out cameras, training frames) and held-out poses
(training cameras, unseen frames; their latent is the last training one).

Run: python benchmarks/fit.py [--iters N] [--gaussians N]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def evaluate(model, ds, cams, frames, latent):
    from avatar.fit import render
    from avatar.losses import psnr, ssim

    rows = []
    with torch.no_grad():
        for c in cams:
            for f in frames:
                img, _, _ = render(model, ds, c, f, frame_latent=latent(f))
                t, m = (torch.from_numpy(x) for x in ds.load(c, f))
                rows.append((psnr(img, t), psnr(img, t, m), float(ssim(img, t)), float(ssim(img, t, m))))
    r = np.array(rows)
    return {"psnr": round(float(r[:, 0].mean()), 2), "psnr_masked": round(float(r[:, 1].mean()), 2),
            "ssim": round(float(r[:, 2].mean()), 4), "ssim_masked": round(float(r[:, 3].mean()), 4)}


def rasterizer_ms(model, ds, repeat=10):
    """Forward + backward of splat_cpu alone on the final avatar's posed Gaussians (one view):
    the rasterizer's share of an iteration; the rest is networks, losses and bookkeeping."""
    import splat_cpu

    c = ds.cameras[0]
    V = torch.from_numpy(c.viewmat).float()
    with torch.no_grad():
        p = model.pose(torch.from_numpy(ds.poses[0]).float(), torch.from_numpy(ds.trans[0]).float(),
                       -(V[:3, :3].T @ V[:3, 3]), 0)
    args = [p["means"], p["opacities"], p["colors"], p["covars"]]
    best = float("inf")
    for _ in range(repeat):
        leaves = [a.clone().requires_grad_() for a in args]
        t = time.perf_counter()
        img, alpha, _ = splat_cpu.rasterization(leaves[0], None, None, leaves[1], leaves[2], V[None],
                                                torch.from_numpy(c.K).float()[None], c.size[0], c.size[1],
                                                covars=leaves[3])
        (img.sum() + alpha.sum()).backward()
        best = min(best, time.perf_counter() - t)
    return round(1e3 * best, 1)


def synthetic_split(tmp, body):
    """The protocol's data in `tmp`: (train, held-out views, held-out poses) datasets."""
    from avatar.data import load_zju
    from avatar.demo import procedural_walk
    from avatar.synth import write_synthetic

    root = Path(tmp) / "subject"
    write_synthetic(root, procedural_walk(seconds=40 / 15, fps=15.0), cameras=6, size=256, frames=40,
                    progress=False)
    pelvis = body.rest_joints[0].numpy()
    return (load_zju(root, pelvis=pelvis, cameras=[0, 1, 3, 4], frames=list(range(30))),
            load_zju(root, pelvis=pelvis, cameras=[2, 5], frames=list(range(0, 30, 3))),
            load_zju(root, pelvis=pelvis, cameras=[0, 1, 3, 4], frames=list(range(30, 40))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--gaussians", type=int, default=20_000)
    args = ap.parse_args()
    from avatar.body import BodyModel
    from avatar.fit import fit

    body = BodyModel.default()
    with tempfile.TemporaryDirectory() as tmp:
        train, views, poses = synthetic_split(tmp, body)
        t = time.perf_counter()
        timings = {}
        model = fit(train, body, Path(tmp) / "avatar.pt", iterations=args.iters, num_gaussians=args.gaussians,
                    progress=False, timings=timings)
        wall = time.perf_counter() - t
        raster_ms = rasterizer_ms(model, train)
        print(json.dumps({"bench": "fit", "iterations": args.iters, "gaussians_start": args.gaussians,
                          "gaussians_end": model.num_gaussians, "wall_s": round(wall, 1),
                          "it_per_s": round(args.iters / wall, 2),
                          **{f"{k}_ms_per_it": round(1e3 * v / args.iters, 1) for k, v in timings.items()},
                          "rasterizer_fwd_bwd_ms_final_avatar": raster_ms}), flush=True)
        print(json.dumps({"bench": "fit_eval", "held_out": "views (cameras 3, 6; training frames)",
                          **evaluate(model, views, [0, 1], range(10), lambda f: f * 3)}), flush=True)
        print(json.dumps({"bench": "fit_eval", "held_out": "poses (frames 30-39; training cameras)",
                          **evaluate(model, poses, range(4), range(10), lambda f: None)}), flush=True)


if __name__ == "__main__":
    main()
