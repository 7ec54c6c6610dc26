"""Robust conversions between 3D rotation representations.

Representations and conventions (shared by the whole project):

- rotation matrix ``R``: shape (..., 3, 3), acting on column vectors (``x' = R x``).
- quaternion ``q``: shape (..., 4), **w, x, y, z** order (gsplat, 3DGS .ply, pytorch3d).
  Outputs are unit quaternions with ``w >= 0``.
- axis-angle ``aa``: shape (..., 3), the rotation axis scaled by the angle in radians.
  Outputs have angles in [0, pi].
- 6D ``d6``: shape (..., 6), two of the three basis vectors of ``R``
  (Zhou et al., "On the Continuity of Rotation Representations in Neural Networks", CVPR 2019).
  ``convention="rows"`` (default) is the first two rows of ``R``, ``[R[0, :], R[1, :]]``
  (MDM, pytorch3d's ``matrix_to_rotation_6d``); ``convention="columns"`` is the first two
  columns, ``[R[:, 0], R[:, 1]]`` (Zhou et al.'s code, roma's ``special_gramschmidt``).
  The two are related by transposition: rows of ``R`` are the columns of ``R.T``.

Every public function accepts a numpy array or a torch tensor with any leading batch shape
(including empty batches and no batch at all) and returns the same kind, floating dtype and
device. The arithmetic is done once, in float64 whatever the input dtype, so a float32
result is the correctly-rounded image of the float64 one: in torch for tensors (which keep
their autograd graph), in numpy for arrays, so that reading and converting motions never needs
`import torch` (2 s of a short command's start-up). The core is written once against a small
table of operations (`_TorchOps`, `_NumpyOps`). Large numpy batches go through torch when a
program has imported it already, for its threads; the two agree to the last place of float64. Non-finite inputs give NaN outputs (no exception): validation of user data
belongs to the readers that produce these arrays.
"""

from __future__ import annotations

import math
import sys
from functools import partial

import numpy as np

__all__ = [
    "rot6d_to_matrix",
    "matrix_to_rot6d",
    "matrix_to_quat",
    "quat_to_matrix",
    "quat_to_axis_angle",
    "axis_angle_to_quat",
    "matrix_to_axis_angle",
    "axis_angle_to_matrix",
    "rot6d_to_axis_angle",
    "axis_angle_to_rot6d",
]

# Below these squared magnitudes the closed forms are replaced by Taylor series. With float64
# arithmetic the first omitted series term is below 1e-19 relative there, and the closed forms
# lose no accuracy above them.
_SERIES_ANGLE2 = 1e-6
# A 6D vector shorter than this is treated as zero; a second vector whose component
# orthogonal to the first is shorter than _PARALLEL times its length is treated as parallel.
_ZERO_NORM = 1e-12
_PARALLEL = 1e-9
# Rotations converted per chunk (see _apply): the many float64 temporaries of a chunk stay in
# cache. Measured on 1M rotations (benchmarks/rotations.py): torch's threads do best with 2^16,
# numpy alone with 2^15 (2^17 costs each a fifth to a third of its speed).
_CHUNK = 1 << 16
_NUMPY_CHUNK = 1 << 15
# Numpy batches of at least this many numbers go through torch when it is loaded.
_TORCH_ROUTE = 1 << 17


class _NumpyOps:
    """The operations the core mappings use, on numpy float64 arrays."""

    where, sqrt, sin, cos, atan2 = np.where, np.sqrt, np.sin, np.cos, np.arctan2
    stack, cat, ones_like, empty_like, mul, maximum = (np.stack, np.concatenate, np.ones_like, np.empty_like,
                                                       np.multiply, np.maximum)
    eigh = staticmethod(np.linalg.eigh)

    @staticmethod
    def rsqrt(x):
        return 1.0 / np.sqrt(x)

    @staticmethod
    def addmul_(acc, a, b):
        acc += a * b
        return acc

    @staticmethod
    def detach(x):
        return x

    @staticmethod
    def abs_(x):
        return np.abs(x, out=x)

    @staticmethod
    def like(mask, x):
        return mask.astype(x.dtype)

    @staticmethod
    def put(x, mask, values):
        x = x.copy()
        x[mask] = values
        return x


