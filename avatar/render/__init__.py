"""Rendering motions to video and frames: cameras, floor, writers and `render_motion`. Imports
avatar.body, avatar.model, avatar.capture (dataset cameras), bridge and splat_cpu."""

from avatar.render.motion import FLOORS, check_size, mdm_grid, render_grid, render_motion

__all__ = ["FLOORS", "check_size", "mdm_grid", "render_grid", "render_motion"]
