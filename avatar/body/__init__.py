"""The body: SMPL's forward pass over your own SMPL file or the embedded default body, its
surface (sampling, normals) and a motion posed on it. Imports bridge, and splat_cpu's warp set-up."""

from avatar.body.model import SEGMENT_COLOURS, SEGMENT_NAMES, BodyModel, BodyModelError, BodyOutput

__all__ = ["SEGMENT_COLOURS", "SEGMENT_NAMES", "BodyModel", "BodyModelError", "BodyOutput"]
