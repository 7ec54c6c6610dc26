"""Properties of bridge.rotations: round trips, a float64 oracle, hard cases, batching, grads."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from bridge import rotations as rt

finite = st.floats(-10.0, 10.0, allow_nan=False, width=64)


def unit_axes(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def geodesic(Ra, Rb):
    """Angle of Ra^T Rb in float64, via scipy (atan2-based, accurate at 0 and pi)."""
    return (Rotation.from_matrix(np.asarray(Ra, np.float64)).inv()
            * Rotation.from_matrix(np.asarray(Rb, np.float64))).magnitude()


def hard_set(rng, n):
    """A quarter each: near 0, near pi, exactly pi, generic; as exact float64 matrices."""
    small = unit_axes(rng, n) * 10 ** rng.uniform(-9, -3, (n, 1))
    nearpi = unit_axes(rng, n) * (math.pi - 10 ** rng.uniform(-9, -3, (n, 1)))
    ax = unit_axes(rng, n)
    exact_pi = 2 * ax[:, :, None] * ax[:, None, :] - np.eye(3)
    generic = Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
    return np.concatenate([
        Rotation.from_rotvec(small).as_matrix(),
        Rotation.from_rotvec(nearpi).as_matrix(),
        exact_pi,
        generic,
    ])


# --- oracle agreement -----------------------------------------------------------------------


def test_float64_matches_scipy_on_hard_set():
    R = hard_set(np.random.default_rng(0), 2000)
    aa = rt.matrix_to_axis_angle(R)
    assert geodesic(R, Rotation.from_rotvec(aa).as_matrix()).max() < 4e-15
    for grad in (False, True):  # torch tensors, with and without autograd, as exact as numpy
        aa_t = rt.matrix_to_axis_angle(torch.from_numpy(R).requires_grad_(grad)).detach().numpy()
        assert geodesic(R, Rotation.from_rotvec(aa_t).as_matrix()).max() < 4e-15
    q = rt.matrix_to_quat(R)
    assert geodesic(R, Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()).max() < 4e-15
    # quaternion and rotation vector agree with scipy's up to the q ~ -q sign
    q_ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    dots = np.abs((q * q_ref).sum(-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-14)


def test_float32_error_bound_on_hard_set():
    R = hard_set(np.random.default_rng(1), 4000)
    aa = rt.matrix_to_axis_angle(R.astype(np.float32))
    assert aa.dtype == np.float32
    err = geodesic(R, Rotation.from_rotvec(aa.astype(np.float64)).as_matrix())
    assert err.max() < 2.5e-7  # float32 rounding of the output is ~1.2e-7 at angles near pi


def test_axis_angle_to_matrix_matches_scipy():
    aa = np.random.default_rng(2).normal(size=(500, 3)) * 2
    np.testing.assert_allclose(rt.axis_angle_to_matrix(aa), Rotation.from_rotvec(aa).as_matrix(), atol=1e-15)


def test_quat_to_matrix_matches_scipy_and_normalises():
    q = np.random.default_rng(3).normal(size=(500, 4))  # deliberately not unit
    np.testing.assert_allclose(rt.quat_to_matrix(q), Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix(), atol=1e-14)


# --- round trips (hypothesis) ---------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (4,), elements=finite).filter(lambda v: np.linalg.norm(v) > 1e-3))
def test_quat_matrix_quat_round_trip(q):
    q = q / np.linalg.norm(q)
    q2 = rt.matrix_to_quat(rt.quat_to_matrix(q))
    assert q2[0] >= 0
    assert abs(abs(q2 @ q) - 1.0) < 1e-14  # the same rotation, up to the q ~ -q sign
    if q[0] > 1e-12:
        np.testing.assert_allclose(q2, q, atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (3,), elements=st.floats(-3.0, 3.0, width=64)))
def test_axis_angle_round_trip(aa):
    assume_angle = np.linalg.norm(aa)
    back = rt.matrix_to_axis_angle(rt.axis_angle_to_matrix(aa))
    angle = np.linalg.norm(back)
    assert 0.0 <= angle <= math.pi + 1e-15
    if assume_angle < math.pi - 1e-6:
        np.testing.assert_allclose(back, aa, atol=1e-14, rtol=1e-13)
    else:  # beyond the cut the same rotation is represented with the angle in [0, pi]
        assert geodesic(rt.axis_angle_to_matrix(back), rt.axis_angle_to_matrix(aa)) < 1e-14


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (6,), elements=finite), st.sampled_from(["rows", "columns"]))
def test_rot6d_round_trip_and_orthonormality(d6, convention):
    R = rt.rot6d_to_matrix(d6, convention)
    assert np.isfinite(R).all()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(R) - 1) < 1e-14
    d6b = rt.matrix_to_rot6d(R, convention)
    np.testing.assert_allclose(rt.rot6d_to_matrix(d6b, convention), R, atol=4e-15)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, (4,), elements=finite).filter(lambda v: np.linalg.norm(v) > 1e-3))
def test_quat_axis_angle_round_trip_keeps_sign_convention(q):
    q = q / np.linalg.norm(q)
    back = rt.axis_angle_to_quat(rt.quat_to_axis_angle(q))
    assert back[0] >= 0
    assert abs(abs(back @ q) - 1) < 1e-13


# --- hard cases -----------------------------------------------------------------------------


def test_exact_pi_keeps_axis():
    rng = np.random.default_rng(4)
    ax = unit_axes(rng, 1000)
    R = 2 * ax[:, :, None] * ax[:, None, :] - np.eye(3)
    aa = rt.matrix_to_axis_angle(R)
    np.testing.assert_allclose(np.linalg.norm(aa, axis=1), math.pi, atol=1e-15)
    np.testing.assert_allclose(np.abs((aa / math.pi * ax).sum(1)), 1.0, atol=1e-15)
    q = rt.matrix_to_quat(R)
    np.testing.assert_allclose(q[:, 0], 0.0, atol=1e-16)
    np.testing.assert_allclose(np.abs((q[:, 1:] * ax).sum(1)), 1.0, atol=1e-15)
    # axis-aligned half turns, where the trace is exactly -1 and two diagonal entries tie
    for i in range(3):
        e = np.eye(3)[i]
        aa = rt.matrix_to_axis_angle(2 * np.outer(e, e) - np.eye(3))
        np.testing.assert_allclose(np.abs(aa), math.pi * e, atol=1e-15)


# Both sides of the two series thresholds (|aa| = 1e-3 for axis-angle -> quaternion,
# |v| / w = 1e-3, i.e. ~2e-3 rad, for quaternion -> axis-angle), near pi, and tiny angles.
@pytest.mark.parametrize("angle", [math.pi - 1e-7, math.pi - 1e-12, 2.01e-3, 1.99e-3, 1.01e-3, 0.99e-3, 1e-9, 1e-300])
def test_near_pi_and_tiny_angles_are_exact(angle):
    ax = unit_axes(np.random.default_rng(5), 200)
    aa = ax * angle
    back = rt.matrix_to_axis_angle(rt.axis_angle_to_matrix(aa))

    def rel_err(a):
        return (np.linalg.norm(a - aa, axis=-1) / angle).max()

    # near pi the matrix itself holds the angle only to ~1e-16 / (pi - angle)
    assert rel_err(back) < (2e-9 if angle > 3 else 2e-15)
    q = rt.axis_angle_to_quat(aa)
    q_ref = Rotation.from_rotvec(aa).as_quat()[:, [3, 0, 1, 2]]
    assert rel_err(rt.quat_to_axis_angle(q_ref)) < 1e-15
    assert (np.linalg.norm(q[:, 1:] - q_ref[:, 1:], axis=-1) / np.sin(angle / 2)).max() < 1e-15
    np.testing.assert_allclose(q[:, 0], q_ref[:, 0], rtol=1e-16, atol=1e-16)


def test_identity():
    assert (rt.matrix_to_axis_angle(np.eye(3)) == 0).all()
    np.testing.assert_array_equal(rt.matrix_to_quat(np.eye(3)), [1, 0, 0, 0])
    np.testing.assert_array_equal(rt.axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(rt.quat_to_axis_angle(np.zeros(4)), np.zeros(3))
    np.testing.assert_array_equal(rt.quat_to_matrix(np.zeros(4)), np.eye(3))


def test_angles_beyond_pi_are_wrapped():
    aa = np.array([0.0, 0.0, 1.5 * math.pi])
    q = rt.axis_angle_to_quat(aa)
    assert q[0] >= 0
    back = rt.quat_to_axis_angle(q)
    np.testing.assert_allclose(back, [0, 0, -0.5 * math.pi], atol=1e-15)


def test_degenerate_rot6d_fallbacks():
    cases = np.array([
        [0, 0, 0, 0, 1, 0],      # zero first vector -> +X, then a2 orthogonalised
        [0, 0, 0, 0, 0, 0],      # everything zero -> identity
        [0, 0, 2, 0, 0, 5],      # parallel
        [1, 1, 1, -2, -2, -2],   # anti-parallel
        [3, 0, 0, 0, 0, 0],      # zero second vector
        [1e-20, 0, 0, 0, 1, 0],  # below the zero-norm threshold
    ], dtype=np.float64)
    for convention in ("rows", "columns"):
        R = rt.rot6d_to_matrix(cases, convention)
        assert np.isfinite(R).all()
        np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-15)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-15)
    R = rt.rot6d_to_matrix(cases)
    np.testing.assert_array_equal(R[0], np.eye(3))
    np.testing.assert_array_equal(R[1], np.eye(3))
    np.testing.assert_allclose(R[2][0], [0, 0, 1])  # first row keeps the first vector
    np.testing.assert_allclose(R[2][1], [1, 0, 0])  # +X is least aligned with +Z (tie -> lowest)


def test_non_orthonormal_matrix_gives_nearby_unit_quaternion():
    rng = np.random.default_rng(6)
    R = Rotation.random(300, random_state=6).as_matrix()
    noisy = R + 1e-4 * rng.normal(size=R.shape)
    q = rt.matrix_to_quat(noisy)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    assert geodesic(R, rt.quat_to_matrix(q)).max() < 1e-3


def test_nan_propagates_without_raising():
    R = np.eye(3)[None].repeat(2, 0)
    R[1, 0, 0] = np.nan
    aa = rt.matrix_to_axis_angle(R)
    assert np.isfinite(aa[0]).all() and np.isnan(aa[1]).any()
    assert np.isnan(rt.rot6d_to_matrix(np.full(6, np.nan))).any()
    assert np.isnan(rt.axis_angle_to_quat(np.array([np.inf, 0, 0]))).any()


# --- conventions ----------------------------------------------------------------------------


def test_rot6d_conventions():
    R = Rotation.random(50, random_state=7).as_matrix()
    rows = rt.matrix_to_rot6d(R)
    np.testing.assert_array_equal(rows, R[:, :2, :].reshape(-1, 6))  # MDM / pytorch3d
    cols = rt.matrix_to_rot6d(R, convention="columns")
    np.testing.assert_array_equal(cols, np.concatenate([R[:, :, 0], R[:, :, 1]], -1))  # Zhou et al.
    # rows of R are the columns of R^T
    np.testing.assert_array_equal(cols, rt.matrix_to_rot6d(np.swapaxes(R, 1, 2), "rows"))
    d6 = np.random.default_rng(8).normal(size=(50, 6))
    np.testing.assert_allclose(rt.rot6d_to_matrix(d6, "columns"),
                               np.swapaxes(rt.rot6d_to_matrix(d6, "rows"), 1, 2), atol=1e-15)
    aa = rt.matrix_to_axis_angle(R)
    np.testing.assert_allclose(rt.rot6d_to_axis_angle(cols, "columns"), aa, atol=1e-14)
    np.testing.assert_allclose(rt.axis_angle_to_rot6d(aa, "columns"), cols, atol=1e-15)
    with pytest.raises(ValueError, match="convention"):
        rt.rot6d_to_matrix(d6, "cols")


def test_quaternion_order_is_wxyz():
    # 90 degrees about +Z
    q = rt.axis_angle_to_quat(np.array([0, 0, math.pi / 2]))
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-16)
    R = rt.quat_to_matrix(q)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)


# --- batching, kinds, dtypes ----------------------------------------------------------------


FUNCS = [
    (rt.rot6d_to_matrix, (6,)), (rt.matrix_to_rot6d, (3, 3)), (rt.matrix_to_quat, (3, 3)),
    (rt.quat_to_matrix, (4,)), (rt.quat_to_axis_angle, (4,)), (rt.axis_angle_to_quat, (3,)),
    (rt.matrix_to_axis_angle, (3, 3)), (rt.axis_angle_to_matrix, (3,)),
    (rt.rot6d_to_axis_angle, (6,)), (rt.axis_angle_to_rot6d, (3,)),
]
OUT = {rt.rot6d_to_matrix: (3, 3), rt.matrix_to_rot6d: (6,), rt.matrix_to_quat: (4,),
       rt.quat_to_matrix: (3, 3), rt.quat_to_axis_angle: (3,), rt.axis_angle_to_quat: (4,),
       rt.matrix_to_axis_angle: (3,), rt.axis_angle_to_matrix: (3, 3),
       rt.rot6d_to_axis_angle: (3,), rt.axis_angle_to_rot6d: (6,)}


def sample_input(shape, batch, rng):
    if shape == (3, 3):
        return Rotation.random(max(math.prod(batch), 1), random_state=0).as_matrix()[: math.prod(batch)].reshape(*batch, 3, 3)
    return rng.normal(size=(*batch, *shape))


@pytest.mark.parametrize("fn,shape", FUNCS, ids=lambda v: getattr(v, "__name__", ""))
@pytest.mark.parametrize("batch", [(), (0,), (7,), (2, 0, 3), (2, 1, 3, 1, 2)])
def test_batch_shapes_kinds_and_dtypes(fn, shape, batch):
    x = sample_input(shape, batch, np.random.default_rng(9))
    ref = fn(x)
    assert isinstance(ref, np.ndarray) and ref.dtype == np.float64
    assert ref.shape == (*batch, *OUT[fn])
    flat = fn(x.reshape(-1, *shape)).reshape(ref.shape)
    np.testing.assert_array_equal(ref, flat)  # batch layout does not change results
    for dtype in (np.float32, np.float64):
        out_np = fn(x.astype(dtype))
        out_t = fn(torch.from_numpy(x.astype(dtype)))
        assert out_np.dtype == dtype and out_t.dtype == getattr(torch, np.dtype(dtype).name)
        assert isinstance(out_t, torch.Tensor) and out_t.device == torch.device("cpu")
        # numpy/torch parity: the same arithmetic, whose sin, atan2 and rsqrt may differ in the
        # last place of float64 (and so, rarely, round a float32 the other way)
        eps = np.finfo(dtype).eps
        np.testing.assert_allclose(out_t.numpy(), out_np, rtol=2 * eps, atol=2 * eps)


def test_large_batch_is_chunked_consistently():
    R = Rotation.random(rt._CHUNK * 2 + 5, random_state=10).as_matrix()
    aa = rt.matrix_to_axis_angle(R)
    np.testing.assert_array_equal(aa[-5:], rt.matrix_to_axis_angle(R[-5:]))


def test_large_numpy_batches_through_torch_take_any_layout_and_agree_with_numpy():
    """With torch loaded, large numpy batches are computed by torch (for its threads): any
    memory layout, read-only arrays included, and the numpy path's values to rounding."""
    R = np.swapaxes(Rotation.random(rt._CHUNK // 4, random_state=3).as_matrix(), -1, -2)  # not C-contiguous
    frozen = R.copy()
    frozen.setflags(write=False)
    a, b = rt.matrix_to_axis_angle(R), rt.matrix_to_axis_angle(frozen)
    assert isinstance(a, np.ndarray) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    small = rt.matrix_to_axis_angle(np.ascontiguousarray(R[:100]))  # below the size: numpy's own
    np.testing.assert_allclose(a[:100], small, rtol=0, atol=2e-15)


def test_bad_inputs_name_argument():
    with pytest.raises(ValueError, match=r"matrix_to_quat: R: expected shape \(\.\.\., 3, 3\), got \(4, 3\)"):
        rt.matrix_to_quat(np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"d6"):
        rt.rot6d_to_matrix(np.zeros(5))
    with pytest.raises(TypeError, match="floating"):
        rt.axis_angle_to_matrix(np.zeros(3, dtype=np.int64))
    with pytest.raises(TypeError, match="floating"):
        rt.axis_angle_to_matrix(torch.zeros(3, dtype=torch.int32))


def test_read_only_and_list_inputs():
    x = np.zeros((2, 3))
    x.setflags(write=False)
    np.testing.assert_array_equal(rt.axis_angle_to_matrix(x), np.broadcast_to(np.eye(3), (2, 3, 3)))
    np.testing.assert_array_equal(rt.axis_angle_to_quat([0.0, 0.0, 0.0]), [1, 0, 0, 0])


# --- gradients ------------------------------------------------------------------------------


def _grad_inputs(shape, where: str, rng):
    """float64 inputs of a conversion: "random" ones, or "near" its singular and branch points
    (angles of 1e-4 rad and pi - 1e-3, matrices off SO(3), nearly parallel or short 6D
    vectors, quaternions of small norm)."""
    n = 6
    if shape == (3, 3):
        if where == "random":
            aa = unit_axes(rng, n) * rng.uniform(0.1, 2.5, (n, 1))
            return Rotation.from_rotvec(aa).as_matrix()
        angles = np.array([1e-4, 1e-4, math.pi - 1e-3, math.pi - 1e-3, 1.0, 2.0])[:, None]
        R = Rotation.from_rotvec(unit_axes(rng, n) * angles).as_matrix()
        R[4:] += 0.05 * rng.normal(size=(2, 3, 3))  # off SO(3): a network's output
        return R
    if shape == (3,):
        norms = rng.uniform(0.1, 2.5, (n, 1)) if where == "random" else np.array(
            [1e-4, 1e-3, math.pi - 1e-3, math.pi - 1e-2, 1e-4, 2.0])[:, None]
        return unit_axes(rng, n) * norms
    if shape == (4,):
        q = rng.normal(size=(n, 4))
        q[:, 0] = np.abs(q[:, 0]) + 0.5  # away from w = 0, where the sign convention flips
        return q if where == "random" else q * np.array([1e-3, 1e-2, 1.0, 1.0, 10.0, 1e-3])[:, None]
    d6 = rng.normal(size=(n, 6))
    if where == "near":
        d6[:3, 3:] = d6[:3, :3] + 1e-3 * rng.normal(size=(3, 3))  # nearly parallel
        d6[3:, :3] *= 1e-3  # a short first vector
    return d6


@pytest.mark.parametrize("where", ["random", "near"])
@pytest.mark.parametrize("fn,shape", FUNCS, ids=lambda v: getattr(v, "__name__", ""))
def test_gradcheck_float64(fn, shape, where):
    """Autograd's gradient is the derivative of what the function computes, in every direction:
    finite differences of matrices step off SO(3), where the nearest rotation is taken, and
    the gradient at a rotation must be that projection's derivative too (kornia's gradcheck of
    its rotation_matrix_to_axis_angle at 4 random rotations, pointed at ours, failed on that)."""
    x = torch.from_numpy(_grad_inputs(shape, where, np.random.default_rng(11))).requires_grad_(True)
    assert torch.autograd.gradcheck(fn, (x,), eps=1e-7, atol=1e-6, rtol=1e-5)


def test_kornia_style_gradcheck_at_rotations():
    """kornia's test: 4 random rotation matrices, float64, default tolerances."""
    R = torch.from_numpy(Rotation.random(4, random_state=2).as_matrix()).requires_grad_(True)
    assert torch.autograd.gradcheck(rt.matrix_to_axis_angle, (R,))
    assert torch.autograd.gradcheck(rt.matrix_to_quat, (R,))


@pytest.mark.parametrize("scale", [0.0, 1e-12, 1e-6, 1e-4])
def test_gradients_finite_at_identity_and_small_angles(scale):
    rng = np.random.default_rng(12)
    aa = torch.from_numpy(unit_axes(rng, 4) * scale).requires_grad_(True)
    for f in (rt.axis_angle_to_matrix, rt.axis_angle_to_quat, rt.axis_angle_to_rot6d):
        (g,) = torch.autograd.grad(f(aa).sum(), aa)
        assert torch.isfinite(g).all()
    R = torch.from_numpy(Rotation.from_rotvec(aa.detach().numpy()).as_matrix()).requires_grad_(True)
    (g,) = torch.autograd.grad(rt.matrix_to_axis_angle(R).square().sum() + rt.matrix_to_axis_angle(R).sum(), R)
    assert torch.isfinite(g).all()
    q = torch.tensor([[1.0, 0, 0, 0], [1.0, 1e-9, 0, 0]], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(rt.quat_to_axis_angle(q).sum(), q)
    assert torch.isfinite(g).all()
    # d aa / d v at the identity is 2 I (aa ~ 2 v for small angles)
    torch.testing.assert_close(g[0], torch.tensor([0.0, 2, 2, 2], dtype=torch.float64))


def test_gradient_of_axis_angle_through_matrix_is_identity_at_zero():
    aa = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    J = torch.autograd.functional.jacobian(lambda a: rt.matrix_to_axis_angle(rt.axis_angle_to_matrix(a)), aa)
    torch.testing.assert_close(J, torch.eye(3, dtype=torch.float64))


def test_degenerate_rot6d_gradients_are_finite():
    d6 = torch.tensor([[0.0, 0, 0, 0, 1, 0], [0, 0, 2, 0, 0, 5], [0, 0, 0, 0, 0, 0]],
                      dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(rt.rot6d_to_matrix(d6).sum(), d6)
    assert torch.isfinite(g).all()


# --- matrices that are not rotations --------------------------------------------------------


def _scipy_rotvec(M):
    return Rotation.from_matrix(M).as_rotvec()


@pytest.mark.parametrize("name", ["half_scaled", "shear", "rounded_7_digits", "noisy_float32"])
def test_non_orthonormal_matrices_give_the_nearest_rotation(name):
    """What networks and file exports emit: the nearest rotation, as scipy's from_matrix."""
    rng = np.random.default_rng(5)
    R = Rotation.from_rotvec(unit_axes(rng, 64) * rng.uniform(0, np.pi, (64, 1))).as_matrix()
    M = {"half_scaled": 0.5 * Rotation.from_euler("z", 90, degrees=True).as_matrix()[None],
         "shear": np.array([[[1.0, 0.4, 0.1], [0.0, 1.0, -0.3], [0.0, 0.0, 1.0]]]) @ R,
         "rounded_7_digits": np.round(R, 7),
         "noisy_float32": (R + 1e-3 * rng.normal(size=R.shape)).astype(np.float32)}[name]
    want = Rotation.from_rotvec(_scipy_rotvec(M.astype(np.float64)))
    got = Rotation.from_rotvec(rt.matrix_to_axis_angle(M).astype(np.float64))
    q = rt.matrix_to_quat(M).astype(np.float64)
    tol = 1e-6 if M.dtype == np.float32 else 1e-7
    assert (want.inv() * got).magnitude().max() < tol
    assert (want.inv() * Rotation.from_quat(q[:, [1, 2, 3, 0]])).magnitude().max() < tol


def test_half_turns_take_scipys_sign():
    """At w = 0 the first non-zero of x, y, z is positive, whichever component is largest."""
    axes = np.array([[0.0, -0.6, 0.8], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [-0.36, 0.48, -0.8]])
    R = 2 * axes[:, :, None] * axes[:, None, :] - np.eye(3)
    q = rt.matrix_to_quat(R)
    ref = Rotation.from_matrix(R).as_quat(canonical=True)[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(q, ref, atol=1e-15)
    assert np.all(q[:, 0] == 0)


def test_reflections_and_the_zero_matrix_give_rotations_without_raising():
    out = rt.matrix_to_quat(np.stack([np.diag([1.0, 1.0, -1.0]), np.zeros((3, 3)), -np.eye(3)]))
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(out[1], [1, 0, 0, 0])
