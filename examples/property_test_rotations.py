"""Property-test your own rotation pipeline with bridge.testing's strategies.

Copy this into your tests and put your own conversion where `my_pipeline` is. Run with
`python -m pytest examples/property_test_rotations.py` (needs `pip install 'motion2avatar[test]'`).
The strategies draw the inputs that break rotation code: angles near 0, near π and exactly π,
matrices that are not quite orthonormal, and 6D vectors as networks emit them.
"""

import numpy as np
from hypothesis import given, settings
from scipy.spatial.transform import Rotation

from bridge import axis_angle_to_matrix, matrix_to_axis_angle, rot6d_to_matrix
from bridge.testing import axis_angles, network_6d, non_orthonormal_matrices


def my_pipeline(aa: np.ndarray) -> np.ndarray:
    """Stand-in for yours: axis-angle -> matrix -> axis-angle, e.g. on the way to a file."""
    return matrix_to_axis_angle(axis_angle_to_matrix(aa))


def geodesic(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between the rotations of two axis-angle batches."""
    return (Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude()


@settings(max_examples=200, deadline=None)
@given(axis_angles())
def test_round_trip_keeps_the_rotation(aa):
    assert geodesic(my_pipeline(aa), aa).max() < 1e-12


@settings(max_examples=100, deadline=None)
@given(non_orthonormal_matrices())
def test_almost_rotations_give_the_nearest_rotation(M):
    want = Rotation.from_matrix(M).as_rotvec()
    assert geodesic(matrix_to_axis_angle(M), want).max() < 1e-7


@settings(max_examples=100, deadline=None)
@given(network_6d())
def test_network_outputs_become_rotations(d6):
    R = rot6d_to_matrix(d6)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