class _TorchOps:
    """The same operations on torch float64 tensors, differentiable (built on first use)."""

    def __init__(self):
        import torch

        self.torch = torch
        for name in ("where", "sqrt", "rsqrt", "sin", "cos", "atan2", "stack", "cat", "ones_like", "empty_like",
                     "mul", "maximum"):
            setattr(self, name, getattr(torch, name))
        self.eigh = torch.linalg.eigh

    @staticmethod
    def addmul_(acc, a, b):
        return acc.addcmul_(a, b)

    @staticmethod
    def detach(x):
        return x.detach()

    @staticmethod
    def abs_(x):
        return x.abs_()

    @staticmethod
    def like(mask, x):
        return mask.to(x)

    @staticmethod
    def put(x, mask, values):
        return x.index_put((mask,), values)


_NUMPY = _NumpyOps  # a namespace: its functions are looked up on the class, never bound
_torch_ops = None


def is_tensor(x) -> bool:
    """Whether x is a torch tensor, without importing torch: a tensor exists only once a
    program has imported it (bridge's modules use this to stay numpy-only for numpy input)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def _ops_for_torch():
    global _torch_ops
    if _torch_ops is None:
        _torch_ops = _TorchOps()
    return _torch_ops


def _apply(fn, x, name: str, in_shape: tuple[int, ...]):
    """Run a core mapping on any batch of ``x`` and restore batch shape, kind, dtype, device.

    The core ``fn(comps, xp)`` sees structure-of-arrays data: a list of the input's scalar
    components (row-major within ``in_shape``), each a contiguous float64 array of shape (N,)
    of the input's kind, and the operations ``xp`` for that kind; it returns the output's
    components the same way. Element-wise kernels run several times faster on contiguous
    components than on interleaved (N, 9) views.
    """
    if not is_tensor(x) and "torch" in sys.modules and np.size(x) >= _TORCH_ROUTE:
        # torch, once loaded, runs the element-wise kernels on every core: 1.7-2x numpy's speed
        # on a million rotations (benchmarks/rotations.py); never imported for this alone
        torch = sys.modules["torch"]
        a = np.asarray(x)
        if np.issubdtype(a.dtype, np.floating) and a.dtype.isnative and a.dtype != np.float16:
            b = np.ascontiguousarray(a)
            return _apply(fn, torch.from_numpy(b if b.flags.writeable else b.copy()), name, in_shape).numpy()
    if is_tensor(x):
        xp = _ops_for_torch()
        if not x.is_floating_point():
            raise TypeError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
        f64 = xp.torch.float64

        def column(block, i):
            return block[:, i].to(f64).contiguous()

        def join(comps):
            return xp.torch.stack([c.to(x.dtype) for c in comps], -1)
    else:
        xp = _NUMPY
        x = np.asarray(x)
        if not np.issubdtype(x.dtype, np.floating):
            raise TypeError(f"{name}: expected a floating-point array, got dtype {x.dtype}")

        def column(block, i):
            return np.ascontiguousarray(block[:, i], dtype=np.float64)

        def join(comps):
            return np.stack(comps, -1).astype(x.dtype, copy=False)
    k = len(in_shape)
    if x.ndim < k or tuple(x.shape[x.ndim - k:]) != in_shape:
        expected = ", ".join(["..."] + [str(s) for s in in_shape])
        raise ValueError(f"{name}: expected shape ({expected}), got {tuple(x.shape)}")
    batch = tuple(x.shape[: x.ndim - k])
    n = math.prod(batch)
    flat = x.reshape(n, math.prod(in_shape))
    # Chunks keep the many float64 temporaries in cache and let the allocator recycle them;
    # on 1M rotations this is ~2x faster than one pass over the whole batch.
    parts = []
    chunk = _NUMPY_CHUNK if xp is _NUMPY else _CHUNK
    for s in range(0, max(n, 1), chunk):
        block = flat[s : s + chunk]
        with np.errstate(all="ignore"):  # NaN in, NaN out; unused branches may divide by zero
            out_comps, out_shape = fn([column(block, i) for i in range(flat.shape[1])], xp)
        parts.append(join(out_comps))
    out = parts[0] if len(parts) == 1 else xp.cat(parts)
    return out.reshape(*batch, *out_shape)


def _check_convention(convention: str) -> bool:
    if convention not in ("rows", "columns"):
        raise ValueError(f"convention: expected 'rows' or 'columns', got {convention!r}")
    return convention == "rows"


# ---------------------------------------------------------------------------------------------
# Core mappings on lists of float64 component tensors of shape (N,).


def _safe_sqrt(x2, use, xp):
    """sqrt(x2) where ``use``, 1 elsewhere: keeps gradients finite on the unused branch."""
    return xp.sqrt(xp.where(use, x2, xp.ones_like(x2)))


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _gram_schmidt(c, xp, rows: bool):
    a1, a2 = c[:3], c[3:]
    # 1. First basis vector; a zero first vector falls back to +X.
    n1sq = _dot(a1, a1)
    zero1 = n1sq <= _ZERO_NORM**2
    inv1 = 1.0 / _safe_sqrt(n1sq, ~zero1, xp)
    b1 = [xp.where(zero1, float(i == 0), a * inv1) for i, a in enumerate(a1)]
    # 2. Second vector orthogonalised against b1; when nothing is left (a2 zero or parallel to
    #    b1) use the world axis least aligned with b1, so the residual has norm >= sqrt(2/3).
    d = _dot(b1, a2)
    r = [a - d * b for a, b in zip(a2, b1)]
    rsq, a2sq = _dot(r, r), _dot(a2, a2)
    degenerate = (rsq <= (_PARALLEL**2) * a2sq) | (a2sq <= _ZERO_NORM**2)
    if bool(degenerate.any()):
        ax = xp.stack([abs(xp.detach(b)) for b in b1], -1).argmin(-1)
        e = [xp.like(ax == i, rsq) for i in range(3)]
        de = _dot(b1, e)
        r = [xp.where(degenerate, ei - de * b, ri) for ei, b, ri in zip(e, b1, r)]
    # A second projection removes what cancellation left along b1 when a2 is nearly parallel
    # to it ("twice is enough", Kahan-Parlett): orthogonality is then exact to rounding.
    d = _dot(b1, r)
    r = [ri - d * b for ri, b in zip(r, b1)]
    inv2 = xp.rsqrt(_dot(r, r))
    b2 = [ri * inv2 for ri in r]
    # 3. Third vector completes a right-handed frame.
    b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]]
    if rows:
        return b1 + b2 + b3, (3, 3)
    return [b[i] for i in range(3) for b in (b1, b2, b3)], (3, 3)


def _orthonormal_tol(x) -> float:
    """The departure from orthonormality (max |RᵀR − I|) below which a matrix is taken as a
    rotation given to its dtype's precision: a few units in the last place of float32, or of a
    float64 that was computed, not rounded to a few digits."""
    dtype = x.dtype if is_tensor(x) else np.asarray(x).dtype
    return 1e-12 if str(dtype) in ("torch.float64", "float64") else 1e-6


def _nearest_rotation_quat(m, xp):
    """Unit quaternions (N, 4), w, x, y, z, of the rotations nearest (Frobenius) to matrices
    given as 9 components (N,): the eigenvector of the largest eigenvalue of Bar-Itzhack's
    symmetric 4×4 matrix (Bar-Itzhack 2000, "New Method for Extracting the Quaternion from a
    Rotation Matrix"), which is the polar decomposition's rotation when det R > 0."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    K = xp.stack([
        xp.stack([m00 - m11 - m22, m10 + m01, m20 + m02, m21 - m12], -1),
        xp.stack([m10 + m01, m11 - m00 - m22, m21 + m12, m02 - m20], -1),
        xp.stack([m20 + m02, m21 + m12, m22 - m00 - m11, m10 - m01], -1),
        xp.stack([m21 - m12, m02 - m20, m10 - m01, m00 + m11 + m22], -1),
    ], -2) / 3.0
    v = xp.eigh(K)[1][..., -1]  # x, y, z, w
    return xp.cat([v[..., 3:], v[..., :3]], -1)


def _gram_departure(m, xp):
    """max |RᵀR − I| per matrix: the six distinct entries of the column Gram matrix, each
    accumulated in place (this check sits on the fast path: temporaries cost more than flops).
    A branch decision, not part of the value: no gradient flows through it."""
    cols = [[xp.detach(c) for c in col] for col in ((m[0], m[3], m[6]), (m[1], m[4], m[7]), (m[2], m[5], m[8]))]
    off, g = None, xp.empty_like(cols[0][0])
    for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
        a, b = cols[i], cols[j]
        xp.mul(a[0], b[0], out=g)
        xp.addmul_(xp.addmul_(g, a[1], b[1]), a[2], b[2])
        if i == j:
            g -= 1.0
        xp.abs_(g)
        if off is None:
            off, g = g, xp.empty_like(cols[0][0])
        else:
            xp.maximum(off, g, out=off)
    return off


def _polar_tangent(m, xp):
    """Matrices with the values of `m` (9 components) and, at an orthonormal matrix, the
    derivative of the polar projection onto SO(3): R + (M - R M^T R) / 2 with R = M held
    constant. The fast path (steps 1-2 of _matrix_to_quat) computes the quaternion of an
    orthonormal matrix, but its own derivative off SO(3) is not that of the projection the
    function applies to every other matrix; through this, autograd's gradient is the derivative
    of what the function computes, in every direction (dM - R dM^T R) / 2 = R skew(R^T dM)."""
    R = [xp.detach(c) for c in m]
    A = [sum(R[3 * i + k] * m[3 * j + k] for k in range(3)) for i in range(3) for j in range(3)]  # R M^T
    B = [sum(A[3 * i + k] * R[3 * k + j] for k in range(3)) for i in range(3) for j in range(3)]  # R M^T R
    return [r + 0.5 * (c - b) for r, c, b in zip(R, m, B)]


def _matrix_to_quat(m, xp, tol: float = 1e-12, check: bool = True):
    given = m
    if check and xp is not _NUMPY and xp.torch.is_grad_enabled() and any(c.requires_grad for c in m):
        m = _polar_tangent(m, xp)  # the same values; see there
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    # 1. The symmetric matrix 4 q q^T written with entries of R (Shepperd 1978; Markley 2008,
    #    "Unit Quaternion from Rotation Matrix"). Its diagonal is 4 w^2, 4 x^2, 4 y^2, 4 z^2.
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01
    xy, xz, yz = m01 + m10, m02 + m20, m12 + m21
    dw = 1.0 + m00 + m11 + m22
    dx = 1.0 + m00 - m11 - m22
    dy = 1.0 - m00 + m11 - m22
    dz = 1.0 - m00 - m11 + m22
    # 2. Row k equals 4 q_k q: take the row with the largest diagonal entry (largest |q_k|, the
    #    best-conditioned branch) and normalise it. No arccos, no division by a small number;
    #    for a non-orthonormal R this is a unit quaternion near the nearest rotation.
    use_w = (dw >= dx) & (dw >= dy) & (dw >= dz)
    use_x = ~use_w & (dx >= dy) & (dx >= dz)
    use_y = ~use_w & ~use_x & (dy >= dz)

    def pick(a, b, c, d):
        return xp.where(use_w, a, xp.where(use_x, b, xp.where(use_y, c, d)))

    q = [pick(dw, wx, wy, wz), pick(wx, dx, xy, xz), pick(wy, xy, dy, yz), pick(wz, xz, yz, dz)]
    # 3. A matrix that is not orthonormal to its precision (a network's output, a rounded file)
    #    is not a rotation, and step 2 would give one O(|RᵀR − I|) away from the nearest: take
    #    the nearest rotation's quaternion instead, for those matrices only.
    bad = _gram_departure(given, xp) > tol if check else None
    if check and bool(bad.any()):
        near = _nearest_rotation_quat([c[bad] for c in given], xp)
        q = [xp.put(qi, bad, near[:, i]) for i, qi in enumerate(q)]
    # 4. Normalise with the canonical sign folded in: w > 0, or at w = 0 (half turns) the first
    #    non-zero of x, y, z positive, as scipy does.
    w, x, y, z = q
    first = xp.where(x != 0, x, xp.where(y != 0, y, z))
    flip = (w < 0) | ((w == 0) & (first < 0))
    inv = xp.rsqrt(_dot(q[1:], q[1:]) + w * w)
    inv = xp.where(flip, -inv, inv)
    return [qi * inv for qi in q], (4,)


def _quat_to_matrix(q, xp):
    w, x, y, z = q
    n2 = w * w + x * x + y * y + z * z
    nonzero = n2 > 0
    # Non-unit quaternions are normalised by s = 2 / |q|^2; the zero quaternion gives identity.
    s = xp.where(nonzero, 2.0 / xp.where(nonzero, n2, 1.0), 0.0)
    xs, ys, zs = x * s, y * s, z * s
    wx, wy, wz = w * xs, w * ys, w * zs
    xx, xy, xz = x * xs, x * ys, x * zs
    yy, yz, zz = y * ys, y * zs, z * zs
    return [
        1.0 - (yy + zz), xy - wz, xz + wy,
        xy + wz, 1.0 - (xx + zz), yz - wx,
        xz - wy, yz + wx, 1.0 - (xx + yy),
    ], (3, 3)


def _quat_to_axis_angle(q, xp):
    w, x, y, z = q
    # 1. q and -q are the same rotation: with w >= 0 the angle 2 atan2(|v|, w) is in [0, pi].
    #    The zero quaternion is read as the identity.
    sign = xp.where(w < 0, -1.0, 1.0)
    w = xp.where((w == 0) & (x == 0) & (y == 0) & (z == 0), 1.0, w * sign)
    n2 = x * x + y * y + z * z
    # 2. aa = v * 2 atan2(|v|, w) / |v|, which is invariant to the scale of q. For small
    #    t = |v| / w use 2 atan(t) / (t w) = (2 / w) (1 - t^2/3 + t^4/5 - ...): atan2 stays
    #    accurate near pi (w -> 0), the series stays accurate and differentiable near 0.
    w2 = w * w
    small = n2 < _SERIES_ANGLE2 * w2
    n = _safe_sqrt(n2, ~small, xp)
    t2 = n2 / xp.where(small, w2, 1.0)
    series = (2.0 / xp.where(small, w, 1.0)) * (1.0 - t2 * (1.0 / 3.0) + t2 * t2 * 0.2)
    scale = xp.where(small, series, 2.0 * xp.atan2(n, w) / n) * sign
    return [x * scale, y * scale, z * scale], (3,)


def _axis_angle_to_quat(aa, xp):
    x, y, z = aa
    th2 = x * x + y * y + z * z
    small = th2 < _SERIES_ANGLE2
    th = _safe_sqrt(th2, ~small, xp)
    half = 0.5 * th
    # sin(th/2)/th and cos(th/2), with Taylor series near 0 to keep gradients finite there.
    k = xp.where(small, 0.5 - th2 / 48.0 + th2 * th2 / 3840.0, xp.sin(half) / th)
    w = xp.where(small, 1.0 - th2 / 8.0 + th2 * th2 / 384.0, xp.cos(half))
    # Angles beyond pi give w < 0: flip to the equivalent quaternion with w >= 0.
    k = xp.where(w < 0, -k, k)
    return [abs(w), x * k, y * k, z * k], (4,)


def _matrix_to_rot6d(m, xp, rows: bool):
    if rows:
        return m[:6], (6,)
    return [m[0], m[3], m[6], m[1], m[4], m[7]], (6,)


def _then(*fns):
    """Compose core mappings left to right."""
    def composed(c, xp):
        for f in fns:
            c, shape = f(c, xp)
        return c, shape
    return composed


# ---------------------------------------------------------------------------------------------
# Public API.


def rot6d_to_matrix(d6, convention: str = "rows"):
    """6D rotation (..., 6) -> rotation matrix (..., 3, 3), by Gram-Schmidt.

    ``convention="rows"``: ``d6 = [R[0, :], R[1, :]]`` (MDM, pytorch3d); ``"columns"``:
    ``d6 = [R[:, 0], R[:, 1]]`` (Zhou et al., roma). The first vector is normalised, the second
    is orthogonalised against it and normalised, the third is their cross product.

    Degenerate inputs give a well-defined rotation, never NaN:
    - a first vector with norm below 1e-12 is replaced by +X;
    - a second vector that is zero (norm below 1e-12) or parallel to the first (its orthogonal
      part shorter than 1e-9 of its length) is replaced by the world axis least aligned with
      the first basis vector (ties go to the lower index), orthogonalised.
    A 6D vector that is the exact image of a rotation returns that rotation.
    """
    rows = _check_convention(convention)
    return _apply(partial(_gram_schmidt, rows=rows), d6, "rot6d_to_matrix: d6", (6,))


def matrix_to_rot6d(R, convention: str = "rows"):
    """Rotation matrix (..., 3, 3) -> 6D rotation (..., 6): two rows (default) or columns."""
    rows = _check_convention(convention)
    return _apply(partial(_matrix_to_rot6d, rows=rows), R, "matrix_to_rot6d: R", (3, 3))


def matrix_to_quat(R):
    """Rotation matrix (..., 3, 3) -> unit quaternion (..., 4), w, x, y, z with w >= 0.

    Shepperd's method as refined by Markley (2008): the four quaternion components are read
    from the row of 4 q q^T with the largest diagonal entry, so the branch taken is always the
    best-conditioned one and exact 180-degree rotations keep their axis; arccos of the trace is
    never used.

    A matrix that is not orthonormal to its dtype's precision (max |R^T R - I| above 1e-12 for
    float64, 1e-6 for float32 and float16: a network's output, a scaled or sheared matrix, a
    file rounded to a few digits) is projected onto SO(3) first: its quaternion is that of the
    nearest rotation in the Frobenius norm (Bar-Itzhack's 4×4 eigenvector, the polar
    decomposition's rotation), as scipy's ``Rotation.from_matrix`` gives. Orthonormal input
    takes only the fast path. A matrix that is no rotation at all gives the proper rotation
    nearest to it: a reflection (det < 0) one of its equally near rotations, a singular matrix
    the nearest of those that fit its range; the zero matrix the identity. Nothing raises.

    Sign: q and -q are the same rotation; the output has w > 0, and for half turns (w = 0) the
    first non-zero of x, y, z positive (scipy's rule: it does not depend on which component
    is largest, so ties are stable).
    """
    return _apply(partial(_matrix_to_quat, tol=_orthonormal_tol(R)), R, "matrix_to_quat: R", (3, 3))


def quat_to_matrix(q):
    """Quaternion (..., 4), w, x, y, z -> rotation matrix (..., 3, 3).

    Non-unit quaternions are normalised (through s = 2 / |q|^2); the zero quaternion maps to
    the identity.
    """
    return _apply(_quat_to_matrix, q, "quat_to_matrix: q", (4,))


def quat_to_axis_angle(q):
    """Quaternion (..., 4), w, x, y, z -> axis-angle (..., 3) with angle in [0, pi].

    The quaternion is first flipped to w >= 0; the angle is 2 atan2(|v|, w), accurate over the
    whole range including exactly pi, and below |v| / w = 1e-3 a Taylor series of
    atan(t) / t replaces the division, so values and gradients are exact at the identity.
    Non-unit quaternions give the rotation of their normalisation; the zero quaternion maps to
    the zero vector. At exactly pi, ``aa`` and ``-aa`` are the same rotation; the sign follows
    the quaternion's vector part.
    """
    return _apply(_quat_to_axis_angle, q, "quat_to_axis_angle: q", (4,))


def axis_angle_to_quat(aa):
    """Axis-angle (..., 3) -> unit quaternion (..., 4), w, x, y, z with w >= 0.

    Angles of any size are accepted (beyond pi the equivalent w >= 0 quaternion is returned);
    below 1e-3 rad Taylor series of sin(t/2)/t and cos(t/2) keep gradients finite at zero.
    """
    return _apply(_axis_angle_to_quat, aa, "axis_angle_to_quat: aa", (3,))


def matrix_to_axis_angle(R):
    """Rotation matrix (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi].

    Goes through :func:`matrix_to_quat` and :func:`quat_to_axis_angle`, so rotations near and at
    pi keep the right axis (unlike arccos of the clipped trace with a default axis when
    sin(theta) is small), and small angles keep full relative precision. A matrix that is not
    orthonormal gives the nearest rotation's axis-angle (see :func:`matrix_to_quat`).
    """
    return _apply(_then(partial(_matrix_to_quat, tol=_orthonormal_tol(R)), _quat_to_axis_angle), R,
                  "matrix_to_axis_angle: R", (3, 3))


def axis_angle_to_matrix(aa):
    """Axis-angle (..., 3) -> rotation matrix (..., 3, 3), through the unit quaternion.

    Equivalent to Rodrigues' formula, without the cancellation of 1 - cos(theta) at small
    angles and with finite gradients at zero.
    """
    return _apply(_then(_axis_angle_to_quat, _quat_to_matrix), aa, "axis_angle_to_matrix: aa", (3,))


def rot6d_to_axis_angle(d6, convention: str = "rows"):
    """6D rotation (..., 6) -> axis-angle (..., 3); see :func:`rot6d_to_matrix` for fallbacks."""
    rows = _check_convention(convention)
    # Gram-Schmidt's output is orthonormal to rounding: the projection would change nothing
    return _apply(
        _then(partial(_gram_schmidt, rows=rows), partial(_matrix_to_quat, check=False), _quat_to_axis_angle),
        d6, "rot6d_to_axis_angle: d6", (6,),
    )


def axis_angle_to_rot6d(aa, convention: str = "rows"):
    """Axis-angle (..., 3) -> 6D rotation (..., 6) in the given convention."""
    rows = _check_convention(convention)
    return _apply(
        _then(_axis_angle_to_quat, _quat_to_matrix, partial(_matrix_to_rot6d, rows=rows)),
        aa, "axis_angle_to_rot6d: aa", (3,),
    )
