"""Generalisation to unseen motions: what each part of the models does on benchmarks/fit.py's
held-out frames and unseen-motion splits.

Needs the data and avatars `python benchmarks/fit.py --data DIR` leaves in DIR. Prints JSON
lines, one per variant:
- evaluated on DIR/3dgs-avatar.pt as it is: the per-frame latent at test time (the last
  training frame's, their mean, none) and the non-rigid (pose-dependent) deformer on or off;
- with `--train`, lean avatars fitted again with one change each (`--iters`, default 1200):
  none (the defaults, as the baseline at the same iteration count), no isometry losses (AIAP
  weights 0), the AIAP weights at 4× and at ¼, frozen skinning (the body's weights, not
  learnt).

Run: python benchmarks/ablations.py --data DIR [--train]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


VARIANTS = {  # fit() keyword arguments of each retrained variant
    "default": {},
    "no-aiap": {"loss_weights": {"isopos": 0.0, "isocov": 0.0}},
    "aiap-x4": {"loss_weights": {"isopos": 4.0, "isocov": 400.0}},
    "aiap-x0.25": {"loss_weights": {"isopos": 0.25, "isocov": 25.0}},
    "frozen-skinning": {"lr": 0.0},
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--train", action="store_true")
    ap.add_argument("--iters", type=int, default=1200)
    ap.add_argument("--variant", choices=list(VARIANTS), nargs="*", default=list(VARIANTS))
    args = ap.parse_args()
    from avatar.body import BodyModel
    from avatar.evaluate import evaluate
    from avatar.fit import fit, load_avatar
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
        return
    for variant in args.variant:
        kw = VARIANTS[variant]
        model = fit(train, body, Path(args.data) / f"lean-{variant}.pt", iterations=args.iters, progress=False,
                    **kw)
        report(f"lean, {variant}", model)


if __name__ == "__main__":
    main()
