"""The default fitted avatar: colour and skinning stored per Gaussian, no networks.

After GauHuman (Hu et al., CVPR 2024) and GART (Lei et al., CVPR 2024), which fit in minutes
on a GPU by dropping 3DGS-Avatar's per-Gaussian MLPs. Each canonical Gaussian on the body holds:

- geometry as 3DGS holds it: centre, log-scales, unit quaternion, opacity logit; initialised
  as discs in the body surface's tangent plane;
- colour as spherical-harmonic coefficients (degree `SH_DEGREE`, or `sh_degree=` up to 3),
  evaluated per camera with the view direction taken back into canonical space (degrees 2 and
  3, kept for measuring them, go through torch rather than the posing kernels);
- skinning as 24 logits, initialised to the log of the body's own weights at the Gaussian's
  surface point, so softmax(logits) starts as the body's LBS and training corrects it.

- shading (`shading=True`, the default): the colour above is an albedo, multiplied by an
  irradiance shared by all Gaussians, degree-2 SH of the Gaussian's posed normal in world space
  (9 × 3 numbers, after Ramamoorthi and Hanrahan's nine-coefficient irradiance). A flat
  Gaussian's normal is its third axis (the one it is initialised flat along), turned by its
  posing rotation. The light in a capture stays in the world while the person turns: a limb
  that turns to it brightens, as it does in the images, instead of keeping the shading it had
  in training baked into its colour.
- highlights (`specular=True`, the default), added to the shaded colour: each Gaussian's
  specular strength (a sigmoid, starting near 0) times shared lobes seen along the view
  direction reflected about its posed normal, LOBES spherical Gaussians fixed in the world,
  each a direction, a sharpness and an RGB amplitude (the reflected-direction lobes of PhySG,
  Zhang et al., CVPR 2021). A highlight comes from a light that stays in the world, so it
  moves over the skin as the person turns, which view-dependent SH in the Gaussian's own
  frame cannot follow (degrees 2 and 3 gained nothing on highlights: benchmarks/RESULTS.md).

Posing a frame is a softmax and a blend of 24 transforms per Gaussian: there is no pose- or
frame-dependent term beyond the shading and highlights, so unseen motions get the appearance
the training frames gave, lit as the world lights them. The blend and the colours run in
`avatar.model.posing`'s kernels, forward and backward.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from avatar.body.model import BodyModel
from avatar.model.posing import skin_gaussians, view_colors
from avatar.model.common import sh_view_colors, surface_gaussians

SH_DEGREE = 1
# highlights at the start: four lobes towards a tetrahedron's corners, of sharpness 10 (half
# their peak 22 degrees off it) and amplitude 1, every Gaussian's strength sigmoid(-4) = 0.018
LOBES, LOBE_SHARPNESS, SPEC_START = 4, 10.0, -4.0
LIGHT_DEGREE = 2  # the irradiance's SH degree: 9 coefficients hold a Lambertian's to a few per cent


class LeanAvatarModel(nn.Module):
    KIND = "lean"
    PER_GAUSSIAN = ("xyz", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest", "skin_logits")

    def __init__(self, body: BodyModel, num_gaussians: int = 20_000, num_frames: int = 1, seed: int = 0,
                 betas=None, shading: bool = True, sh_degree: int = SH_DEGREE, specular: bool = True, **_):
        super().__init__()
        self.body = body
        self.betas = None if betas is None else torch.as_tensor(betas, dtype=torch.float32)
        v = body.shape(None if self.betas is None else self.betas[None])[0][0].double().numpy()
        g = surface_gaussians(v, body.arrays["faces"], body.arrays["weights"].astype(np.float64), num_gaussians, seed, flat=True)
        self.xyz = nn.Parameter(g["xyz"])
        self.log_scales = nn.Parameter(g["log_scales"])
        self.quats = nn.Parameter(g["quats"])
        self.opacity_logits = nn.Parameter(torch.full((num_gaussians,), math.log(0.1 / 0.9)))
        # degree 0 and the rest apart: the view-dependent terms learn at a twentieth of the rate
        self.sh_dc = nn.Parameter(torch.zeros(num_gaussians, 1, 3))
        if sh_degree not in (0, 1, 2, 3):
            raise ValueError(f"sh_degree: expected 0 to 3, got {sh_degree!r}")
        self.sh_rest = nn.Parameter(torch.zeros(num_gaussians, (sh_degree + 1) ** 2 - 1, 3))
        self.skin_logits = nn.Parameter(torch.log(g["weights"].clamp(min=1e-6)))
        self.num_frames = num_frames
        if shading:  # starts as a uniform irradiance of 1: the colours alone, as without shading
            from splat_cpu.sh import C0

            light = torch.zeros((LIGHT_DEGREE + 1) ** 2, 3)
            light[0] = 1.0 / C0
            self.light_sh = nn.Parameter(light)
        else:
            self.light_sh = None
        if specular:
            self.PER_GAUSSIAN = LeanAvatarModel.PER_GAUSSIAN + ("spec_logits",)
            self.spec_logits = nn.Parameter(torch.full((num_gaussians,), SPEC_START))
            dirs = torch.tensor([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])
            self.lobe_dirs = nn.Parameter(dirs / 3 ** 0.5)
            self.lobe_log_sharpness = nn.Parameter(torch.full((LOBES,), math.log(LOBE_SHARPNESS)))
            self.lobe_log_amps = nn.Parameter(torch.zeros(LOBES, 3))
        else:
            self.spec_logits = None

    @property
    def num_gaussians(self) -> int:
        return self.xyz.shape[0]

    def param_groups(self, lr: float = 1e-3) -> list[dict]:
        """Adam groups with 3DGS's learning rates (SH beyond degree 0 at a twentieth)."""
        return [
            {"params": [self.xyz], "lr": 1.6e-4, "name": "xyz"},
            {"params": [self.log_scales], "lr": 5e-3},
            {"params": [self.quats], "lr": 1e-3},
            {"params": [self.opacity_logits], "lr": 5e-2},
            {"params": [self.sh_dc], "lr": 2.5e-3},
            {"params": [self.sh_rest], "lr": 2.5e-3 / 20},
            {"params": [self.skin_logits], "lr": lr},
        ] + ([{"params": [self.light_sh], "lr": 5e-3}] if self.light_sh is not None else []) + (
            [{"params": [self.spec_logits], "lr": 5e-2},
             {"params": [self.lobe_dirs, self.lobe_log_sharpness, self.lobe_log_amps], "lr": 5e-3}]
            if self.spec_logits is not None else [])

    def skinning_weights(self) -> torch.Tensor:
        return torch.softmax(self.skin_logits, dim=-1)

    def pose(self, poses: torch.Tensor, trans: torch.Tensor, frame: int | None = None, non_rigid: bool = True):
        """Posed Gaussians for SMPL poses (24, 3) axis-angle and trans (3,): a dict of means
        (N, 3), covars (N, 3, 3), opacities (N,), the posing rotations M (N, 3, 3), and the
        canonical / deformed centres and covariances the isometry losses compare. `frame` and
        `non_rigid` are accepted for the interface's sake: nothing here depends on them."""
        w = self.skinning_weights()
        means, cov, M, cov_can = skin_gaussians(w, self.xyz, self.quats, self.log_scales, self.body_transforms(poses),
                                                trans)
        return {"means": means, "covars": cov, "opacities": torch.sigmoid(self.opacity_logits), "M": M,
                "xyz_canonical": self.xyz, "xyz_deformed": means, "cov_canonical": cov_can, "cov_deformed": cov,
                "weights": w}

    def colors(self, posed: dict, centres: torch.Tensor) -> torch.Tensor:
        """(C, N, 3) colours seen from camera centres (C, 3): gsplat's SH rule, Σ basis·coeffs
        + 0.5 clamped at 0, with canonical view directions (`common.sh_view_colors`, in one
        kernel), times the irradiance of each Gaussian's posed normal when shading, plus its
        highlights."""
        sh = torch.cat([self.sh_dc, self.sh_rest], 1)
        rgb = (view_colors if sh.shape[1] <= 4 else sh_view_colors)(sh, posed["means"], posed["M"], centres)
        n = None if self.light_sh is None and self.spec_logits is None else self.normals(posed["M"])
        if self.light_sh is not None:
            rgb = rgb * self.irradiance(posed["M"], n)[None]
        if self.spec_logits is not None:
            rgb = rgb + self.specular(posed, centres, n)
        return rgb

    def normals(self, M: torch.Tensor) -> torch.Tensor:
        """(N, 3) unit normals posed by M (N, 3, 3): each disc's third axis, without gradient."""
        from bridge.rotations import quat_to_matrix

        with torch.no_grad():
            n = (M @ quat_to_matrix(self.quats / self.quats.norm(dim=-1, keepdim=True))[..., 2:3])[..., 0]
            return n / n.norm(dim=-1, keepdim=True).clamp(min=1e-12)

    def specular(self, posed: dict, centres: torch.Tensor, normals: torch.Tensor | None = None) -> torch.Tensor:
        """(C, N, 3) highlights (module docstring) seen from camera centres (C, 3); `normals`:
        `normals(posed["M"])`, if the caller has them. As for the shading, the normals and view
        directions carry no gradient: the strengths and lobes learn them."""
        with torch.no_grad():
            n = self.normals(posed["M"]) if normals is None else normals
            v = centres[:, None] - posed["means"][None]
            v = v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12)
            r = 2 * (n[None] * v).sum(-1, keepdim=True) * n[None] - v
        lobes = self.lobes()
        e = torch.exp(lobes[:, 3] * (r @ lobes[:, :3].T - 1))
        return torch.sigmoid(self.spec_logits)[None, :, None] * (e @ lobes[:, 4:])

    def lobes(self) -> torch.Tensor:
        """(LOBES, 7) the specular lobes: unit direction, sharpness, RGB amplitude."""
        return torch.cat([self.lobe_dirs / self.lobe_dirs.norm(dim=-1, keepdim=True),
                          torch.exp(self.lobe_log_sharpness)[:, None], torch.exp(self.lobe_log_amps)], 1)

    def irradiance(self, M: torch.Tensor, normals: torch.Tensor | None = None) -> torch.Tensor:
        """(N, 3) the shared irradiance at each Gaussian's normal posed by M (N, 3, 3) (or
        `normals(M)`, if the caller has them), clamped at 0. The normals carry no gradient:
        shading is learned by the light and the albedo, and does not turn the Gaussians."""
        from splat_cpu.sh import sh_bases

        with torch.no_grad():
            basis = sh_bases(LIGHT_DEGREE, self.normals(M) if normals is None else normals)
        return torch.clamp_min(basis @ self.light_sh, 0.0)

    def poser(self):
        """The Gaussians as they are now, made ready for `avatar.model.posing` (rendering without
        autograd): `poser(self.body_transforms(poses), trans, eye)` gives what `pose` and
        `colors` give; None for SH above degree 1, which those kernels do not hold (`pose` and
        `colors` then render it)."""
        from bridge.rotations import quat_to_matrix

        if self.sh_rest.shape[1] > 3:
            return None

        from avatar.model.posing import GaussianPoser

        with torch.no_grad():
            R = quat_to_matrix(self.quats / self.quats.norm(dim=-1, keepdim=True))
            spec, lobes = (None, None) if self.spec_logits is None else (torch.sigmoid(self.spec_logits), self.lobes())
            return GaussianPoser(self.skinning_weights(), self.xyz, R * torch.exp(self.log_scales)[:, None, :],
                                 torch.cat([self.sh_dc, self.sh_rest], 1), light=self.light_sh, spec=spec,
                                 lobes=lobes)

    def body_transforms(self, poses: torch.Tensor) -> torch.Tensor:
        """(..., 24, 4, 4) skinning transforms of the avatar's body for poses (..., 24, 3)."""
        flat = poses.reshape(-1, poses.shape[-2], 3)
        A = self.body.transforms(flat, None if self.betas is None else self.betas[None])
        return A.reshape(poses.shape[:-2] + A.shape[1:])

    def set_base_colors(self, rgb: torch.Tensor) -> None:
        """Start the colours at `rgb` (N, 3) in [0, 1], without view dependence."""
        from splat_cpu.sh import C0

        with torch.no_grad():
            self.sh_rest.zero_()
            self.sh_dc[:, 0] = (rgb - 0.5) / C0
