"""Fitting an avatar to multi-view frames: the training loop, losses, densification, evaluation
and avatar files. Imports avatar.body, avatar.model, avatar.capture, bridge and splat_cpu."""

from avatar.fit.train import FittedAvatar, export_ply, fit, load_avatar, render

__all__ = ["FittedAvatar", "export_ply", "fit", "load_avatar", "render"]
