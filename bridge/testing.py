"""Hypothesis strategies for property-testing code that handles rotations.

The inputs that break rotation code are rare under uniform sampling: angles near 0 (where
divisions by sin θ lose precision), near π and exactly π (where the axis flips sign and
arccos of the trace loses it), matrices that are not quite orthonormal (a network's output, a
file rounded to a few digits), and 6D vectors as networks emit them (unnormalised, nearly
parallel halves). These strategies draw them on purpose, so that your own pipeline's round
trips can be tested the way `bridge.rotations` is (`examples/property_test_rotations.py`).

Every strategy draws float64 numpy arrays of shape (n, ...) with n from `batch` (default 1-16):
axis-angle (n, 3), rotation matrices (n, 3, 3), 6D vectors (n, 6). Needs `hypothesis`
(`pip install 'motion2avatar[test]'`).
"""

from __future__ import annotations

import numpy as np

try:
    from hypothesis import strategies as st
except ImportError as e:  # a clear word rather than a bare ImportError inside a user's test run
    raise ImportError("bridge.testing needs hypothesis: pip install 'motion2avatar[test]'") from e

__all__ = ["axis_angles", "rotation_matrices", "non_orthonormal_matrices", "network_6d", "KINDS"]

KINDS = ("generic", "near_zero", "near_pi", "exactly_pi", "zero")


def _axes(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _angles(rng: np.random.Generator, kind: str, n: int) -> np.ndarray:
    if kind == "generic":
        return rng.uniform(0.0, np.pi, n)
    if kind == "near_zero":  # 1e-12 .. 1e-3 rad
        return 10.0 ** rng.uniform(-12, -3, n)
    if kind == "near_pi":
        return np.pi - 10.0 ** rng.uniform(-12, -3, n)
    if kind == "exactly_pi":
        return np.full(n, np.pi)
    return np.zeros(n)


@st.composite
def axis_angles(draw, kinds=KINDS, batch=(1, 16)):
    """Axis-angle vectors (n, 3), angle in [0, π], each batch of one kind from `kinds`:
    'generic', 'near_zero', 'near_pi', 'exactly_pi' or 'zero'."""
    kind = draw(st.sampled_from(kinds))
    n = draw(st.integers(*batch))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return _axes(rng, n) * _angles(rng, kind, n)[:, None]


def _matrices(aa: np.ndarray) -> np.ndarray:
    """Rodrigues in float64 (independent of the code under test)."""
    theta = np.linalg.norm(aa, axis=1)
    k = aa / np.where(theta > 0, theta, 1.0)[:, None]
    K = np.zeros((len(aa), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + s * K + (1 - c) * K @ K


@st.composite
def rotation_matrices(draw, kinds=KINDS, batch=(1, 16)):
    """Rotation matrices (n, 3, 3), orthonormal to float64 rounding, of the kinds of `axis_angles`."""
    return _matrices(draw(axis_angles(kinds, batch)))


@st.composite
def non_orthonormal_matrices(draw, batch=(1, 16)):
    """Matrices near a rotation but not one: rotations with element noise of 1e-7 .. 1e-2, or
    rounded to 3-7 decimals (which may land on an exact rotation), or scaled by 0.5-2. The
    rotation they are nearest to is the answer a converter should give (scipy's
    `Rotation.from_matrix` gives it)."""
    R = draw(rotation_matrices(("generic", "near_pi", "near_zero"), batch))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    how = draw(st.sampled_from(("noise", "rounded", "scaled")))
    if how == "noise":
        return R + 10.0 ** rng.uniform(-7, -2) * rng.normal(size=R.shape)
    if how == "rounded":
        return np.round(R, draw(st.integers(3, 7)))
    return R * rng.uniform(0.5, 2.0, (len(R), 1, 1))


@st.composite
def network_6d(draw, batch=(1, 16)):
    """6D vectors (n, 6) as a network emits them: unnormalised halves of any scale (1e-3 .. 1e3),
    sometimes nearly parallel (1e-9 .. 1e-3 apart) or with one half near zero."""
    n = draw(st.integers(*batch))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    a = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-3, 3, (n, 1))
    b = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-3, 3, (n, 1))
    how = draw(st.sampled_from(("generic", "near_parallel", "small_half")))
    if how == "near_parallel":
        b = a * rng.uniform(0.1, 10, (n, 1)) + 10.0 ** rng.uniform(-9, -3, (n, 1)) * rng.normal(size=(n, 3))
    elif how == "small_half":
        b = b * 1e-9
    return np.concatenate([a, b], axis=1)
