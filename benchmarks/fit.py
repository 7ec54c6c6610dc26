"""Fitting quality and speed on synthetic data (the issue's protocol).

`avatar.capture.synth` data at 512² (the subject about 70 % of the frame's height, stripes, checks
and a small print): 8 cameras on a ring; the avatar is fitted on 4 of them, evenly spaced
(0°, 90°, 180°, 270°), and 30 frames of the built-in walk (done on the spot), and evaluated
on the 4 cameras between them, at 512², on
- held-out views: the training frames (every third);
- held-out frames: frames 30–39 of the same walk;
- an unseen motion: MDM's "A person throws a ball" (`../shared/fixtures`, sample 0, through
  our IK), 10 frames spread over it (rendered as above); skipped without ../shared.
Prints JSON lines: the fit's wall time, it/s and where the time goes; masked PSNR against
wall time every `--curve-every` iterations (on 4 held-out views, eval time excluded); and
the three splits' PSNR / SSIM (full image, masked, subject box) for each `--model`.

Run: python benchmarks/fit.py [--iters N] [--gaussians N] [--model lean 3dgs-avatar]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

SHARED = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "mdm_humanml3d_results.npy"
TRAIN_CAMS, TEST_CAMS = [0, 2, 4, 6], [1, 3, 5, 7]


def synthetic_split(tmp, body, size=512):
    """The protocol's datasets in `tmp` (written there unless already present): train,
    held-out views, held-out frames, unseen motion (None without ../shared)."""
    from avatar.capture.data import load_zju
    from avatar.demo import procedural_walk
    from avatar.capture.synth import write_synthetic
    from bridge.formats import load_motion

    root = Path(tmp) / "subject"
    if not root.exists():
        write_synthetic(root, procedural_walk(seconds=40 / 15, fps=15.0), cameras=8, size=size, frames=40,
                        progress=False)
    pelvis = body.rest_joints[0].numpy()
    out = [load_zju(root, pelvis=pelvis, cameras=TRAIN_CAMS, frames=list(range(30))),
           load_zju(root, pelvis=pelvis, cameras=TEST_CAMS, frames=list(range(0, 30, 3))),
           load_zju(root, pelvis=pelvis, cameras=TEST_CAMS, frames=list(range(30, 40)))]
    if SHARED.exists():
        throw = load_motion(SHARED, sample=0, rest_joints=body.rest_joints.numpy())
        throw = throw.resample(throw.fps * 9.5 / (throw.num_frames - 1))  # 10 frames over the whole throw
        unseen = Path(tmp) / "unseen"
        if not unseen.exists():
            write_synthetic(unseen, throw, cameras=8, size=size, frames=10, progress=False)
        out.append(load_zju(unseen, pelvis=pelvis, cameras=TEST_CAMS))
    else:
        out.append(None)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=1200)
    ap.add_argument("--gaussians", type=int, default=20_000)
    ap.add_argument("--model", nargs="+", default=["lean", "3dgs-avatar"])
    ap.add_argument("--curve-every", type=int, default=200)
    ap.add_argument("--lr", type=float, default=1e-3,
                    help="fit's lr: the networks' rate (3dgs-avatar), the skinning logits' (lean); 0 freezes them")
    ap.add_argument("--data", help="keep the synthetic data and the fitted avatars in this folder, and reuse the "
                                   "data (default: a temporary folder)")
    args = ap.parse_args()
    from avatar.body.model import BodyModel
    from avatar.fit.evaluate import evaluate, view_metrics
    from avatar.fit.train import fit, render

    body = BodyModel.default()
    with tempfile.TemporaryDirectory() as tmp:
        if args.data:
            Path(args.data).mkdir(exist_ok=True)
        t = time.perf_counter()
        train, views, frames, unseen = synthetic_split(args.data or tmp, body)
        print(json.dumps({"bench": "fit_data", "synth_s": round(time.perf_counter() - t, 1)}), flush=True)
        probe = [(c, f) for c, f in zip(range(4), (0, 3, 6, 9))]
        for kind in args.model:
            curve, spent = [], [0.0]

            def log(it, losses, p, model):
                if (it + 1) % args.curve_every and it + 1 != args.iters:
                    return
                t_eval = time.perf_counter()
                elapsed = t_eval - t0 - spent[0]
                with torch.no_grad():
                    ps = []
                    for c, f in probe:
                        img = render(model, views, c, f, frame_latent=None)[0].clamp(0, 1)
                        target, mask = views.load(c, f)
                        ps.append(view_metrics(img, torch.from_numpy(target), torch.from_numpy(mask))["psnr_masked"])
                spent[0] += time.perf_counter() - t_eval
                curve.append((it + 1, round(elapsed, 1), round(float(np.mean(ps)), 2)))

            timings = {}
            t0 = time.perf_counter()
            model = fit(train, body, Path(args.data or tmp) / f"{kind}.pt", iterations=args.iters, num_gaussians=args.gaussians,
                        progress=False, timings=timings, model=kind, log=log, lr=args.lr)
            wall = time.perf_counter() - t0 - spent[0]
            print(json.dumps({"bench": "fit", "model": kind, "iterations": args.iters, "lr": args.lr,
                              "gaussians_start": args.gaussians, "gaussians_end": model.num_gaussians,
                              "wall_s": round(wall, 1), "it_per_s": round(args.iters / wall, 2),
                              **{f"{k}_ms_per_it": round(1e3 * v / args.iters, 1) for k, v in timings.items()}}),
                  flush=True)
            print(json.dumps({"bench": "fit_curve", "model": kind,
                              "iteration_wall_s_psnr_masked": [list(c) for c in curve]}), flush=True)
            for name, ds in (("held-out views", views), ("held-out frames 30-39", frames), ("unseen motion", unseen)):
                if ds is not None:
                    print(json.dumps({"bench": "fit_eval", "model": kind, "split": name,
                                      **evaluate(model, ds, frame_latent=None)}), flush=True)


if __name__ == "__main__":
    main()
