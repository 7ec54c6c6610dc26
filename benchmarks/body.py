"""Body model speed: default-body load time, asset size, forward and backward of a batch.

Prints JSON lines:
- body_load: seconds to load BodyModel.default() (best of 5; the first load in a process
  included separately), asset size in MB;
- body_forward: posed frames per second of BodyModel.forward on the default body at B = 64
  (random poses and translations, best of 10), and the backward of the same batch
  (d sum(vertices²) / d poses) as a multiple of the forward time.

Run: python benchmarks/body.py
"""

from __future__ import annotations

import json
import time

import torch

from timing import best


def main():
    t = time.perf_counter()
    from avatar.body.model import ASSET, BodyModel

    body = BodyModel.default()
    first = time.perf_counter() - t
    load = best(BodyModel.default, 5)
    print(json.dumps({"bench": "body_load", "first_load_s_incl_imports": round(first, 3),
                      "load_s": round(load, 4), "asset_mb": round(ASSET.stat().st_size / 1e6, 2)}))

    B = 64
    g = torch.Generator().manual_seed(0)
    poses = torch.randn(B, 24, 3, generator=g) * 0.4
    trans = torch.randn(B, 3, generator=g)
    body.forward(poses, trans)
    with torch.no_grad():
        fwd = best(lambda: body.forward(poses, trans), 10)
    p = poses.clone().requires_grad_()

    def fwd_bwd():
        body.forward(p, trans).vertices.square().sum().backward()

    fwd_bwd()
    both = best(fwd_bwd, 10)
    fwd_grad = best(lambda: body.forward(p, trans), 10)
    print(json.dumps({
        "bench": "body_forward", "vertices": body.num_vertices, "batch": B,
        "threads": torch.get_num_threads(), "forward_ms": round(1e3 * fwd, 2),
        "frames_per_s": round(B / fwd), "backward_ms": round(1e3 * (both - fwd_grad), 2),
        "backward_over_forward": round((both - fwd_grad) / fwd_grad, 2),
    }))


if __name__ == "__main__":
    main()
