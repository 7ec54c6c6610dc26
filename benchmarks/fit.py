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
                rows.append((psnr(img, t), psnr(img, t, m), float(ssim(img, t))))
    r = np.array(rows)
    return {"psnr": round(float(r[:, 0].mean()), 2), "psnr_masked": round(float(r[:, 1].mean()), 2),
            "ssim": round(float(r[:, 2].mean()), 4)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--gaussians", type=int, default=20_000)
    args = ap.parse_args()
    from avatar.body import BodyModel
    from avatar.data import load_zju
    from avatar.demo import procedural_walk
    from avatar.fit import fit
    from avatar.synth import write_synthetic

    body = BodyModel.default()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "subject"
        write_synthetic(root, procedural_walk(seconds=40 / 15, fps=15.0), cameras=6, size=256, frames=40,
                        progress=False)
        pelvis = body.rest_joints[0].numpy()
        train = load_zju(root, pelvis=pelvis, cameras=[0, 1, 3, 4], frames=list(range(30)))
        t = time.perf_counter()
        model = fit(train, body, Path(tmp) / "avatar.pt", iterations=args.iters, num_gaussians=args.gaussians,
                    progress=False)
        wall = time.perf_counter() - t
        print(json.dumps({"bench": "fit", "iterations": args.iters, "gaussians": args.gaussians,
                          "wall_s": round(wall, 1), "it_per_s": round(args.iters / wall, 2)}), flush=True)
        views = load_zju(root, pelvis=pelvis, cameras=[2, 5], frames=list(range(0, 30, 3)))
        print(json.dumps({"bench": "fit_eval", "held_out": "views (cameras 3, 6; training frames)",
                          **evaluate(model, views, [0, 1], range(10), lambda f: f * 3)}), flush=True)
        poses = load_zju(root, pelvis=pelvis, cameras=[0, 1, 3, 4], frames=list(range(30, 40)))
        print(json.dumps({"bench": "fit_eval", "held_out": "poses (frames 30-39; training cameras)",
                          **evaluate(model, poses, range(4), range(10), lambda f: None)}), flush=True)


if __name__ == "__main__":
    main()
