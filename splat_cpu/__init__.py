"""splat_cpu: a differentiable 3D Gaussian-splat tile rasterizer for the CPU, written in warp.

`rasterization` has gsplat's signature and semantics for classic 3DGS, forward and backward;
`splat_cpu.reference` is the same maths in plain torch, for reading and testing. Knows
Gaussians and cameras, nothing of humans. `init_warp` starts warp on the CPU, quietly (code
that launches its own warp kernels beside splat_cpu's calls it first), and `KERNEL_OPTIONS`
are the module options its kernels compile with (for such code's own modules).
"""

from ._warp import MODULE_OPTIONS as KERNEL_OPTIONS
from ._warp import init as init_warp
from .rendering import rasterization

__all__ = ["rasterization", "init_warp", "KERNEL_OPTIONS"]
