"""The rigid deformer's skinning field: an MLP from canonical position to SMPL's 24 weights.

As in 3DGS-Avatar (Qian et al. 2024, after Fast-SNARF): a 4×128 LeakyReLU MLP on canonical
coordinates normalised to the body's box maps a point to 25 logits, and a hierarchical softmax
along SMPL's kinematic tree turns them into 24 weights. Each joint keeps part of the mass that
reaches it and passes the rest to its children: with one child c, a sigmoid of c's logit
decides the split; with several (the pelvis, spine3), a sigmoid of a "pass" logit (the
pelvis's own, logit 0; spine3's, the extra logit 24) decides how much goes on, and a softmax
over the children's logits shares it. Weights are positive and sum to 1 by construction, and
the tree structure makes early training converge faster than a flat softmax.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from bridge.skeleton import NUM_JOINTS, PARENTS

from avatar.body.surface import sample_surface

CHILDREN = [[c for c in range(NUM_JOINTS) if PARENTS[c] == j] for j in range(NUM_JOINTS)]
PASS_LOGIT = {0: 0, 9: 24}  # joints with several children -> the logit that lets mass through
NUM_LOGITS = 25


def hierarchical_softmax(logits: torch.Tensor) -> torch.Tensor:
    """(..., 25) logits -> (..., 24) skinning weights (positive, summing to 1)."""
    if logits.shape[-1] != NUM_LOGITS:
        raise ValueError(f"hierarchical_softmax: expected (..., 25) logits, got {tuple(logits.shape)}")
    sig = torch.sigmoid(logits)
    mass = [None] * NUM_JOINTS
    mass[0] = torch.ones_like(logits[..., 0])
    kept = [None] * NUM_JOINTS
    for j in range(NUM_JOINTS):  # parents come before their children
        children = CHILDREN[j]
        if not children:
            kept[j] = mass[j]
        elif len(children) == 1:
            c = children[0]
            mass[c] = mass[j] * sig[..., c]
            kept[j] = mass[j] * (1 - sig[..., c])
        else:
            go = sig[..., PASS_LOGIT[j]]
            share = torch.softmax(logits[..., children], dim=-1)
            for k, c in enumerate(children):
                mass[c] = mass[j] * go * share[..., k]
            kept[j] = mass[j] * (1 - go)
    return torch.stack(kept, dim=-1)


class SkinningField(nn.Module):
    """x (N, 3) canonical -> w (N, 24). `lo`, `hi`: the canonical box mapped to [−1, 1]³."""

    def __init__(self, lo, hi, width: int = 128, depth: int = 4):
        super().__init__()
        self.register_buffer("lo", torch.as_tensor(lo, dtype=torch.float32))
        self.register_buffer("hi", torch.as_tensor(hi, dtype=torch.float32))
        layers, d = [], 3
        for _ in range(depth):
            layers += [nn.Linear(d, width), nn.LeakyReLU(0.01)]
            d = width
        layers.append(nn.Linear(d, NUM_LOGITS))
        self.mlp = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        u = 2 * (x - self.lo) / (self.hi - self.lo) - 1
        return hierarchical_softmax(self.mlp(u))


def surface_samples(vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, n: int, rng,
                    areas=None):
    """n points drawn uniformly on the mesh and their barycentric blends of the vertex weights:
    the targets of the skinning loss. Returns (points (n, 3), weights (n, 24)) float32 torch.
    `areas`: the mesh's face areas, when sampling it every iteration."""
    face, bary = sample_surface(vertices, faces, n, rng, areas)
    idx = faces[face]
    points = np.einsum("nk,nkc->nc", bary, vertices[idx])
    w = np.einsum("nk,nkj->nj", bary, weights[idx])
    return torch.from_numpy(points).float(), torch.from_numpy(w).float()
