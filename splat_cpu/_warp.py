"""Warp set-up shared by the kernel modules: device, compiler flags, views of numpy arrays and
torch tensors, exp and log, threads."""

from __future__ import annotations

import functools
import os
import sys
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

# warp announces every module load at INFO; a rasterizer should be silent unless asked
if wp.config.log_level == wp.LOG_INFO:
    wp.config.log_level = wp.LOG_WARNING

DEVICE = "cpu"

# warp's CPU flags plus, measured on the body-shell scene: 512-bit vectors (clang prefers 256;
# the tile kernels' 16-lane rows fill one AVX-512 register: compositing 48 -> 40 ms forward,
# 50 -> 41 ms backward), FMA contraction (forward kernel 42 -> 36 ms), fast-math and
# approximate reciprocals (backward ~ -10 %). Warp's own "fast_math" option is CUDA-only.
# Without AVX-512 the vector-width flag is harmless.
MODULE_OPTIONS = {
    "enable_backward": False,
    "cpu_compiler_flags": "-march=native -mprefer-vector-width=512 -ffast-math -ffp-contract=fast -mrecip=all "
    "-Wno-nan-infinity-disabled -mllvm=-inline-threshold=9000 "
    "-mllvm=-inline-cold-callsite-threshold=3000 -mllvm=-slp-recursion-max-depth=4",
}

_initialised = False


def kernel_factory(fn):
    """Cache a kernel factory's kernels, building each once under a lock: the factories are
    called from the rasterizer's threads, and two threads building the same kernel at once
    make CPython's parser fail ("AST constructor recursion depth mismatch")."""
    cache, lock = {}, threading.Lock()

    @functools.wraps(fn)
    def get(*args):
        kernel = cache.get(args)
        if kernel is None:
            with lock:
                kernel = cache.get(args)
                if kernel is None:
                    kernel = cache[args] = fn(*args)
        return kernel

    return get


CUDA_NOTICE = "Could not find or load the NVIDIA CUDA driver"


def init() -> None:
    """wp.init(), without the notice warp's native library prints on every machine that has no
    NVIDIA driver (it writes to file descriptor 2 directly, so it is caught there); anything
    else warp prints while starting is passed on."""
    global _initialised
    if _initialised:
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        text = caught.read().decode("utf-8", "replace")
    sys.stderr.write("".join(line for line in text.splitlines(keepends=True) if CUDA_NOTICE not in line))
    _initialised = True


_SCALARS = {np.dtype(np.float32): wp.float32, np.dtype(np.int32): wp.int32}


def view(a, dtype=None):
    """A warp view of a numpy array (float32 or int32) or CPU torch tensor a, no copy, as the
    low-level descriptor that kernel launches take: a third of `wp.from_torch`'s cost (2.4
    against 6 µs, and a rasterization makes ~30). Vector and matrix dtypes take a's trailing
    dimensions, which must be contiguous. It does not keep a alive: the caller holds a until
    the launch returns."""
    if not isinstance(a, np.ndarray):
        return wp.from_torch(a, dtype=dtype, requires_grad=False, return_ctype=True)
    scalar = _SCALARS[a.dtype]
    dtype = dtype or scalar
    shape, strides = a.shape, a.strides
    if not a.size:  # numpy gives some empty arrays zero strides
        strides = tuple(int(np.prod(shape[k + 1:])) * a.itemsize for k in range(len(shape)))
    inner = getattr(dtype, "_shape_", ())
    if inner:
        k = len(inner)
        if shape[-k:] != tuple(inner) or strides[-1] != a.itemsize or (k > 1 and strides[-2] != a.itemsize * inner[-1]):
            raise ValueError(f"view: an array of shape {shape}, strides {strides} is no {dtype.__name__} array")
        shape, strides = shape[:-k] or (1,), strides[:-k] or (a.itemsize,)
    return wp._src.types.array_t(a.__array_interface__["data"][0], 0, len(shape), shape, strides)


@wp.func_native("union { int i; float f; } u; u.i = (127 - k) << 23; return u.f;")
def pow2_neg(k: int) -> float:
    """2^(−k) for 0 ≤ k ≤ 126, built from its exponent bits: warp has no bit cast. This,
    `exponent_of`, `mantissa_of` and `next_task` are the only native code in splat_cpu, one
    line each."""
    ...


@wp.func_native("union { float f; int i; } u; u.f = x; return ((u.i >> 23) & 0xff) - 127;")
def exponent_of(x: float) -> int:
    """e with x = m·2^e, 1 ≤ m < 2, for a positive normal float x (its exponent bits)."""
    ...


@wp.func_native("union { float f; int i; } u; u.f = x; u.i = (u.i & 0x007fffff) | 0x3f800000; return u.f;")
def mantissa_of(x: float) -> float:
    """m with x = m·2^e, 1 ≤ m < 2, for a positive normal float x (its mantissa bits)."""
    ...


