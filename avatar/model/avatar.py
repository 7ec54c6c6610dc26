"""A deformable Gaussian avatar in the manner of 3DGS-Avatar (Qian et al., CVPR 2024).

Canonical Gaussians (exp scales, sigmoid opacities, unit quaternions) live on the canonical
body; a frame poses them in three steps:

1. non-rigid (after a warm-up): an MLP of the frequency-encoded canonical position and the
   pose code (the body joints' R − I) predicts Δposition, Δlog-scale, Δrotation (a quaternion
   added to the identity) and a feature. In training, `pose_dropout` of the steps (half by
   default) give it the rest pose's code instead: measured (benchmarks/ablations.py), this
   adds 0.1–0.6 dB on held-out frames and on an unseen motion;
2. rigid: the skinning field gives 24 weights; T = Σ wⱼ Aⱼ (the body's skinning transforms)
   moves centres and turns covariances (R' = T[:3, :3]·R);
3. colour: an MLP of the per-Gaussian feature, the degree-3 SH basis of the view direction
   taken back into canonical space, the non-rigid feature and a per-frame latent (frames
   not seen in training use the last latent) gives RGB through a sigmoid.

Encoding: tiny-cuda-nn's hash grid does not exist on the CPU. The default is a frequency
encoding (6 octaves); `encoding="hashgrid"` is Instant-NGP's hash grid in plain torch.
Measured (benchmarks/encodings.py, 20k points): 2.4 ms against 81.5 ms forward + backward, and
after 600 fitting iterations the same held-out PSNR (views 32.3 vs 32.2 dB, poses 34.0 vs
34.1 dB) for a 23 % longer fit: without a fused kernel the hash grid's gathers cost more than
its capacity gives back at this scale.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from bridge.rotations import axis_angle_to_matrix
from splat_cpu.sh import sh_bases

from avatar.body.model import BodyModel
from avatar.body.surface import sample_surface
from avatar.model.posing import skin_gaussians
from avatar.model.common import canonical_directions
from avatar.model.skinning import SkinningField


def frequency_encoding(x: torch.Tensor, octaves: int = 6) -> torch.Tensor:
    """(N, 3) in about [−1, 1] -> (N, 3 + 6·octaves): x, sin(2ᵏπx), cos(2ᵏπx)."""
    f = (2.0 ** torch.arange(octaves, dtype=x.dtype)) * math.pi
    xf = x[..., None] * f
    return torch.cat([x, torch.sin(xf).flatten(-2), torch.cos(xf).flatten(-2)], dim=-1)


class HashGridEncoding(nn.Module):
    """Instant-NGP's multi-resolution hash encoding (Müller et al. 2022) in plain torch: per
    level, the 8 corners of the point's grid cell are hashed (primes 1, 2654435761, 805459861,
    xor, modulo the table size) into a learned table, and their features trilinearly blended.
    Input in [−1, 1]³; output (N, levels·features)."""

    PRIMES = (1, 2654435761, 805459861)

    def __init__(self, levels: int = 8, features: int = 2, log2_table: int = 14,
                 base: int = 16, growth: float = 1.5):
        super().__init__()
        self.res = [int(base * growth ** l) for l in range(levels)]
        self.size = 2 ** log2_table
        self.tables = nn.Parameter(torch.empty(levels, self.size, features).uniform_(-1e-4, 1e-4))
        corners = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        self.register_buffer("corners", corners)
        self.out_dim = levels * features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        u = (x.clamp(-1, 1) + 1) / 2
        out = []
        for level, r in enumerate(self.res):
            p = u * r
            cell = torch.floor(p).long()
            frac = p - cell
            c = cell[:, None, :] + self.corners[None]  # (N, 8, 3)
            h = (c[..., 0] * self.PRIMES[0]) ^ (c[..., 1] * self.PRIMES[1]) ^ (c[..., 2] * self.PRIMES[2])
            f = self.tables[level][h % self.size]  # (N, 8, F)
            w = torch.where(self.corners[None].bool(), frac[:, None, :], 1 - frac[:, None, :]).prod(-1)
            out.append((w[..., None] * f).sum(1))
        return torch.cat(out, -1)


def mlp(d_in: int, d_out: int, width: int, depth: int) -> nn.Sequential:
    layers, d = [], d_in
    for _ in range(depth):
        layers += [nn.Linear(d, width), nn.ReLU()]
        d = width
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)


class GaussianAvatarModel(nn.Module):
    KIND = "3dgs-avatar"
    PER_GAUSSIAN = ("xyz", "log_scales", "quats", "opacity_logits", "features")
    FEATURE = 32
    NR_FEATURE = 16
    LATENT = 16

    def __init__(self, body: BodyModel, num_gaussians: int = 20_000, num_frames: int = 1,
                 seed: int = 0, betas=None, encoding: str = "frequency", pose_dropout: float = 0.5, **_):
        super().__init__()
        if not 0.0 <= pose_dropout < 1.0:
            raise ValueError(f"pose_dropout: expected a probability in [0, 1), got {pose_dropout}")
        self.pose_dropout = pose_dropout
        self.body = body
        self.betas = None if betas is None else torch.as_tensor(betas, dtype=torch.float32)
        v_shaped = body.shape(None if self.betas is None else self.betas[None])[0][0]
        v = v_shaped.double().numpy()
        f = body.arrays["faces"]
        rng = np.random.default_rng(seed)
        face, bary = sample_surface(v, f, num_gaussians, rng)
        xyz = np.einsum("nk,nkc->nc", bary, v[f[face]])
        from scipy.spatial import cKDTree

        d, _ = cKDTree(xyz).query(xyz, k=4)
        scale = np.clip(d[:, 1:].mean(1), 1e-4, 0.05)
        lo, hi = v.min(0) - 0.1, v.max(0) + 0.1
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32))
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32))
        self.xyz = nn.Parameter(torch.tensor(xyz, dtype=torch.float32))
        self.log_scales = nn.Parameter(torch.tensor(np.log(scale), dtype=torch.float32)[:, None].repeat(1, 3))
        self.quats = nn.Parameter(torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(num_gaussians, 1))
        self.opacity_logits = nn.Parameter(torch.full((num_gaussians,), math.log(0.1 / 0.9)))
        g = torch.Generator().manual_seed(seed)
        self.features = nn.Parameter(torch.randn(num_gaussians, self.FEATURE, generator=g) * 0.1)
        self.skinning = SkinningField(lo, hi)
        if encoding not in ("frequency", "hashgrid"):
            raise ValueError(f"encoding: expected 'frequency' or 'hashgrid', got {encoding!r}")
        self.encoding = encoding
        self.hashgrid = HashGridEncoding() if encoding == "hashgrid" else None
        enc = self.hashgrid.out_dim if self.hashgrid is not None else 3 + 6 * 6
        self.non_rigid = mlp(enc + 23 * 9, 3 + 3 + 4 + self.NR_FEATURE, 128, 3)
        nn.init.zeros_(self.non_rigid[-1].weight)
        nn.init.zeros_(self.non_rigid[-1].bias)
        self.latents = nn.Embedding(max(num_frames, 1), self.LATENT)
        nn.init.normal_(self.latents.weight, std=0.01)
        self.color = mlp(self.FEATURE + 16 + self.NR_FEATURE + self.LATENT, 3, 64, 2)

    @property
    def num_gaussians(self) -> int:
        return self.xyz.shape[0]

    def param_groups(self, lr: float = 1e-3) -> list[dict]:
        """Adam groups: 3DGS's rates for the Gaussians, `lr` for the networks and latents."""
        nets = (list(self.skinning.parameters()) + list(self.non_rigid.parameters()) + list(self.color.parameters())
                + list(self.latents.parameters()) + (list(self.hashgrid.parameters()) if self.hashgrid is not None else []))
        return [
            {"params": [self.xyz], "lr": 1.6e-4, "name": "xyz"},
            {"params": [self.log_scales], "lr": 5e-3},
            {"params": [self.quats], "lr": 1e-3},
            {"params": [self.opacity_logits], "lr": 5e-2},
            {"params": [self.features], "lr": 2.5e-3},
            {"params": nets, "lr": lr},
        ]

    def normalized(self, x):
        return 2 * (x - self.lo) / (self.hi - self.lo) - 1

    def pose(self, poses: torch.Tensor, trans: torch.Tensor, frame: int | None = None, non_rigid: bool = True):
        """Posed means (N, 3), covariances (N, 3, 3), opacities (N,), the posing rotations M,
        and the canonical/deformed centres and covariances the isometry losses compare.

        poses (24, 3) axis-angle, trans (3,); frame: index of the training frame's latent
        (None: the last one; "mean": the mean of them; "zero": none), used by `colors`."""
        R_pose = axis_angle_to_matrix(poses)
        code = (R_pose[1:] - torch.eye(3)).reshape(1, -1)
        training = self.training and torch.is_grad_enabled()
        if self.pose_dropout and training and float(torch.rand(())) < self.pose_dropout:
            code = torch.zeros_like(code)  # this training step deforms as for the rest pose
        xyz, log_s, q = self.xyz, self.log_scales, self.quats
        nr_feat = torch.zeros(self.num_gaussians, self.NR_FEATURE)
        if non_rigid:
            u = self.normalized(xyz)
            e = self.hashgrid(u) if self.hashgrid is not None else frequency_encoding(u)
            h = self.non_rigid(torch.cat([e, code.expand(self.num_gaussians, -1)], -1))
            xyz = xyz + h[:, :3]
            log_s = log_s + h[:, 3:6]
            q = q + h[:, 6:10]
            nr_feat = h[:, 10:]
        w = self.skinning(self.xyz)  # weights from the undeformed canonical position
        A = self.body.transforms(poses[None], None if self.betas is None else self.betas[None])[0]
        means, cov, M, cov_can = skin_gaussians(w, xyz, q, log_s, A, trans)
        if isinstance(frame, str):
            if frame not in ("mean", "zero"):
                raise ValueError(f"frame: expected an index, None, 'mean' or 'zero', got {frame!r}")
            idx = frame
        else:
            idx = self.latents.num_embeddings - 1 if frame is None else min(frame, self.latents.num_embeddings - 1)
        return {
            "means": means, "covars": cov, "opacities": torch.sigmoid(self.opacity_logits), "M": M,
            "xyz_canonical": self.xyz, "xyz_deformed": means, "cov_canonical": cov_can, "cov_deformed": cov,
            "weights": w, "nr_feat": nr_feat, "latent": idx,
        }

    def colors(self, posed: dict, centres: torch.Tensor) -> torch.Tensor:
        """(C, N, 3) colours seen from camera centres (C, 3): the colour MLP of the feature,
        the canonical view direction's SH basis, the non-rigid feature and the frame latent."""
        d = canonical_directions(posed["means"], posed["M"], centres)
        n, C = self.num_gaussians, len(centres)
        idx = posed["latent"]
        if idx == "mean":
            latent = self.latents.weight.mean(0)
        elif idx == "zero":
            latent = torch.zeros_like(self.latents.weight[0])
        else:
            latent = self.latents.weight[idx]
        frame_part = torch.cat([posed["nr_feat"], latent.expand(n, -1)], -1)
        x = torch.cat([self.features.expand(C, -1, -1), sh_bases(3, d), frame_part.expand(C, -1, -1)], -1)
        return torch.sigmoid(self.color(x))
