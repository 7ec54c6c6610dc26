"""The kernels' own exp and log, which replace libm's calls so that loops vectorise: accuracy
over the ranges the kernels use them on."""

from __future__ import annotations

import torch
import warp as wp

from splat_cpu import _warp


@wp.kernel
def _apply(x: wp.array(dtype=float), which: int, y: wp.array(dtype=float)):
    i = wp.tid()
    if which == 0:
        y[i] = _warp.exp_neg(x[i])
    else:
        y[i] = _warp.log_pos(x[i])


def _run(x: torch.Tensor, which: int) -> torch.Tensor:
    _warp.init()
    y = torch.empty_like(x)
    wp.launch(_apply, x.numel(), inputs=[wp.from_torch(x), which], outputs=[wp.from_torch(y)],
              device="cpu")
    return y


def test_exp_neg_is_accurate_on_the_alpha_range():
    # the compositing kernels' e^(−σ) for σ in [0, 6]; alpha is cut at 1/255, so an error
    # of 1e-6 would flip pixels across it
    s = torch.linspace(0.0, 6.0, 200_001)
    rel = (_run(s, 0).double() / torch.exp(-s.double()) - 1.0).abs()
    assert rel.max() < 1.2e-7  # as its docstring says (expf: 6e-8)


def test_log_pos_is_accurate_for_positive_floats():
    # the projection's extent and the binning's threshold take ln(255·o) for o in [1/255, 1];
    # the function is exact enough for any positive normal float
    x = torch.cat([torch.linspace(1.0, 255.0, 200_001), torch.linspace(0.5, 2.0, 100_001),
                   torch.logspace(-37, 38, 100_001)])
    ref = torch.log(x.double())
    err = (_run(x, 1).double() - ref).abs()
    far = ref.abs() >= 0.1  # relative error away from x = 1, absolute near it
    assert (err[far] / ref[far].abs()).max() < 3e-7
    assert err[~far].max() < 3e-8
    assert _run(torch.tensor([1.0]), 1).item() == 0.0


def test_kernel_factories_build_each_kernel_once_across_threads():
    """The rasterizer's threads ask for kernels at the same moment; each must be built once
    (two concurrent builds made CPython's parser fail mid-fit)."""
    import threading

    from splat_cpu._warp import kernel_factory

    built = []
    barrier = threading.Barrier(6)

    @kernel_factory
    def make(n):
        built.append(n)
        import time

        time.sleep(0.05)  # a slow build widens the window two threads could share
        return object()

    results, errors = [], []

    def ask():
        try:
            barrier.wait()
            results.append(make(3))
        except Exception as e:  # noqa: BLE001 - collected for the assertion
            errors.append(e)

    threads = [threading.Thread(target=ask) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and built == [3] and len({id(r) for r in results}) == 1