@wp.func_native("return __atomic_fetch_add(counter.data, 1, __ATOMIC_RELAXED);")
def next_task(counter: wp.array(dtype=wp.int32)) -> int:
    """Take the next task number from a counter shared by concurrent launches (warp's own
    atomic_add is a plain add on the CPU, where a launch is one thread)."""
    ...


@wp.func
def exp_neg(s: float):
    """e^(−s) for s in [0, 6], to 1.1e-7 relative (expf: 6e-8).

    libm's expf is a call that stops the pixel lanes vectorising; this is the textbook range
    reduction instead: s = k·ln2 + r with |r| ≤ ln2/2 (ln2 split in two, Cody-Waite, so r is
    exact), e^(−r) by a degree-6 polynomial fitted at Chebyshev nodes, and 2^(−k) from its
    exponent bits. Accuracy matters: alpha is cut at
    1/255, and an exp off by 1e-6 flips pixels across that cut (visible 1e-3 image errors).
    Callers clamp s to [0, 6]: beyond, e^(−s) < 1/255 and any such value is skipped.
    """
    k = int(s * 1.4426950408889634 + 0.5)
    kf = float(k)
    r = s - kf * 0.693145751953125
    r = r - kf * 1.428606765330187e-06
    p = float(0.001382941147312522)
    p = p * r - 0.008374777622520924
    p = p * r + 0.0416683591902256
    p = p * r - 0.1666642129421234
    p = p * r + 0.49999991059303284
    p = p * r - 1.0
    p = p * r + 1.0
    return p * pow2_neg(k)


# the vector lanes of kernels that take several Gaussians at a time
LANES = 16
lanes = wp.types.vector(length=LANES, dtype=wp.float32)


@wp.func
def log_pos(x: float):
    """ln x for a positive normal float, to ~1e-7 relative, as code clang can vectorise (libm's
    logf is a call, which keeps a loop scalar). x = m·2^e with m folded into [√½, √2), then
    ln m = 2 atanh(u), u = (m − 1)/(m + 1), |u| ≤ 0.172, by its series to u⁹ (the next term
    is below 3e-10)."""
    e = exponent_of(x)
    m = mantissa_of(x)
    big = m > 1.4142135623730951
    m = wp.where(big, 0.5 * m, m)
    ef = float(e) + wp.where(big, 1.0, 0.0)
    u = (m - 1.0) / (m + 1.0)
    t = u * u
    p = float(1.0 / 9.0)
    p = p * t + 1.0 / 7.0
    p = p * t + 1.0 / 5.0
    p = p * t + 1.0 / 3.0
    p = p * t + 1.0
    return ef * 0.6931471805599453 + 2.0 * u * p


# Launches split between threads: warp releases the GIL while a CPU kernel runs, so launches
# from several threads run on separate cores. Measured on the 2-vCPU machines: see
# benchmarks/RESULTS.md. SPLAT_CPU_THREADS overrides the count.
NUM_THREADS = max(1, min(int(os.environ.get("SPLAT_CPU_THREADS", os.cpu_count() or 1)), 16))
# per-Gaussian launches with fewer items run on the calling thread alone: handing work to
# another thread costs ~70 µs on these VMs (waking a vCPU), more than splitting 10k saves
PARALLEL_MIN = 16384
_pool: ThreadPoolExecutor | None = None


def set_threads(n: int) -> None:
    """Use n threads from now on (1 to 16); the pool is rebuilt on next use."""
    global NUM_THREADS, _pool
    NUM_THREADS = max(1, min(int(n), 16))
    if _pool is not None:
        _pool.shutdown(wait=True)
        _pool = None


def thread_ranges(n_items: int) -> list[tuple[int, int]]:
    """Items 0..n_items split into contiguous (start, stop) ranges, one per slot that
    `on_all_threads(fn, len(ranges))` runs: for launches that each own a range."""
    parts = max(1, min(NUM_THREADS, n_items))
    edges = [n_items * p // parts for p in range(parts + 1)]
    return [(edges[p], edges[p + 1]) for p in range(parts)]


def on_all_threads(fn, n_items: int) -> list:
    """Run fn(slot) on up to NUM_THREADS threads (at most one per item), the calling thread
    taking slot 0 itself (one hand-off fewer); returns the slots used (0, 1, ...). For
    kernels that take their tasks from a shared counter (`next_task`), which keeps the threads
    busy until the work runs out however unevenly it is spread, and for one-task launches
    that each own a slot's range."""
    global _pool
    n = max(1, min(NUM_THREADS, n_items))
    if n == 1:
        fn(0)
        return [0]
    if _pool is None:
        _pool = ThreadPoolExecutor(NUM_THREADS - 1, thread_name_prefix="splat_cpu")
    futures = [_pool.submit(fn, j) for j in range(1, n)]
    fn(0)
    for f in futures:
        f.result()
    return list(range(n))
