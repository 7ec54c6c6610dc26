"""bridge.testing's strategies draw what they say, and the README's example property test runs."""

import importlib.util
from pathlib import Path

import numpy as np
from hypothesis import given, settings

from bridge.testing import axis_angles, network_6d, non_orthonormal_matrices, rotation_matrices

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "property_test_rotations.py"


@settings(max_examples=30, deadline=None)
@given(axis_angles(kinds=("exactly_pi",)), axis_angles(kinds=("near_zero",)), axis_angles(kinds=("near_pi",)))
def test_axis_angle_kinds(pi, small, near):
    assert np.allclose(np.linalg.norm(pi, axis=1), np.pi, rtol=0, atol=1e-15)
    assert (np.linalg.norm(small, axis=1) <= 1e-3).all()
    assert (np.abs(np.linalg.norm(near, axis=1) - np.pi) <= 1e-3).all()


@settings(max_examples=30, deadline=None)
@given(rotation_matrices(), non_orthonormal_matrices(), network_6d())
def test_matrix_and_6d_strategies(R, M, d6):
    eye = np.broadcast_to(np.eye(3), R.shape)
    assert np.abs(R @ R.transpose(0, 2, 1) - eye).max() < 1e-12
    assert M.shape[1:] == (3, 3) and np.isfinite(M).all() and (np.linalg.det(M) > 0).all()
    assert d6.shape[1:] == (6,)


def test_the_example_property_tests_pass():
    spec = importlib.util.spec_from_file_location("example_property_tests", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    tests = [getattr(mod, n) for n in dir(mod) if n.startswith("test_")]
    assert len(tests) == 3
    for t in tests:
        t()
