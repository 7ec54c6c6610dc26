"""Fitting a Gaussian avatar to multi-view frames, on the CPU.

Each iteration takes one training frame and up to `VIEWS_PER_ITERATION` of its cameras: the
avatar is posed once (the posing depends on the frame, not the camera) and rasterized at every
view in one call, each view drawing only the subject's box (the mask's bounding box plus a
margin, at the image's own resolution) through a shifted principal point. Adam steps on

    L = rgb·L1 + dssim·(1 − SSIM) + mask·|alpha − mask| + isopos·AIAP(xyz) + isocov·AIAP(cov)
        [+ skinning·MSE(w, body weights) for the 3DGS-Avatar-style model]

over those crops, with 3DGS-Avatar's weights (rgb 1, mask 0.1, isopos 1, isocov 100; skinning
10, then 0.1 after the first tenth of the budget) and 3DGS's D-SSIM weight 0.2 (on one of the
iteration's views, at random: its image-sized autograd on every view cost as much as the rest
of the iteration; in kernels, `avatar.fit.fast_ssim`). The per-pixel terms, with the background
laid behind the rendering, run in one kernel each way (`avatar.fit.image_losses`). The centres'
learning rate decays exponentially to a hundredth, as in 3DGS. The 3DGS-Avatar-style model's
non-rigid deformer is switched on after the first third. Neighbours for the isometry losses
are recomputed from the canonical centres every KNN_EVERY iterations; each iteration counts
every AIAP_EVERY-th Gaussian's pairs, in turn.

Models (`model=`): "lean" (the default; `model.lean`: per-Gaussian SH colour and skinning, no
networks, colours initialised from the first training frames) and "3dgs-avatar"
(`model.avatar`: skinning, non-rigid and colour networks).

Checkpoints are written atomically every `checkpoint_every` iterations, at the end, and on
Ctrl-C, SIGTERM or SIGHUP (held until the iteration under way completes, so the checkpoint is
consistent); `resume` continues from one. Densification and pruning follow 3DGS (`model.densify`); their
statistics restart on resume.
"""

from __future__ import annotations

import contextlib
import math
import signal
import time
from pathlib import Path

import numpy as np
import torch

from bridge.errors import Interrupted, UserError
from bridge.outputs import atomic_output, check_file_target

from avatar.body.model import BodyModel
from avatar.capture.data import MultiViewDataset
from avatar.fit.fast_ssim import fast_ssim
from avatar.fit.image_losses import image_losses
from avatar.fit.losses import as_isometric_as_possible, knn, psnr, skinning_mse
from avatar.model.avatar import GaussianAvatarModel
from avatar.fit.densify import DensityControl
from avatar.model.lean import LeanAvatarModel
from avatar.model.skinning import surface_samples
from avatar.body.surface import face_areas

MODELS = {LeanAvatarModel.KIND: LeanAvatarModel, GaussianAvatarModel.KIND: GaussianAvatarModel}
KNN_EVERY = 100
# 2 of 4 views an iteration: the hard protocol -0.06 dB in 0.60x the time of 4; 1 view lost 0.27
# dB (benchmarks/RESULTS.md, 2026-12-25)
VIEWS_PER_ITERATION = 2
# pose_prior: 0.01 held the blurred pose corrections back (the real copy +0.34 dB, refined
# joints 1.84 -> 1.67 deg, root 1.11 -> 0.63 cm at 0.001; the hard protocol even; 0.0001 gave
# about the same again: benchmarks/RESULTS.md, 2026-12-20)
WEIGHTS = {"rgb": 1.0, "mask": 0.1, "isopos": 1.0, "isocov": 100.0, "pose_prior": 0.001}
# the isometry losses count every AIAP_EVERY-th point's pairs an iteration, in turn (2: the hard
# protocol even). D-SSIM every other iteration at twice its weight lost 0.3 dB there (it grew
# 900 more Gaussians): benchmarks/RESULTS.md, 2026-12-25
AIAP_EVERY = 2
CROP_MARGIN = 0.08  # of the subject box's larger side, on each side


