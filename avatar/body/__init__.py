"""The body: SMPL's forward pass over your own SMPL file or the embedded default body, its
surface (sampling, normals) and a motion posed on it. Imports bridge only."""

from avatar.body.model import SEGMENT_NAMES, BodyModel, BodyModelError, BodyOutput

__all__ = ["SEGMENT_NAMES", "BodyModel", "BodyModelError", "BodyOutput"]
