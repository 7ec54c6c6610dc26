"""splat_cpu: a differentiable 3D Gaussian-splat rasterizer for the CPU (in progress).

Knows Gaussians and cameras, nothing of humans. Nothing is exported yet: the rasterizer is
tracked by its own issue and is not part of this release.
"""
