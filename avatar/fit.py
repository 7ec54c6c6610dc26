"""Fitting a Gaussian avatar to multi-view frames, on the CPU.

One random (camera, frame) image per iteration: pose the avatar with the frame's SMPL
parameters, rasterize it with splat_cpu at the camera, and step Adam on
    L = rgb·L1 + mask·|alpha − mask| + skinning·MSE(w, body weights) + isopos·AIAP(xyz)
        + isocov·AIAP(cov)
with 3DGS-Avatar's weights (rgb 1, mask 0.1, isopos 1, isocov 100; skinning 10, then 0.1
after the first tenth of the budget, where 3DGS-Avatar switches after 1k iterations), plus
an optional dssim·(1 − SSIM) (weight 0 by default). The non-rigid deformer is switched on
after the first third. Neighbours for the isometry losses are recomputed from the canonical
centres every KNN_EVERY iterations (scipy cKDTree: about 10 ms for 15-20k points, 0.1 ms per
iteration amortised).
Checkpoints are written atomically every `checkpoint_every` iterations and at the end;
`resume` continues from one.

Densification and pruning follow 3DGS (`model.densify`); their statistics restart on resume.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch

from bridge.outputs import atomic_output, check_file_target

from .body import BodyModel
from .data import MultiViewDataset
from .losses import as_isometric_as_possible, cov6, knn, mask_l1, psnr, rgb_l1, skinning_mse, ssim
from .model.avatar import GaussianAvatarModel
from .model.densify import DensityControl
from .model.skinning import surface_samples
from .surface import face_areas

KNN_EVERY = 100
WEIGHTS = {"rgb": 1.0, "mask": 0.1, "isopos": 1.0, "isocov": 100.0}


def render(model: GaussianAvatarModel, dataset: MultiViewDataset, cam: int, frame: int,
           non_rigid: bool = True, frame_latent: int | None = -1, with_meta: bool = False):
    """(image (H, W, 3), alpha (H, W), posed dict[, rasterizer meta]) of the avatar at a
    dataset camera and frame."""
    import splat_cpu

    c = dataset.cameras[cam]
    V = torch.from_numpy(c.viewmat).float()
    centre = -(V[:3, :3].T @ V[:3, 3])
    latent = frame if frame_latent == -1 else frame_latent
    posed = model.pose(torch.from_numpy(dataset.poses[frame]).float(),
                       torch.from_numpy(dataset.trans[frame]).float(), centre, latent, non_rigid)
    bg = torch.tensor([dataset.background], dtype=torch.float32)
    img, alpha, meta = splat_cpu.rasterization(
        posed["means"], None, None, posed["opacities"], posed["colors"], V[None],
        torch.from_numpy(c.K).float()[None], c.size[0], c.size[1], backgrounds=bg,
        covars=posed["covars"])
    if with_meta:
        return img[0], alpha[0, ..., 0], posed, meta
    return img[0], alpha[0, ..., 0], posed


def fit(dataset: MultiViewDataset, body: BodyModel, out, *, iterations: int = 2000,
        num_gaussians: int = 20_000, lr: float = 1e-3, seed: int = 0, resume: bool = False,
        checkpoint_every: int = 500, progress: bool = True, log=None,
        body_source: str = "default", densify: bool = True,
        timings: dict | None = None, encoding: str = "frequency",
        dssim: float = 0.0) -> GaussianAvatarModel:
    """Fit and save to `out` (a .pt file holding the model state, its configuration, the body
    it was fitted on (`body_source`: "default" or an SMPL file's path), the training poses and
    the training curve). Returns the model. `timings`, if given, accumulates seconds spent on
    data, networks (posing, colour, losses: forward and backward), rasterizing (forward and
    backward), the optimiser step, neighbours and densification."""
    from tqdm import tqdm

    out = check_file_target(out, dataset.input_files())  # before training, not after
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    betas = dataset.betas[0] if body.num_betas and dataset.betas.shape[1] else None
    state = None
    if resume and out.exists():
        state = torch.load(out, weights_only=True)
    n_now = num_gaussians if state is None else state["model"]["xyz"].shape[0]
    model = GaussianAvatarModel(body, n_now, len(dataset.frames), seed,
                                betas=None if betas is None else betas[: body.num_betas], encoding=encoding)
    if state is not None:
        model.load_state_dict(state["model"])
    groups = [
        {"params": [model.xyz], "lr": 1.6e-4},
        {"params": [model.log_scales], "lr": 5e-3},
        {"params": [model.quats], "lr": 1e-3},
        {"params": [model.opacity_logits], "lr": 5e-2},
        {"params": [model.features], "lr": 2.5e-3},
        {"params": list(model.skinning.parameters()) + list(model.non_rigid.parameters())
         + list(model.color.parameters()) + list(model.latents.parameters())
         + (list(model.hashgrid.parameters()) if model.hashgrid is not None else []), "lr": lr},
    ]
    opt = torch.optim.Adam(groups, eps=1e-15)
    start, curve = 0, []
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        start, curve = state["iteration"], state["curve"]
        rng = np.random.default_rng(seed + start)
    density = DensityControl(model, iterations, max_gaussians=3 * num_gaussians) if densify else None
    v = model.body.shape(None if model.betas is None else model.betas[None])[0][0].double().numpy()
    faces, body_weights = model.body.faces.numpy(), model.body.weights.numpy()
    areas = face_areas(v, faces)  # the skinning loss samples this surface every iteration
    warmup = iterations // 3
    skin_switch = max(iterations // 10, 1)
    neighbours = knn(model.xyz, 5)
    pairs = [(c, f) for c in range(len(dataset.cameras)) for f in range(len(dataset.frames))]
    cache = {}

    def config():
        return {"num_gaussians": num_gaussians, "num_frames": len(dataset.frames), "seed": seed,
                "betas": None if model.betas is None else model.betas.tolist(), "body": body_source,
                "poses": dataset.poses.tolist(), "trans": dataset.trans.tolist(), "iterations": iterations,
                "encoding": encoding}

    bar = tqdm(range(start, iterations), initial=start, total=iterations, desc="fit", unit="it",
               disable=not progress)
    t0 = time.perf_counter()
    clock = {} if timings is None else timings

    def tick(key, t_prev):
        now = time.perf_counter()
        clock[key] = clock.get(key, 0.0) + now - t_prev
        return now

    for it in bar:
        t = time.perf_counter()
        cam, frame = pairs[rng.integers(len(pairs))]
        if (cam, frame) not in cache:
            image, mask = dataset.load(cam, frame)
            cache[(cam, frame)] = (torch.from_numpy(image), torch.from_numpy(mask))
        target, mask = cache[(cam, frame)]
        t = tick("data", t)
        if it % KNN_EVERY == 0 and it > start:
            neighbours = knn(model.xyz, 5)
        t = tick("neighbours", t)
        img, alpha, posed, meta = render(model, dataset, cam, frame, non_rigid=it >= warmup, with_meta=True)
        meta["means2d"].retain_grad()
        pts, w_target = surface_samples(v, faces, body_weights, 1024, rng, areas)
        losses = {
            "rgb": rgb_l1(img, target),
            "mask": mask_l1(alpha, mask),
            "skinning": skinning_mse(model.skinning(pts), w_target),
            "isopos": as_isometric_as_possible(posed["xyz_canonical"], posed["xyz_deformed"], neighbours),
            "isocov": as_isometric_as_possible(cov6(posed["cov_canonical"]), cov6(posed["cov_deformed"]),
                                               neighbours),
        }
        if dssim > 0:
            losses["dssim"] = 1.0 - ssim(img, target)
        weights = dict(WEIGHTS, skinning=10.0 if it < skin_switch else 0.1, dssim=dssim)
        loss = sum(weights[k] * v_ for k, v_ in losses.items())
        t = tick("forward", t)
        opt.zero_grad()
        loss.backward()
        t = tick("backward", t)
        if density is not None:
            density.observe(meta["means2d"], meta["radii"], dataset.cameras[cam].size[0])
        opt.step()
        with torch.no_grad():
            model.quats.data /= model.quats.data.norm(dim=-1, keepdim=True)
        t = tick("step", t)
        if density is not None and density.step(it, opt):
            neighbours = knn(model.xyz, 5)
        t = tick("densify", t)
        p = psnr(img.detach(), target)
        curve.append((it, loss.item(), p))
        bar.set_postfix(loss=f"{loss.item():.4f}", psnr=f"{p:.1f}")
        if log is not None:
            log(it, {k: x.item() for k, x in losses.items()}, p)
        if (it + 1) % checkpoint_every == 0 or it + 1 == iterations:
            with atomic_output(out) as tmp:  # an interrupted save leaves the last checkpoint intact
                torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "iteration": it + 1,
                            "curve": curve, "config": config(), "seconds": time.perf_counter() - t0}, tmp)
    model.curve = curve
    return model


class FittedAvatar:
    """A fitted model as the renderer takes it: unseen poses use the last frame latent."""

    def __init__(self, model: GaussianAvatarModel):
        self.model = model
        self.body = model.body

    def frame(self, poses, trans, cam_centre):
        with torch.no_grad():
            p = self.model.pose(poses, trans, cam_centre, None, non_rigid=True)
        return p["means"], p["covars"], p["colors"], p["opacities"]


def load_avatar(path, body: BodyModel | None = None) -> GaussianAvatarModel:
    """A fitted avatar saved by `fit` (on the default body unless `body` is given)."""
    from bridge.motion import MotionFormatError

    path = Path(path)
    if not path.exists():
        raise MotionFormatError(f"{path}: no such avatar file")
    try:
        state = torch.load(path, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure means: not one of our avatar files
        raise MotionFormatError(f"{path}: not an avatar written by 'motion2avatar fit' ({e})") from None
    if not isinstance(state, dict) or "config" not in state or "model" not in state:
        raise MotionFormatError(f"{path}: not an avatar written by 'motion2avatar fit'")
    cfg = state["config"]
    if body is None:
        body = BodyModel.default() if cfg.get("body", "default") == "default" else BodyModel.from_smpl(cfg["body"])
    model = GaussianAvatarModel(body, state["model"]["xyz"].shape[0], cfg["num_frames"], cfg["seed"],
                                betas=cfg["betas"], encoding=cfg.get("encoding", "frequency"))
    model.load_state_dict(state["model"])
    model.training_poses = np.asarray(cfg.get("poses", np.zeros((1, 24, 3))))
    model.training_trans = np.asarray(cfg.get("trans", np.zeros((1, 3))))
    model.curve = state.get("curve", [])
    return model


def save_curve_png(curve, path) -> None:
    """Loss (log scale) and PSNR over the iterations, drawn with OpenCV."""
    import cv2

    if not curve:
        return
    it, loss, p = (np.array(c, dtype=np.float64) for c in zip(*curve))
    W, H, m = 640, 360, 40
    img = np.full((H, W, 3), 255, np.uint8)
    for values, colour, label in ((np.log10(np.maximum(loss, 1e-8)), (200, 60, 40), "log10 loss"),
                                  (p, (40, 120, 200), "PSNR dB")):
        lo, hi = values.min(), values.max() + 1e-9
        xs = m + (it - it.min()) / max(it.max() - it.min(), 1) * (W - 2 * m)
        ys = H - m - (values - lo) / (hi - lo) * (H - 2 * m)
        cv2.polylines(img, [np.stack([xs, ys], 1).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
        cv2.putText(img, f"{label}: {values[-1]:.2f} (range {lo:.2f}..{hi:.2f})",
                    (m, 20 if colour[0] == 200 else 38), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def export_ply(model: GaussianAvatarModel, path, frame: int | None = None) -> None:
    """The standard 3DGS .ply (x, y, z, nx, ny, nz, f_dc_0..2, opacity logit, log scales,
    rot w,x,y,z) that splat viewers open: canonical, or posed as training frame `frame`.
    Colours are evaluated for a view from the front (+Z) and stored as degree-0 SH."""
    from splat_cpu.sh import C0

    from bridge.rotations import matrix_to_quat

    with torch.no_grad():
        if frame is None:
            poses, trans = torch.zeros(24, 3), torch.zeros(3)
        else:
            poses = torch.from_numpy(model.training_poses[frame]).float()
            trans = torch.from_numpy(model.training_trans[frame]).float()
        p = model.pose(poses, trans, torch.tensor([0.0, 0.0, 10.0]), None, non_rigid=True)
        cov = p["covars"].double()
        evals, evecs = torch.linalg.eigh(cov)
        evecs = evecs * torch.sign(torch.linalg.det(evecs))[:, None, None]  # proper rotations
        quats = matrix_to_quat(evecs).float().numpy()
        log_s = (0.5 * torch.log(evals.clamp(min=1e-18))).float().numpy()
        xyz = p["means"].numpy()
        dc = ((p["colors"] - 0.5) / C0).numpy()
        op = p["opacities"].clamp(1e-6, 1 - 1e-6)
        logit = torch.log(op / (1 - op)).numpy()
    names = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
             + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])
    data = np.zeros(len(xyz), dtype=[(n, "<f4") for n in names])
    for k, col in zip(("x", "y", "z"), xyz.T):
        data[k] = col
    for i in range(3):
        data[f"f_dc_{i}"] = dc[:, i]
        data[f"scale_{i}"] = log_s[:, i]
    for i in range(4):
        data[f"rot_{i}"] = quats[:, i]
    data["opacity"] = logit
    header = "ply\nformat binary_little_endian 1.0\nelement vertex %d\n" % len(xyz)
    header += "".join(f"property float {n}\n" for n in names) + "end_header\n"

    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())


def mean_psnr(model, dataset, cams, frames, frame_latent: int | None = -1) -> float:
    """Mean PSNR over dataset cameras × frames (indices into the dataset's lists)."""
    with torch.no_grad():
        values = []
        for c in cams:
            for f in frames:
                img, _, _ = render(model, dataset, c, f, frame_latent=frame_latent)
                target, _ = dataset.load(c, f)
                values.append(psnr(img, torch.from_numpy(target)))
    return float(np.mean(values)) if values else math.nan
