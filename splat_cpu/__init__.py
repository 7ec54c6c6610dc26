"""splat_cpu: a differentiable 3D Gaussian-splat tile rasterizer for the CPU, written in warp.

`rasterization` has gsplat's signature and semantics for classic 3DGS, forward and backward;
`splat_cpu.reference` is the same maths in plain torch, for reading and testing. Knows
Gaussians and cameras, nothing of humans. `init_warp` starts warp on the CPU, quietly (code
that launches its own warp kernels beside splat_cpu's calls it first), and `KERNEL_OPTIONS`
are the module options its kernels compile with (for such code's own modules);
`quat_to_rotmat` and `rotmat_vjp` are its `wp.func`s for a unit quaternion's rotation and
that rotation's vector-Jacobian product, and `exp_neg` its e^(−s) for s in [0, 6] as code
clang can vectorise, for such code's kernels; `on_all_threads` runs a function once per slot
on the rasterizer's threads and `thread_ranges` splits items into one range per slot (warp's
CPU launches are serial: code that splits its own launches into ranges uses them).
`configure_threads` chooses thread settings for a process that runs the rasterizer beside
torch; it must run before torch is imported, so importing this package imports neither torch
nor warp: the rest loads on first use.
"""

from ._threads import WAIT_POLICY, configure_threads

__all__ = ["rasterization", "init_warp", "KERNEL_OPTIONS", "quat_to_rotmat", "rotmat_vjp", "exp_neg",
           "on_all_threads", "thread_ranges", "configure_threads",
           "WAIT_POLICY"]


def __getattr__(name):
    if name == "rasterization":
        from .rendering import rasterization

        return rasterization
    if name == "init_warp":
        from ._warp import init

        return init
    if name == "KERNEL_OPTIONS":
        from ._warp import MODULE_OPTIONS

        return MODULE_OPTIONS
    if name in ("exp_neg", "on_all_threads", "thread_ranges"):
        from . import _warp

        return getattr(_warp, name)
    if name in ("quat_to_rotmat", "rotmat_vjp"):
        from . import project

        return getattr(project, name)
    raise AttributeError(f"module 'splat_cpu' has no attribute {name!r}")
