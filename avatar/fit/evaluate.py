"""How good a fitted avatar is on dataset views: PSNR and SSIM over the full image, inside the
subject's mask, and over the subject's box.

The subject covers a few percent of a capture frame, so full-image figures mostly measure the
background; the masked ones say how well the person is reproduced (SSIM's windows are taken
on the full image and averaged over the mask's pixels), and the box ones include the
silhouette's edges.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from bridge.errors import OutputError

from avatar.fit.train import render, subject_box
from avatar.fit.losses import psnr, ssim

KEYS = ("psnr", "psnr_masked", "psnr_crop", "ssim", "ssim_masked", "ssim_crop")


def view_metrics(img: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> dict:
    """The six figures of one view: images (H, W, 3), mask (H, W) bool."""
    x0, y0, x1, y1 = subject_box(mask.numpy())
    crop = (slice(y0, y1), slice(x0, x1))
    return {"psnr": psnr(img, target), "psnr_masked": psnr(img, target, mask),
            "psnr_crop": psnr(img[crop], target[crop]), "ssim": float(ssim(img, target)),
            "ssim_masked": float(ssim(img, target, mask)), "ssim_crop": float(ssim(img[crop], target[crop]))}


def evaluate(model, dataset, frame_latent: int | None = None, save=None, progress: bool = False,
             non_rigid: bool = True) -> dict:
    """Mean figures over every camera × frame of `dataset` (frame_latent: None renders every
    frame as an unseen pose; -1 with its own latent; "mean" or "zero" for the 3dgs-avatar
    model's latents). `save`: a folder for target | render pairs (created; must not be a file).
    `non_rigid=False` leaves out the 3dgs-avatar model's non-rigid deformer."""
    from tqdm import tqdm

    if save is not None:
        save = Path(save)
        if save.exists() and not save.is_dir():
            raise OutputError(f"--save {save}: exists and is not a folder")
        save.mkdir(parents=True, exist_ok=True)
    rows = []
    views = [(c, f) for c in range(len(dataset.cameras)) for f in range(len(dataset.frames))]
    with torch.no_grad():
        for c, f in tqdm(views, desc="eval", unit="view", disable=not progress):
            img, _, _ = render(model, dataset, c, f, frame_latent=frame_latent, non_rigid=non_rigid)
            img = img.clamp(0, 1)
            target, mask = dataset.load(c, f)
            rows.append(view_metrics(img, torch.from_numpy(target), torch.from_numpy(mask)))
            if save is not None:
                import cv2

                pair = np.concatenate([target, img.numpy()], 1)
                cv2.imwrite(str(save / f"{dataset.cameras[c].name}_{dataset.frames[f]:06d}.png"),
                            cv2.cvtColor((pair * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR))
    out = {"views": len(rows)}
    for k in KEYS:
        out[k] = round(float(np.mean([r[k] for r in rows])), 4 if k.startswith("ssim") else 3)
    return out
