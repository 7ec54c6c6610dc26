"""splat_cpu.rasterization speed and memory, against a one-task-per-pixel warp kernel and the
pure-torch reference.

Scenes (RGB, one camera, identity view, fx = fy = 600·size/512, principal point at the centre):
- body_shell: N Gaussians on an ellipsoid shell with semi-axes 0.35 × 0.9 × 0.2 m, 3 m in
  front of the camera; scales exp(N(0, 0.3) − 4.6) m, random quaternions, opacities
  U(0.1, 0.9), random RGB colours (the issue's reference scene at 100k, 512²);
- random: the same Gaussians uniformly in a 2 × 2 × 1 m box 2.5–3.5 m away.

Each configuration runs in its own process (so peak RSS is its own) and prints one JSON line:
forward and backward wall times (best of --repeat), tile-Gaussian pairs, evaluated lanes
(pixel-Gaussian pairs the tile kernel computes an alpha for), blends (pairs composited), their
rates, blends per pixel, and peak RSS. `--baselines` adds, for the configurations they fit, the
per-pixel warp kernel (forward only, on our own tile lists: what a CUDA-style port does) and the
torch reference (forward + backward).

Run: python benchmarks/raster.py [--quick] [--baselines] [--threads 1 2] [--torch-threads 1]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import torch
import warp as wp

from splat_cpu.raster import reach_rows, row_hits, tile_origin
from splat_cpu.tiles import ellipse_threshold, half_height
from timing import best

CONFIGS = [(n, s) for n in (10_000, 100_000, 1_000_000) for s in (256, 512, 1024)]


def make_scene(kind: str, n: int, size: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    if kind == "body_shell":
        d = torch.randn(n, 3, generator=g)
        means = d / d.norm(dim=1, keepdim=True) * torch.tensor([0.35, 0.9, 0.2])
        means = means + torch.tensor([0.0, 0.0, 3.0])
    else:
        means = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([2.0, 2.0, 1.0])
        means = means + torch.tensor([0.0, 0.0, 3.0])
    scales = torch.exp(torch.randn(n, 3, generator=g) * 0.3 - 4.6)
    quats = torch.randn(n, 4, generator=g)
    opacities = torch.rand(n, generator=g) * 0.8 + 0.1
    colors = torch.rand(n, 3, generator=g)
    f = 600.0 * size / 512
    K = torch.tensor([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])[None]
    return means, quats, scales, opacities, colors, torch.eye(4)[None], K, size, size


# --- counting kernel: the tile kernel's culling, without the compositing ---------------------

@wp.kernel
def count_work(
    tile_offsets: wp.array(dtype=wp.int32), flatten_ids: wp.array(dtype=wp.int32),
    means2d: wp.array(dtype=wp.vec2), conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float), tiles_x: int,
    n_tiles: int, lanes: wp.array(dtype=wp.int64), blends: wp.array(dtype=wp.int64),
):
    t = wp.tid()
    _cam, x0, y0 = tile_origin(t, n_tiles, tiles_x)
    n_lanes = wp.int64(0)
    n_blends = wp.int64(0)
    for k in range(tile_offsets[t], tile_offsets[t + 1]):
        g = flatten_ids[k]
        m = means2d[g]
        q = conics[g]
        thr = ellipse_threshold(opacities[g])
        r0, r1 = reach_rows(m[1], half_height(q, thr), y0)
        for r in range(r0, r1 + 1):
            dy = y0 + float(r) + 0.5 - m[1]
            if row_hits(m[0], q, thr, 1.0 / q[0], dy, x0):  # the tile kernels' own culling
                n_lanes += wp.int64(16)
                for i in range(16):
                    dx = x0 + float(i) + 0.5 - m[0]
                    s = 0.5 * (q[0] * dx * dx + q[2] * dy * dy) + q[1] * dx * dy
                    if opacities[g] * wp.exp(-s) >= 1.0 / 255.0:
                        n_blends += wp.int64(1)
    lanes[t] = n_lanes
    blends[t] = n_blends


# --- scalar baseline: one task per pixel ----------------------------------------------------

@wp.kernel
def per_pixel(
    tile_offsets: wp.array(dtype=wp.int32), flatten_ids: wp.array(dtype=wp.int32),
    means2d: wp.array(dtype=wp.vec2), conics: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float), colors: wp.array(dtype=wp.vec3), width: int,
    height: int, tiles_x: int, out: wp.array2d(dtype=wp.vec3),
):
    y, x = wp.tid()
    t = (y // 16) * tiles_x + x // 16
    px = float(x) + 0.5
    py = float(y) + 0.5
    T = float(1.0)
    c = wp.vec3(0.0)
    for k in range(tile_offsets[t], tile_offsets[t + 1]):
        g = flatten_ids[k]
        d = means2d[g] - wp.vec2(px, py)
        q = conics[g]
        s = 0.5 * (q[0] * d[0] * d[0] + q[2] * d[1] * d[1]) + q[1] * d[0] * d[1]
        a = wp.min(0.99, opacities[g] * wp.exp(-s))
        if s >= 0.0 and a >= 1.0 / 255.0:
            nT = T * (1.0 - a)
            if nT <= 1e-4:
                break
            c += colors[g] * (a * T)
            T = nT
    out[y, x] = c


def run_one(kind, n, size, repeat, baselines, threads, torch_threads):
    import splat_cpu
    from splat_cpu import _warp, reference

    if threads:
        _warp.NUM_THREADS = threads
    if torch_threads:
        torch.set_num_threads(torch_threads)
    scene = make_scene(kind, n, size)
    params = [t.clone().requires_grad_() for t in scene[:5]]
    grad_out = torch.rand(1, size, size, 3)

    def forward():
        return splat_cpu.rasterization(*params, *scene[5:])

    state = {}

    def forward_backward():
        img, alpha, _ = forward()
        t = time.perf_counter()
        (img * grad_out).sum().add_(alpha.sum()).backward()
        state.setdefault("bwd", []).append(time.perf_counter() - t)

    fwd = best(forward, repeat)
    best(forward_backward, repeat)
    bwd = min(state["bwd"])
    img, alpha, meta = forward()

    n_tiles = meta["tile_width"] * meta["tile_height"]
    offsets = torch.cat([meta["isect_offsets"].flatten(),
                         torch.tensor([meta["flatten_ids"].numel()], dtype=torch.int32)])
    lanes = torch.zeros(n_tiles, dtype=torch.int64)
    blends = torch.zeros(n_tiles, dtype=torch.int64)
    arrays = [wp.from_torch(offsets), wp.from_torch(meta["flatten_ids"]),
              wp.from_torch(meta["means2d"][0].detach().contiguous(), dtype=wp.vec2),
              wp.from_torch(meta["conics"][0].detach().contiguous(), dtype=wp.vec3),
              wp.from_torch(scene[3])]
    wp.launch(count_work, n_tiles, inputs=[*arrays, meta["tile_width"], n_tiles],
              outputs=[wp.from_torch(lanes), wp.from_torch(blends)], device="cpu")
    lanes, blends = int(lanes.sum()), int(blends.sum())
    rec = {
        "bench": "raster", "scene": kind, "gaussians": n, "size": size,
        "threads": _warp.NUM_THREADS, "torch_threads": torch.get_num_threads(),
        "forward_ms": round(1e3 * fwd, 2),
        "backward_ms": round(1e3 * bwd, 2), "tile_pairs": int(meta["flatten_ids"].numel()),
        "evaluated_lanes": lanes, "blends": blends,
        "evaluated_per_s_G": round(lanes / fwd / 1e9, 3),
        "blends_per_s_G": round(blends / fwd / 1e9, 3),
        "blends_per_pixel": round(blends / size / size, 2),
    }
    if baselines:
        out = torch.empty(size, size, 3)
        cols = wp.from_torch(scene[4].contiguous(), dtype=wp.vec3)

        def pixel_kernel():
            wp.launch(per_pixel, (size, size),
                      inputs=[*arrays, cols, size, size, meta["tile_width"]],
                      outputs=[wp.from_torch(out, dtype=wp.vec3)], device="cpu")

        rec["per_pixel_kernel_ms"] = round(1e3 * best(pixel_kernel, repeat), 2)
        rec["per_pixel_max_abs_diff"] = float((out - img[0].detach()).abs().max())
        if (n, size) in ((10_000, 256), (100_000, 512)):  # the reference takes minutes elsewhere
            ref_params = [t.clone().requires_grad_() for t in scene[:5]]

            def ref_fb():
                rimg, ralpha, _ = reference.rasterization(*ref_params, *scene[5:])
                (rimg * grad_out).sum().add_(ralpha.sum()).backward()

            rec["reference_fwd_bwd_ms"] = round(1e3 * best(ref_fb, 1 if n >= 100_000 else 2), 1)
            rec["speedup_vs_reference"] = round(rec["reference_fwd_bwd_ms"] / (1e3 * (fwd + bwd)), 1)
    rec["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="only the 10k/256 and 100k/512 scenes")
    ap.add_argument("--baselines", action="store_true", help="add the per-pixel kernel and the torch reference")
    ap.add_argument("--threads", type=int, nargs="*", default=[0], help="thread counts to run (0: default)")
    ap.add_argument("--torch-threads", type=int, default=0,
                    help="torch.set_num_threads for the run (0: torch's default). torch's OpenMP "
                         "threads spin after each parallel op and take cores from splat_cpu's threads")
    ap.add_argument("--repeat", type=int, default=8)
    ap.add_argument("--one", nargs=3, metavar=("SCENE", "N", "SIZE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        kind, n, size = args.one[0], int(args.one[1]), int(args.one[2])
        print(json.dumps(run_one(kind, n, size, args.repeat, args.baselines, args.threads[0],
                                 args.torch_threads)), flush=True)
        return
    configs = [(10_000, 256), (100_000, 512)] if args.quick else CONFIGS
    for kind in ("body_shell", "random"):
        for n, size in configs:
            for threads in args.threads:
                cmd = [sys.executable, __file__, "--one", kind, str(n), str(size),
                       "--repeat", str(args.repeat if n < 1_000_000 else max(2, args.repeat // 2)),
                       "--threads", str(threads), "--torch-threads", str(args.torch_threads)]
                if args.baselines:
                    cmd.append("--baselines")
                subprocess.run(cmd, check=True)


if __name__ == "__main__":
    main()
