"""3DGS's adaptive density control, for the avatar's canonical Gaussians.

Kerbl et al. 2023, as gsplat's default strategy implements it: Gaussians whose screen-space
position gradient, averaged over the iterations that saw them, exceeds a threshold are
cloned when small (largest scale ≤ 1 % of the scene extent) or split in two when large
(samples from the Gaussian, scales divided by 1.6); Gaussians with opacity below 0.005 are
pruned; opacities are periodically reset to at most 0.01. The schedule is the fraction of the
iteration budget 3DGS-Avatar uses (grow between 10 % and 50 %, every 1/30 of it; reset every
1/5) so short CPU fits densify too. Each reset costs about 100 of our 1,200 iterations of
recovery, and on exact captures a fit without them was as good; on the real-capture protocol
they pay (+0.19 dB and +0.055 SSIM on held-out views: only what the images support regains
its opacity; benchmarks/RESULTS.md, 2026-12-20). The gradient is measured in NDC units like 3DGS's (pixel
gradients × width / 2), threshold 0.0002. (AbsGS's statistic, each pixel's gradient counted
by its absolute value, did not beat it on the hard protocol: benchmarks/RESULTS.md, 2026-12-17.)
"""

from __future__ import annotations

import math

import torch

from bridge.rotations import quat_to_matrix

GRAD_THRESHOLD = 0.0002
PRUNE_OPACITY = 0.005
RESET_OPACITY = 0.01
PERCENT_DENSE = 0.01


class DensityControl:
    def __init__(self, model, iterations: int, max_gaussians: int | None = None):
        self.model = model
        self.start = iterations // 10
        self.stop = iterations // 2
        self.every = max(iterations // 30, 10)
        self.reset_every = max(iterations // 5, 50)
        self.max_gaussians = max_gaussians or 3 * model.num_gaussians
        v = model.xyz.detach()
        self.extent = float((v.max(0).values - v.min(0).values).norm()) / 2
        self._reset_stats()

    def _reset_stats(self):
        n = self.model.num_gaussians
        self.grad_sum = torch.zeros(n)
        self.count = torch.zeros(n)

    def observe(self, means2d: torch.Tensor, radii: torch.Tensor, width: int) -> None:
        """After backward: accumulate the NDC-scaled position gradient of visible Gaussians.
        means2d [C, N, 2] with .grad retained, radii [C, N, 2]."""
        if means2d.grad is None:
            return
        g = (means2d.grad * (width / 2.0)).norm(dim=-1)  # [C, N]
        visible = (radii > 0).all(-1)
        self.grad_sum += (g * visible).sum(0)
        self.count += visible.sum(0)

    def step(self, it: int, optimizer: torch.optim.Optimizer) -> bool:
        """Densify / prune / reset on schedule; True when the Gaussian set changed."""
        changed = False
        if self.start <= it < self.stop and it % self.every == 0 and it > 0:
            self._densify_and_prune(optimizer)
            changed = True
        if it > 0 and it % self.reset_every == 0 and it < self.stop:
            with torch.no_grad():
                cap = math.log(RESET_OPACITY / (1 - RESET_OPACITY))
                self.model.opacity_logits.clamp_(max=cap)
            st = optimizer.state.get(self.model.opacity_logits)
            if st:
                st["exp_avg"].zero_()
                st["exp_avg_sq"].zero_()
        return changed

    def _densify_and_prune(self, optimizer):
        m = self.model
        with torch.no_grad():
            avg = self.grad_sum / self.count.clamp(min=1)
            big_grad = avg > GRAD_THRESHOLD
            scales = torch.exp(m.log_scales)
            small = scales.max(-1).values <= PERCENT_DENSE * self.extent
            room = self.max_gaussians - m.num_gaussians
            clone = big_grad & small
            split = big_grad & ~small
            if room <= 0:
                clone[:] = False
                split[:] = False
            elif int(clone.sum() + split.sum()) > room:  # keep the strongest gradients
                keep = torch.zeros_like(big_grad)
                order = torch.argsort(avg * big_grad, descending=True)[:room]
                keep[order] = True
                clone &= keep
                split &= keep
            per_gaussian = m.PER_GAUSSIAN  # the model's per-Gaussian parameters, xyz and log_scales first
            new = {k: [] for k in per_gaussian}
            if clone.any():
                for k in per_gaussian:
                    new[k].append(getattr(m, k)[clone])
            if split.any():
                R = quat_to_matrix(m.quats[split] / m.quats[split].norm(dim=-1, keepdim=True))
                s = scales[split]
                for _ in range(2):
                    offset = (R @ (torch.randn_like(s) * s)[..., None])[..., 0]
                    new["xyz"].append(m.xyz[split] + offset)
                    new["log_scales"].append(torch.log(s / 1.6))
                    for k in per_gaussian[2:]:
                        new[k].append(getattr(m, k)[split])
            keep = ~split & (torch.sigmoid(m.opacity_logits) >= PRUNE_OPACITY)
            tensors = {k: torch.cat([getattr(m, k)[keep]] + new[k]) for k in per_gaussian}
            n_new = tensors["xyz"].shape[0] - int(keep.sum())
        self._replace(optimizer, tensors, keep, n_new)
        self._reset_stats()

    def _replace(self, optimizer, tensors, keep, n_new):
        """Swap in the new per-Gaussian parameters, carrying Adam's moments for the kept ones
        (new ones start from zero, as in 3DGS)."""
        m = self.model
        for k in m.PER_GAUSSIAN:
            old = getattr(m, k)
            param = torch.nn.Parameter(tensors[k].contiguous())
            for group in optimizer.param_groups:
                for i, p in enumerate(group["params"]):
                    if p is old:
                        group["params"][i] = param
                        st = optimizer.state.pop(old, None)
                        if st:
                            pad = (n_new,) + tuple(old.shape[1:])
                            for s in ("exp_avg", "exp_avg_sq"):
                                st[s] = torch.cat([st[s][keep], torch.zeros(pad)])
                            optimizer.state[param] = st
            setattr(m, k, param)
