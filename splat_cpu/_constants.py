"""The rasterizer's constants, shared by its kernels and the torch reference (as gsplat keeps
them in one place): a change here changes every path alike."""

import warp as wp

TILE = wp.constant(16)  # pixels per tile side; a tile row is one 16-lane AVX-512 vector
ALPHA_MIN = wp.constant(1.0 / 255.0)  # a blend below this is skipped (and a Gaussian culled)
ALPHA_MAX = wp.constant(0.99)  # no splat is fully opaque, which keeps the backward defined
T_MIN = wp.constant(1e-4)  # compositing stops once transmittance would fall to this
EXTENT_MAX = wp.constant(3.33)  # a Gaussian's box is at most this many standard deviations
