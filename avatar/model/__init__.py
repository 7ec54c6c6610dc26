"""The Gaussian avatars (the default one, the lean and 3dgs-avatar fitted models) and the warp
kernels that pose them. Imports avatar.body, bridge and splat_cpu."""

from avatar.model.default import GaussianAvatar, build_default_avatar, default_gaussians

__all__ = ["GaussianAvatar", "build_default_avatar", "default_gaussians"]
