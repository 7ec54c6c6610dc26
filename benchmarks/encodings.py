"""The non-rigid deformer's position encoding: frequency (default) against a torch hash grid.

Prints JSON lines: the encoding's forward + backward time on 20,000 points; and, per
encoding, a short fit of the 3dgs-avatar model (`--iters`, default 600; the non-rigid deformer is on
for its last two thirds) on the data of benchmarks/fit.py with held-out view and frame PSNR.

Run: python benchmarks/encodings.py
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from fit import synthetic_split
from timing import best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=600)
    args = ap.parse_args()
    from avatar.body.model import BodyModel
    from avatar.fit.evaluate import evaluate
    from avatar.fit.train import fit
    from avatar.model.avatar import HashGridEncoding, frequency_encoding

    x = (torch.rand(20_000, 3) * 2 - 1).requires_grad_()
    grid = HashGridEncoding()
    for name, enc in (("frequency", frequency_encoding), ("hashgrid", grid)):
        ms = 1e3 * best(lambda: enc(x).square().sum().backward(), 5)
        print(json.dumps({"bench": "encoding", "encoding": name, "points": 20_000,
                          "fwd_bwd_ms": round(ms, 1)}), flush=True)

    body = BodyModel.default()
    with tempfile.TemporaryDirectory() as tmp:
        train, views, frames, _ = synthetic_split(tmp, body)
        for name in ("frequency", "hashgrid"):
            t = time.perf_counter()
            model = fit(train, body, Path(tmp) / f"{name}.pt", iterations=args.iters, progress=False,
                        encoding=name, model="3dgs-avatar")
            wall = time.perf_counter() - t
            print(json.dumps({"bench": "encoding_fit", "encoding": name, "iterations": args.iters,
                              "wall_s": round(wall, 1),
                              "views": evaluate(model, views), "frames": evaluate(model, frames)}), flush=True)


if __name__ == "__main__":
    main()