def subject_box(mask: np.ndarray, margin: float = CROP_MARGIN) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), end exclusive: the mask's bounding box grown by `margin` of its larger
    side plus 4 pixels, inside the image. An empty mask gives the whole image."""
    ys, xs = np.nonzero(mask)
    H, W = mask.shape
    if not len(xs):
        return 0, 0, W, H
    pad = int(margin * max(xs.max() - xs.min(), ys.max() - ys.min())) + 4
    return (max(int(xs.min()) - pad, 0), max(int(ys.min()) - pad, 0),
            min(int(xs.max()) + 1 + pad, W), min(int(ys.max()) + 1 + pad, H))


def camera_centre(viewmat: torch.Tensor) -> torch.Tensor:
    return -(viewmat[..., :3, :3].transpose(-1, -2) @ viewmat[..., :3, 3:])[..., 0]


def rasterize(model, posed: dict, viewmats: torch.Tensor, Ks: torch.Tensor, width: int, height: int,
              background, render_mode: str = "RGB"):
    """Posed Gaussians at C cameras (viewmats (C, 4, 4), Ks (C, 3, 3)) in one rasterizer call:
    (images (C, H, W, 3 or 4), alpha (C, H, W), meta)."""
    import splat_cpu

    colors = model.colors(posed, camera_centre(viewmats))
    bg = None if background is None else torch.tensor(background, dtype=torch.float32).expand(len(viewmats), 3)
    img, alpha, meta = splat_cpu.rasterization(posed["means"], None, None, posed["opacities"], colors, viewmats,
                                               Ks, width, height, backgrounds=bg, covars=posed["covars"],
                                               render_mode=render_mode)
    return img, alpha[..., 0], meta


def _pose(model, dataset: MultiViewDataset, frame: int, frame_latent, non_rigid: bool = True):
    latent = frame if frame_latent == -1 else frame_latent
    return model.pose(torch.from_numpy(dataset.poses[frame]).float(),
                      torch.from_numpy(dataset.trans[frame]).float(), latent, non_rigid)


def render(model, dataset: MultiViewDataset, cam: int, frame: int, non_rigid: bool = True,
           frame_latent: int | None = -1, with_meta: bool = False):
    """(image (H, W, 3), alpha (H, W), posed dict[, rasterizer meta]) of the avatar at a dataset
    camera and frame, over the whole image. frame_latent: -1 the frame's own, None the last."""
    c = dataset.cameras[cam]
    posed = _pose(model, dataset, frame, frame_latent, non_rigid)
    img, alpha, meta = rasterize(model, posed, torch.from_numpy(c.viewmat).float()[None],
                                 torch.from_numpy(c.K).float()[None], c.size[0], c.size[1], dataset.background)
    if with_meta:
        return img[0], alpha[0], posed, meta
    return img[0], alpha[0], posed


