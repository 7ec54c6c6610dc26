"""Generalisation to unseen motions: what each part of the models does on benchmarks/fit.py's
held-out frames and unseen-motion splits.

Needs the data and avatars `python benchmarks/fit.py --data DIR` leaves in DIR. Prints JSON
lines, one per variant and split:
- evaluated on DIR/3dgs-avatar.pt as it is: the per-frame latent at test time (the last
  training frame's, their mean, none, or the latent of the training frame whose pose is
  nearest the test frame's: a test-time step that needs no ground truth) and the non-rigid
  (pose-dependent) deformer on or off;
- with `--train`, avatars fitted again with one change each (`--iters`, default 1200), the
  defaults first as the baseline at the same iteration count: lean with no isometry losses
  (AIAP weights 0), the AIAP weights at 4× and at ¼, frozen skinning (the body's weights,
  not learnt); 3dgs-avatar with (its default) and without pose-code dropout (the non-rigid
  deformer's pose code replaced by the rest pose's in half the training steps);
- with `--train --variant pseudo-gt`: the seed project's pseudo-ground-truth retraining. The
  lean default (DIR/lean-default.pt, fitted first if missing) renders `PSEUDO_FRAMES` new
  poses (its training poses with random limb rotations of up to 0.6 rad) at the training
  cameras; fitting then continues for `--iters // 2` iterations on the training frames plus
  those renders, against the same continuation on the training frames alone.

Run: python benchmarks/ablations.py --data DIR [--train [--variant NAME ...]]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


VARIANTS = {  # fit() keyword arguments of each retrained variant
    "default": {},
    "no-aiap": {"loss_weights": {"isopos": 0.0, "isocov": 0.0}},
    "aiap-x4": {"loss_weights": {"isopos": 4.0, "isocov": 400.0}},
    "aiap-x0.25": {"loss_weights": {"isopos": 0.25, "isocov": 25.0}},
    "frozen-skinning": {"lr": 0.0},
    "3dgs-default": {"model": "3dgs-avatar"},  # with pose-code dropout (0.5), its default
    "3dgs-no-pose-dropout": {"model": "3dgs-avatar", "model_options": {"pose_dropout": 0.0}},
    "pseudo-gt": None,  # see pseudo_gt()
}
PSEUDO_FRAMES = 30
LIMBS = [1, 2, 3, 4, 5, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19]  # hips, knees, spine, neck, shoulders, elbows, head


def nearest_latents(model, dataset):
    """Per frame of `dataset`, the training frame (its latent's index) whose body pose is
    nearest: the pose codes' (R − I of the 23 body joints) Euclidean distance."""
    import torch

    from bridge.rotations import axis_angle_to_matrix

    def codes(poses):
        R = axis_angle_to_matrix(torch.as_tensor(np.asarray(poses), dtype=torch.float32))[:, 1:]
        return (R - torch.eye(3)).flatten(1)

    trained = codes(model.training_poses)
    return torch.cdist(codes(dataset.poses), trained).argmin(1).tolist()


def evaluate_per_frame_latent(model, dataset, latents):
    """`avatar.fit.evaluate.evaluate`'s masked figures with frame f rendered with latent latents[f]."""
    import torch

    from avatar.fit.evaluate import view_metrics
    from avatar.fit.train import render

    rows = []
    with torch.no_grad():
        for c in range(len(dataset.cameras)):
            for f in range(len(dataset.frames)):
                img = render(model, dataset, c, f, frame_latent=latents[f])[0].clamp(0, 1)
                target, mask = dataset.load(c, f)
                rows.append(view_metrics(img, torch.from_numpy(target), torch.from_numpy(mask)))
    return {k: round(float(np.mean([r[k] for r in rows])), 4 if k.startswith("ssim") else 3) for k in rows[0]}


def pseudo_gt(args, train, body, report):
    """The seed's pseudo-ground-truth retraining against the same continuation without it."""
    import shutil

    import cv2
    import torch

    from avatar.capture.data import MultiViewDataset
    from avatar.fit.train import fit, load_avatar, render

    data = Path(args.data)
    base = data / "lean-default.pt"
    if not base.exists() or torch.load(base, weights_only=True)["iteration"] != args.iters:
        fit(train, body, base, iterations=args.iters, progress=False)
    model = load_avatar(base)
    rng = np.random.default_rng(7)
    src = rng.integers(len(train.frames), size=PSEUDO_FRAMES)
    poses = train.poses[src].copy()
    axis = rng.normal(size=(PSEUDO_FRAMES, len(LIMBS), 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    poses[:, LIMBS] += axis * rng.uniform(0, 0.6, size=(PSEUDO_FRAMES, len(LIMBS), 1))
    n0 = len(train.frames)
    images = dict(train.images)
    both = MultiViewDataset(train.root, train.layout, train.cameras, list(train.frames) + list(range(1000, 1000 + PSEUDO_FRAMES)),
                            np.concatenate([train.poses, poses]), np.concatenate([train.trans, train.trans[src]]),
                            np.concatenate([train.betas, train.betas[src]]), images, train.scale, train.background)
    folder = data / "pseudo-gt"
    folder.mkdir(exist_ok=True)
    with torch.no_grad():
        for f in range(n0, n0 + PSEUDO_FRAMES):
            for c in range(len(train.cameras)):
                img, alpha, _ = render(model, both, c, f, frame_latent=None)
                stem = folder / f"{c}_{f}"
                cv2.imwrite(f"{stem}.png", cv2.cvtColor((img.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8),
                                                        cv2.COLOR_RGB2BGR))
                cv2.imwrite(f"{stem}_mask.png", ((alpha.numpy() > 0.5) * 255).astype(np.uint8))
                images[(c, f)] = (Path(f"{stem}.png"), Path(f"{stem}_mask.png"))
    total = args.iters + args.iters // 2
    for name, ds in (("lean, continued on the training frames", train),
                     ("lean, continued on the training frames + pseudo ground truth", both)):
        out = data / ("lean-continued.pt" if ds is train else "lean-pseudo-gt.pt")
        shutil.copyfile(base, out)
        report(name, fit(ds, body, out, iterations=total, resume=True, progress=False))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--train", action="store_true")
    ap.add_argument("--iters", type=int, default=1200)
    ap.add_argument("--variant", choices=list(VARIANTS), nargs="*", default=list(VARIANTS))
    args = ap.parse_args()
    from avatar.body.model import BodyModel
    from avatar.fit.evaluate import evaluate
    from avatar.fit.train import fit, load_avatar
    from fit import synthetic_split

    body = BodyModel.default()
    train, _, frames, unseen = synthetic_split(args.data, body)
    splits = {"held-out frames 30-39": frames, "unseen motion": unseen}

    def report(name, model, **kw):
        for split, ds in splits.items():
            if ds is not None:
                r = evaluate(model, ds, **kw)
                print(json.dumps({"bench": "ablation", "variant": name, "split": split,
                                  **{k: r[k] for k in ("psnr_masked", "ssim_masked", "psnr_crop")}}), flush=True)

    if not args.train:
        avatar = Path(args.data) / "3dgs-avatar.pt"
        model = load_avatar(avatar)
        for latent, name in ((None, "last"), ("mean", "mean"), ("zero", "none")):
            report(f"3dgs-avatar, latent {name}", model, frame_latent=latent)
        report("3dgs-avatar, latent last, no non-rigid deformer", model, frame_latent=None, non_rigid=False)
        for split, ds in splits.items():
            if ds is not None:
                r = evaluate_per_frame_latent(model, ds, nearest_latents(model, ds))
                print(json.dumps({"bench": "ablation", "variant": "3dgs-avatar, latent of the nearest training pose",
                                  "split": split, **{k: r[k] for k in ("psnr_masked", "ssim_masked", "psnr_crop")}}),
                      flush=True)
        return
    for variant in args.variant:
        if variant == "pseudo-gt":
            pseudo_gt(args, train, body, report)
            continue
        kw = VARIANTS[variant]
        name = variant if variant.startswith("3dgs") else f"lean-{variant}"
        model = fit(train, body, Path(args.data) / f"{name}.pt", iterations=args.iters, progress=False, **kw)
        report(name, model)


if __name__ == "__main__":
    main()
