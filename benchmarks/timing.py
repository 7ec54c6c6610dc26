"""Shared by the benchmark scripts."""

import time


def best(fn, repeat: int, warmup: bool = True) -> float:
    """Best wall time of `repeat` calls of fn(), in seconds, after one untimed call."""
    if warmup:
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)