class TrainingViews:
    """The training images, loaded once, with each view's subject box and, with `robust_masks`,
    masks whose boundary the image decides (`avatar.fit.refine.background_plate`,
    `resegment`) and how far to trust them (`refine.mask_weights`); `batch` cuts one frame's
    views to a common box size and shifts each camera's principal point to its box."""

    def __init__(self, dataset: MultiViewDataset, robust_masks: bool = False):
        self.dataset = dataset
        self.robust = robust_masks
        self.cache = {}
        self.weights = {}

    def get(self, cam: int, frame: int):
        """(image (H, W, 3) with the background replaced, mask (H, W) bool, subject box) of a
        view, torch."""
        if (cam, frame) not in self.cache:
            if self.robust:
                self._load_camera(cam)
            else:
                self._keep(cam, frame, *self.dataset.load(cam, frame))
        return self.cache[(cam, frame)]

    def _keep(self, cam, frame, image, mask):
        self.cache[(cam, frame)] = (torch.from_numpy(image), torch.from_numpy(mask), subject_box(mask))

    def _load_camera(self, cam: int) -> None:
        """Every frame of camera `cam`, its masks resegmented against its plate."""
        from avatar.fit.refine import background_plate, mask_weights, resegment

        frames = range(len(self.dataset.frames))
        images = masks = None
        for f in frames:  # into one array each: a camera's frames are held once
            image, mask = self.dataset.load(cam, f, raw=True)
            if images is None:
                images = np.empty((len(frames), *image.shape), np.float32)
                masks = np.empty((len(frames), *mask.shape), bool)
            images[f], masks[f] = image, mask
        plate, known = background_plate(images, masks)
        for f, image, mask in zip(frames, images, masks):
            mask = resegment(image, mask, plate, known)
            image[~mask] = self.dataset.background
            self._keep(cam, f, image, mask)
            self.weights[(cam, f)] = torch.from_numpy(mask_weights(mask))

    def batch(self, cams, frame: int):
        """(targets (C, H, W, 3), masks (C, H, W), viewmats (C, 4, 4), Ks (C, 3, 3), W, H,
        mask weights (C, H, W) or None)."""
        views = [self.get(c, frame) for c in cams]
        W = max(b[2] - b[0] for _, _, b in views)
        H = max(b[3] - b[1] for _, _, b in views)
        targets, masks, Vs, Ks, weights = [], [], [], [], []
        for c, (image, mask, (x0, y0, x1, y1)) in zip(cams, views):
            h, w = mask.shape
            x0 = min(max(x0 - (W - (x1 - x0)) // 2, 0), w - W)  # grow to the common size, inside the image
            y0 = min(max(y0 - (H - (y1 - y0)) // 2, 0), h - H)
            targets.append(image[y0:y0 + H, x0:x0 + W])
            masks.append(mask[y0:y0 + H, x0:x0 + W])
            if self.robust:
                weights.append(self.weights[(c, frame)][y0:y0 + H, x0:x0 + W])
            cam = self.dataset.cameras[c]
            K = cam.K.copy()
            K[0, 2] -= x0
            K[1, 2] -= y0
            Vs.append(torch.from_numpy(cam.viewmat).float())
            Ks.append(torch.from_numpy(K).float())
        return (torch.stack(targets), torch.stack(masks), torch.stack(Vs), torch.stack(Ks), W, H,
                torch.stack(weights) if weights else None)


def initial_colors(model, dataset: MultiViewDataset, views: TrainingViews, frames: int = 4) -> torch.Tensor:
    """(N, 3) start colours: each Gaussian's pixel in the training views where it is the visible
    surface (its depth within 3 cm of an opaque render's depth, inside the mask), averaged over
    views and a few frames spread over the training set; the mean subject colour elsewhere."""
    n = model.num_gaussians
    total, count = torch.zeros(n, 3), torch.zeros(n)
    mean_colour, pixels = torch.zeros(3), 0
    with torch.no_grad():
        for f in np.linspace(0, len(dataset.frames) - 1, min(frames, len(dataset.frames))).round().astype(int):
            posed = _pose(model, dataset, int(f), -1, non_rigid=False)
            opaque = dict(posed, opacities=torch.full_like(posed["opacities"], 0.95))
            for c in range(len(dataset.cameras)):
                image, mask, _ = views.get(c, int(f))
                cam = dataset.cameras[c]
                V, K = torch.from_numpy(cam.viewmat).float(), torch.from_numpy(cam.K).float()
                depth, _, _ = rasterize(model, opaque, V[None], K[None], cam.size[0], cam.size[1], None, "ED")
                depth = depth[0, ..., 0]
                p = posed["means"] @ V[:3, :3].T + V[:3, 3]
                uv = (p[:, :2] / p[:, 2:].clamp(min=1e-6)) @ K[:2, :2].T + K[:2, 2]
                x, y = uv[:, 0].floor().long(), uv[:, 1].floor().long()
                inside = (p[:, 2] > 0) & (x >= 0) & (y >= 0) & (x < cam.size[0]) & (y < cam.size[1])
                x, y = x.clamp(0, cam.size[0] - 1), y.clamp(0, cam.size[1] - 1)
                seen = inside & mask[y, x] & ((p[:, 2] - depth[y, x]).abs() < 0.03)
                total[seen] += image[y[seen], x[seen]]
                count[seen] += 1
                mean_colour += image[mask].sum(0)
                pixels += int(mask.sum())
    fallback = mean_colour / max(pixels, 1)
    return torch.where(count[:, None] > 0, total / count.clamp(min=1)[:, None], fallback)


def fit(dataset: MultiViewDataset, body: BodyModel, out, *, iterations: int = 1200,
        num_gaussians: int = 20_000, lr: float = 1e-3, seed: int = 0, resume: bool = False,
        checkpoint_every: int = 500, progress: bool = True, log=None,
        body_source: str = "default", densify: bool = True, model: str = "lean",
        timings: dict | None = None, encoding: str = "frequency", dssim: float = 0.2,
        views_per_iteration: int = VIEWS_PER_ITERATION, loss_weights: dict | None = None,
        model_options: dict | None = None, refine_poses: bool = True, camera_colours: bool = False,
        refine_cameras: bool | None = None, robust_masks: bool = True):
    """Fit and save to `out` (a .pt file holding the model's kind, state and configuration, the
    body it was fitted on (`body_source`: "default" or an SMPL file's path), the training poses
    and the training curve). Returns the model. `timings`, if given, accumulates seconds spent
    on data, posing, rasterizing (colours included), the losses, the backward pass, the
    optimiser step, neighbours and densification. `log`, if given, is called after every
    iteration as log(iteration, {loss name: value}, masked PSNR of the crops, model).
    `loss_weights` overrides entries of WEIGHTS and `model_options` are passed to the model's
    constructor (for ablations, e.g. {"pose_dropout": 0.0}). What a real capture gets a little
    wrong (`avatar.fit.refine`): `refine_poses` learns per-frame corrections of the given poses
    (saved in the avatar's config as "refined_poses" / "refined_trans"); `camera_colours` a
    gain and bias per camera (off by default: even on the real-capture protocol with refined
    poses, 0.3 dB lost on its clean copy; never with one camera); `refine_cameras` a small
    rotation and translation per camera (default: with four cameras or more), a correction of
    its view matrix; `robust_masks` lets each camera's image against its background plate
    decide a mask's boundary, trusts the band there less and its holes and stray pieces not
    at all."""
    from tqdm import tqdm

    if model not in MODELS:
        raise UserError(f"--model: expected one of {', '.join(MODELS)}, got {model!r}")
    out = check_file_target(out, dataset.input_files())  # before training, not after
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    betas = dataset.betas[0] if body.num_betas and dataset.betas.shape[1] else None
    state = _load_checkpoint(out, model) if resume and out.exists() else None
    n_now = num_gaussians if state is None else state["model"]["xyz"].shape[0]
    net = MODELS[model](body, n_now, len(dataset.frames), seed,
                        betas=None if betas is None else betas[: body.num_betas], encoding=encoding,
                        **(model_options or {}))
    from avatar.fit.refine import POSE_DECAY, POSE_LR, SHIFT_LR, CameraColours, CameraPoses, PoseCorrections

    views = TrainingViews(dataset, robust_masks)
    corrections = PoseCorrections(len(dataset.frames), dataset.frames) if refine_poses else None
    colours = CameraColours(len(dataset.cameras)) if camera_colours and len(dataset.cameras) >= 2 else None
    camera_poses = CameraPoses(len(dataset.cameras)) if (
        refine_cameras if refine_cameras is not None else len(dataset.cameras) >= 4) else None
    if state is not None:
        net.load_state_dict(state["model"])
        for part, key in ((corrections, "corrections"), (colours, "colours"), (camera_poses, "camera_poses")):
            if part is not None and key in state:
                part.load_state_dict(state[key])
    elif model == "lean":
        net.set_base_colors(initial_colors(net, dataset, views))
    groups = net.param_groups(lr)
    if corrections is not None:
        groups += [{"params": [corrections.rotations], "lr": POSE_LR, "name": "pose_rotations"},
                   {"params": [corrections.shifts], "lr": SHIFT_LR, "name": "pose_shifts"}]
    if colours is not None:
        groups += [{"params": list(colours.parameters()), "lr": 1e-3, "name": "camera_colours"}]
    if camera_poses is not None:
        groups += [{"params": list(camera_poses.parameters()), "lr": 1e-4, "name": "camera_poses"}]
    # fused: one kernel per parameter for the whole update, 4-5x faster a step than the
    # default per-tensor loop on CPU (same maths)
    opt = torch.optim.Adam(groups, eps=1e-15, fused=True)
    # decaying exponentially over the fit: the centres' rate to a hundredth (3DGS), the pose
    # corrections' to POSE_DECAY. Looked up by name every iteration: loading a checkpoint
    # replaces the optimizer's group dicts
    decays = {"xyz": 0.01, "pose_rotations": POSE_DECAY, "pose_shifts": POSE_DECAY}
    rates = {g["name"]: g["lr"] for g in opt.param_groups if g.get("name") in decays}
    start, curve = 0, []
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        start, curve = state["iteration"], state["curve"]
        rng = np.random.default_rng(seed + start)
        if start >= iterations:
            raise UserError(f"{out}: the checkpoint has done {start} iterations already; pass --iters above "
                            f"{start} to continue it")
    density = DensityControl(net, iterations, max_gaussians=3 * num_gaussians) if densify else None
    skin_prior = model == GaussianAvatarModel.KIND
    if skin_prior:
        v = net.body.shape(None if net.betas is None else net.betas[None])[0][0].double().numpy()
        faces, body_weights = net.body.arrays["faces"], net.body.arrays["weights"]
        areas = face_areas(v, faces)  # the skinning loss samples this surface every iteration
    warmup = iterations // 3
    skin_switch = max(iterations // 10, 1)
    neighbours = knn(net.xyz, 5)
    n_cams, n_frames = len(dataset.cameras), len(dataset.frames)
    k_views = max(1, min(views_per_iteration, n_cams))

    def config():
        out = {"model": model, "num_gaussians": num_gaussians, "num_frames": n_frames, "seed": seed,
               "betas": None if net.betas is None else net.betas.tolist(), "body": body_source,
               "poses": dataset.poses.tolist(), "trans": dataset.trans.tolist(), "iterations": iterations,
               "encoding": encoding, "model_options": dict(model_options or {})}
        if corrections is not None:
            poses, trans = corrections.refined(dataset.poses, dataset.trans)
            out.update(refined_poses=poses.tolist(), refined_trans=trans.tolist())
        return out

    bar = tqdm(range(start, iterations), initial=start, total=iterations, desc="fit", unit="it",
               disable=not progress)
    t0 = time.perf_counter() - (0.0 if state is None else state.get("seconds", 0.0))
    clock = {} if timings is None else timings

    def tick(key, t_prev):
        now = time.perf_counter()
        clock[key] = clock.get(key, 0.0) + now - t_prev
        return now

    def _iteration(it: int) -> None:
        nonlocal neighbours
        t = time.perf_counter()
        frame = int(rng.integers(n_frames))
        cams = sorted(rng.choice(n_cams, size=k_views, replace=False).tolist())
        target, mask, Vs, Ks, W, H, trust = views.batch(cams, frame)
        for g in opt.param_groups:
            if g.get("name") in rates:
                g["lr"] = rates[g["name"]] * decays[g["name"]] ** (it / max(iterations - 1, 1))
        t = tick("data", t)
        if it % KNN_EVERY == 0 and it > start:
            neighbours = knn(net.xyz, 5)
        t = tick("neighbours", t)
        half = slice(it % AIAP_EVERY, None, AIAP_EVERY)
        poses = torch.from_numpy(dataset.poses[frame]).float()
        trans = torch.from_numpy(dataset.trans[frame]).float()
        if corrections is not None:
            poses, trans = corrections.apply(poses, trans, frame)
        posed = net.pose(poses, trans, frame, it >= warmup)
        t = tick("pose", t)
        if camera_poses is not None:
            Vs = camera_poses.apply(Vs, cams)
        # the background is laid behind in the losses' kernel (and for SSIM's one view)
        img, alpha, meta = rasterize(net, posed, Vs, Ks, W, H, None)
        meta["means2d"].retain_grad()
        if colours is not None:
            img = colours.apply(img, alpha, cams)
        t = tick("raster", t)
        rgb, mask_loss, p = image_losses(img, alpha, target, mask, trust, dataset.background)
        losses = {
            "rgb": rgb,
            "mask": mask_loss,
            "isopos": as_isometric_as_possible(posed["xyz_canonical"], posed["xyz_deformed"], neighbours, half),
            "isocov": as_isometric_as_possible(posed["cov_canonical"], posed["cov_deformed"], neighbours, half),
        }
        if skin_prior:
            pts, w_target = surface_samples(v, faces, body_weights, 1024, rng, areas)
            losses["skinning"] = skinning_mse(net.skinning(pts), w_target)
        if corrections is not None:
            losses["pose_prior"] = corrections.prior(frame)
        if dssim > 0:  # on one of the views: SSIM's image-sized autograd on all would lead the cost
            k = int(rng.integers(len(cams)))
            view = img[k] if not any(dataset.background) else \
                img[k] + torch.tensor(dataset.background, dtype=img.dtype) * (1 - alpha[k, ..., None])
            losses["dssim"] = 1.0 - fast_ssim(view, target[k])
        weights = {**WEIGHTS, "skinning": 10.0 if it < skin_switch else 0.1, "dssim": dssim, **(loss_weights or {})}
        loss = sum(weights[k] * v_ for k, v_ in losses.items())
        t = tick("losses", t)
        opt.zero_grad()
        loss.backward()
        t = tick("backward", t)
        if density is not None:
            # the loss is a mean over the views: scale by their count as gsplat does
            density.observe(meta["means2d"], meta["radii"], W * len(cams))
        opt.step()
        with torch.no_grad():
            net.quats.data /= net.quats.data.norm(dim=-1, keepdim=True)
        t = tick("step", t)
        if density is not None and density.step(it, opt):
            neighbours = knn(net.xyz, 5)
        t = tick("densify", t)
        curve.append((it, loss.item(), p))
        bar.set_postfix(loss=f"{loss.item():.4f}", psnr_masked=f"{p:.1f}", gaussians=net.num_gaussians)
        if log is not None:
            log(it, {k: x.item() for k, x in losses.items()}, p, net)

    def save(done: int) -> None:
        with atomic_output(out) as tmp:  # an interrupted save leaves the last checkpoint intact
            extra = {k: part.state_dict() for k, part in (("corrections", corrections), ("colours", colours),
                                                          ("camera_poses", camera_poses)) if part is not None}
            torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "iteration": done,
                        "curve": curve, "config": config(), **extra,
                        "seconds": time.perf_counter() - t0}, tmp)

    with _signals_between_iterations() as caught:
        try:
            for it in bar:
                _iteration(it)
                done = it + 1
                if done % checkpoint_every == 0 or done == iterations or caught:
                    save(done)  # on Ctrl-C, SIGTERM or SIGHUP too: --resume continues from here
                if caught:
                    raise KeyboardInterrupt if caught[0] == signal.SIGINT else Interrupted(caught[0])
        finally:
            bar.close()
    net.curve = curve
    return net


@contextlib.contextmanager
def _signals_between_iterations():
    """Hold SIGINT, SIGTERM and SIGHUP until the iteration under way is complete, so that the
    checkpoint written on the way out is a consistent state; yields the list they land in.
    (Off the main thread signals cannot be handled, and are left alone.)"""
    caught, previous = [], {}

    def hold(signum, frame):
        caught.append(signum)

    try:
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            previous[signum] = signal.signal(signum, hold)
    except ValueError:
        pass
    try:
        yield caught
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _load_checkpoint(path: Path, model: str) -> dict:
    state = _read_avatar_file(path)
    found = state["config"].get("model", GaussianAvatarModel.KIND)
    if found != model:
        raise UserError(f"{path}: the checkpoint holds a {found!r} avatar, not {model!r}; "
                        f"pass --model {found} to resume it")
    return state


class FittedAvatar:
    """A fitted model as the renderer takes it: unseen poses use the last frame latent. The
    lean model is posed by `avatar.model.posing`'s kernel, from a snapshot of its Gaussians taken
    here (so build this after fitting)."""

    def __init__(self, model):
        self.model = model
        self.body = model.body
        self._poser = model.poser() if hasattr(model, "poser") else None
        if self._poser is not None:
            self._opacities = torch.sigmoid(model.opacity_logits.detach())

    def body_transforms(self, poses):
        """(T, 24, 4, 4) skinning transforms of the avatar's body for poses (T, 24, 3), torch."""
        poses = torch.as_tensor(poses, dtype=torch.float32)
        if hasattr(self.model, "body_transforms"):
            return self.model.body_transforms(poses)
        return self.body.transforms(poses)

    def frame(self, poses, trans, cam_centre, transforms=None):
        """means, covariances, colours, opacities (torch) for poses (24, 3), trans (3,), seen
        from cam_centre (3,) (numpy or torch); `transforms` (24, 4, 4): `body_transforms` of
        poses, if the caller has them."""
        poses, trans, cam_centre = (torch.as_tensor(x, dtype=torch.float32) for x in (poses, trans, cam_centre))
        if self._poser is not None:
            if transforms is None:
                transforms = self.model.body_transforms(poses)
            return (*self._poser(transforms, trans, cam_centre), self._opacities)
        with torch.no_grad():
            p = self.model.pose(poses, trans, None, non_rigid=True)
            colors = self.model.colors(p, cam_centre[None])[0]
        return p["means"], p["covars"], colors, p["opacities"]


def _read_avatar_file(path) -> dict:
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such avatar file")
    if path.is_dir():
        raise UserError(f"{path}: is a folder, not an avatar file")
    try:
        state = torch.load(path, weights_only=True)
    except Exception:  # noqa: BLE001 - any failure means: not one of our avatar files
        # torch's own message suggests weights_only=False, which would run the file's code: never say it
        raise UserError(f"{path}: not an avatar written by 'motion2avatar fit' (unreadable, truncated, "
                        "or holding objects other than tensors)") from None
    if (not isinstance(state, dict) or not isinstance(state.get("config"), dict)
            or not isinstance(state.get("model"), dict) or "xyz" not in state["model"]):
        raise UserError(f"{path}: not an avatar written by 'motion2avatar fit' (expected its 'model' and "
                        "'config' entries)")
    return state


def load_avatar(path, body: BodyModel | None = None):
    """A fitted avatar saved by `fit` (on the body it records unless `body` is given): a
    `LeanAvatarModel` or a `GaussianAvatarModel`, as the file's config says (files from before
    the lean model hold the latter)."""
    state = _read_avatar_file(path)
    cfg = state["config"]
    kind = cfg.get("model", GaussianAvatarModel.KIND)
    if kind not in MODELS:
        raise UserError(f"{path}: unknown avatar model {kind!r} (this version reads {', '.join(MODELS)})")
    if body is None:
        body = BodyModel.default() if cfg.get("body", "default") == "default" else BodyModel.from_smpl(cfg["body"])
    options = dict(cfg.get("model_options") or {})
    if kind == LeanAvatarModel.KIND:
        options["shading"] = "light_sh" in state["model"]  # lean avatars before commit 8e624f5 have no light
        options["specular"] = "spec_logits" in state["model"]  # nor, before highlights, lobes
    try:
        model = MODELS[kind](body, state["model"]["xyz"].shape[0], cfg["num_frames"], cfg["seed"],
                             betas=cfg["betas"], encoding=cfg.get("encoding", "frequency"), **options)
        model.load_state_dict(state["model"])
    except (KeyError, RuntimeError, ValueError, TypeError, IndexError, AttributeError) as e:
        raise UserError(f"{path}: an avatar file whose contents do not fit a {kind!r} model "
                        f"({str(e).splitlines()[0][:200]})") from None
    for name, value in model.state_dict().items():
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise UserError(f"{path}: the avatar's {name!r} holds NaN or infinite values")
    model.training_poses = np.asarray(cfg.get("poses", np.zeros((1, 24, 3))))
    model.training_trans = np.asarray(cfg.get("trans", np.zeros((1, 3))))
    model.refined_poses = np.asarray(cfg["refined_poses"]) if "refined_poses" in cfg else None
    model.refined_trans = np.asarray(cfg["refined_trans"]) if "refined_trans" in cfg else None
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


def export_ply(model, path, frame: int | None = None) -> None:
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
        p = model.pose(poses, trans, None, non_rigid=True)
        colors = model.colors(p, torch.tensor([[0.0, 0.0, 10.0]]))[0]
        cov = p["covars"].double()
        evals, evecs = torch.linalg.eigh(cov)
        evecs = evecs * torch.sign(torch.linalg.det(evecs))[:, None, None]  # proper rotations
        quats = matrix_to_quat(evecs).float().numpy()
        log_s = (0.5 * torch.log(evals.clamp(min=1e-18))).float().numpy()
        xyz = p["means"].numpy()
        dc = ((colors - 0.5) / C0).numpy()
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
