"""Accuracy and speed of bridge.rotations beside roma and scipy, in one run.

Prints one JSON object per line:
- accuracy: max geodesic error (rad) of matrix -> axis-angle on a hard set (a quarter each near
  0, near pi, exactly pi, generic), against the exact float64 rotations the set was built from,
  for float32 and float64 inputs (scipy returns float64 even for float32 input, so its float32
  figure carries no output rounding). "arccos_trace" is the converter of the pipeline we replace
  (arccos of the clipped trace, a default axis when sin(theta) is small).
- speed: rotations per second, best of several runs, for 1,000,000 float32 matrix -> axis-angle
  and 6D -> axis-angle, on torch tensors (roma's native input) and numpy arrays.

Run: python benchmarks/rotations.py   (needs the [bench] extra: roma, scipy)
"""

from __future__ import annotations

import json
import math
import platform
import time

import numpy as np
import roma
import torch
from scipy.spatial.transform import Rotation

from bridge import rotations as rt


def hard_set(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)

    def axes(k):
        v = rng.normal(size=(k, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    small = axes(n) * 10 ** rng.uniform(-9, -3, (n, 1))
    nearpi = axes(n) * (math.pi - 10 ** rng.uniform(-9, -3, (n, 1)))
    ax = axes(n)
    exact_pi = 2 * ax[:, :, None] * ax[:, None, :] - np.eye(3)
    generic = Rotation.random(n, random_state=seed + 1).as_matrix()
    return np.concatenate([Rotation.from_rotvec(small).as_matrix(), Rotation.from_rotvec(nearpi).as_matrix(),
                           exact_pi, generic])


def arccos_trace(R: torch.Tensor) -> torch.Tensor:
    """The replaced pipeline's converter, reproduced for comparison."""
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    theta = torch.arccos(cos)
    axis = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = 2 * torch.sin(theta)
    default = torch.tensor([1.0, 0.0, 0.0], dtype=R.dtype).expand_as(axis)
    axis = torch.where((s.abs() < 1e-6)[..., None], default, axis / s.clamp_min(1e-12)[..., None])
    return axis * theta[..., None]


def geodesic_max(R_true: np.ndarray, aa: np.ndarray) -> float:
    est = Rotation.from_rotvec(np.asarray(aa, np.float64))
    return float((Rotation.from_matrix(R_true).inv() * est).magnitude().max())


def rate(fn, arg, n: int, repeats: int = 5) -> float:
    fn(arg)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(arg)
        best = min(best, time.perf_counter() - t0)
    return n / best


def main() -> None:
    meta = {"machine": platform.machine(), "cpus": torch.get_num_threads(), "torch": torch.__version__,
            "roma": roma.__version__ if hasattr(roma, "__version__") else "?"}
    R = hard_set(25_000)
    converters = {
        "motion2avatar": lambda m: rt.matrix_to_axis_angle(torch.from_numpy(m)).numpy(),
        "motion2avatar-numpy": lambda m: rt.matrix_to_axis_angle(m),
        "roma": lambda m: roma.rotmat_to_rotvec(torch.from_numpy(m)).numpy(),
        "scipy": lambda m: Rotation.from_matrix(m).as_rotvec(),
        "arccos_trace": lambda m: arccos_trace(torch.from_numpy(m)).numpy(),
    }
    for dtype in (np.float64, np.float32):
        for name, fn in converters.items():
            err = geodesic_max(R, fn(R.astype(dtype)))
            print(json.dumps({"bench": "accuracy", "conversion": "matrix_to_axis_angle", "impl": name,
                              "dtype": np.dtype(dtype).name, "n": len(R), "max_geodesic_error_rad": err, **meta}))

    n = 1_000_000
    Rm = torch.from_numpy(Rotation.random(n, random_state=3).as_matrix().astype(np.float32))
    d6_rows = Rm[:, :2, :].reshape(n, 6).contiguous()
    d6_roma = Rm[:, :, :2].contiguous()  # roma's special_gramschmidt takes the (3, 2) column block
    cases = [
        ("matrix_to_axis_angle", "motion2avatar", rt.matrix_to_axis_angle, Rm),
        ("matrix_to_axis_angle", "motion2avatar-numpy", rt.matrix_to_axis_angle, Rm.numpy()),
        ("matrix_to_axis_angle", "roma", roma.rotmat_to_rotvec, Rm),
        ("matrix_to_axis_angle", "scipy", lambda m: Rotation.from_matrix(m).as_rotvec(), Rm.numpy()),
        ("rot6d_to_axis_angle", "motion2avatar", rt.rot6d_to_axis_angle, d6_rows),
        ("rot6d_to_axis_angle", "motion2avatar-numpy", rt.rot6d_to_axis_angle, d6_rows.numpy()),
        ("rot6d_to_axis_angle", "roma", lambda d: roma.rotmat_to_rotvec(roma.special_gramschmidt(d)), d6_roma),
    ]
    rates = {}
    for conversion, name, fn, arg in cases:
        r = rate(fn, arg, n, repeats=2 if name == "scipy" else 5)
        rates[conversion, name] = r
        print(json.dumps({"bench": "speed", "conversion": conversion, "impl": name, "dtype": "float32", "n": n,
                          "rotations_per_s": round(r), **meta}))
    for conversion in ("matrix_to_axis_angle", "rot6d_to_axis_angle"):
        print(json.dumps({"bench": "speedup_vs_roma", "conversion": conversion,
                          "torch_input": round(rates[conversion, "motion2avatar"] / rates[conversion, "roma"], 2),
                          "numpy_input": round(rates[conversion, "motion2avatar-numpy"] / rates[conversion, "roma"], 2)}))


if __name__ == "__main__":
    main()
