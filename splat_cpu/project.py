"""Projection of 3D Gaussians to screen-space ellipses (EWA), forward and hand-written backward.

Each task owns its Gaussians for all cameras, so launches split between threads without
atomics: the forward takes blocks of 16 in vector lanes (19 against 40 ns a Gaussian), the
backward one Gaussian, which owns its gradient. The semantics are those of
`splat_cpu.reference.project`; the backward is the chain rule through each step, in reverse:

    q, s ─► M = R(q̂) S ─► A = J Rv M ─► Σ2d = A Aᵀ + eps2d·I ─► conic = Σ2d⁻¹
    (covars Σ instead:                Σ2d = J Rv Σ Rvᵀ Jᵀ + eps2d·I)
    μ ─► μc = Rv μ + tv ─► (J(μc), μ2d = K μc / z, depth = z)
"""

from __future__ import annotations

import numpy as np
import warp as wp

from . import _warp
from ._constants import ALPHA_MIN, EXTENT_MAX
from ._warp import (DEVICE, LANES, MODULE_OPTIONS, lanes, log_pos, next_task, on_all_threads,
                    view)

wp.set_module_options(MODULE_OPTIONS)


mat23 = wp.types.matrix(shape=(2, 3), dtype=wp.float32)


@wp.func
def quat_to_rotmat(q: wp.vec4):
    """w,x,y,z, already unit."""
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return wp.mat33(
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )


@wp.func
def rotmat_vjp(q: wp.vec4, G: wp.mat33):
    """d loss / d q from d loss / d R(q) = G, for unit q (w,x,y,z)."""
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return 2.0 * wp.vec4(
        -z * G[0, 1] + y * G[0, 2] + z * G[1, 0] - x * G[1, 2] - y * G[2, 0] + x * G[2, 1],
        y * G[0, 1] + z * G[0, 2] + y * G[1, 0] - 2.0 * x * G[1, 1] - w * G[1, 2] + z * G[2, 0]
        + w * G[2, 1] - 2.0 * x * G[2, 2],
        -2.0 * y * G[0, 0] + x * G[0, 1] + w * G[0, 2] + x * G[1, 0] + z * G[1, 2] - w * G[2, 0]
        + z * G[2, 1] - 2.0 * y * G[2, 2],
        -2.0 * z * G[0, 0] - w * G[0, 1] + x * G[0, 2] + w * G[1, 0] - 2.0 * z * G[1, 1]
        + y * G[1, 2] + x * G[2, 0] + y * G[2, 1],
    )


@wp.func
def shape(i: int, use_quats: int, quats: wp.array(dtype=wp.vec4), scales: wp.array(dtype=wp.vec3),
          covars: wp.array(dtype=wp.mat33)):
    """Gaussian i's shape: (q̂, R(q̂), s, M = R(q̂) diag(s), 0) from quats and scales, or
    (0, 0, 0, 0, Σ) from covars. With quats and scales Σ = M Mᵀ is never formed: Σ2d = A Aᵀ
    with A = J Rv M takes fewer operations than J Rv Σ Rvᵀ Jᵀ, and so does its backward."""
    qn = wp.vec4(1.0, 0.0, 0.0, 0.0)
    R = wp.mat33(0.0)
    s = wp.vec3(0.0)
    M = wp.mat33(0.0)
    cov = wp.mat33(0.0)
    if use_quats != 0:
        qn = wp.normalize(quats[i])
        R = quat_to_rotmat(qn)
        s = scales[i]
        M = R * wp.diag(s)
    else:
        cov = covars[i]
    return qn, R, s, M, cov


@wp.func
def to_camera(V: wp.mat44, p: wp.vec3):
    """The view's rotation Rv, and p in camera space: Rv p + tv."""
    Rv = wp.mat33(V[0, 0], V[0, 1], V[0, 2], V[1, 0], V[1, 1], V[1, 2], V[2, 0], V[2, 1], V[2, 2])
    return Rv, Rv * p + wp.vec3(V[0, 3], V[1, 3], V[2, 3])


@wp.func
def fov_limits(K: wp.mat33, width: int, height: int):
    """Bounds of x/z and y/z at which the Jacobian is taken: 1.3× the field of view."""
    fw = float(width)
    fh = float(height)
    return wp.vec4(
        (fw - K[0, 2]) / K[0, 0] + 0.15 * fw / K[0, 0],
        K[0, 2] / K[0, 0] + 0.15 * fw / K[0, 0],
        (fh - K[1, 2]) / K[1, 1] + 0.15 * fh / K[1, 1],
        K[1, 2] / K[1, 1] + 0.15 * fh / K[1, 1],
    )


@wp.func
def jacobian(mc: wp.vec3, z: float, K: wp.mat33, lim: wp.vec4):
    jx = z * wp.clamp(mc[0] / z, -lim[1], lim[0])
    jy = z * wp.clamp(mc[1] / z, -lim[3], lim[2])
    return mat23(K[0, 0] / z, 0.0, -K[0, 0] * jx / (z * z), 0.0, K[1, 1] / z, -K[1, 1] * jy / (z * z))


# Gaussians per task in both directions: the threads take chunks from a shared counter, so a
# thread slowed down (e.g. by torch's OpenMP threads spinning on its core) takes fewer; a
# chunk per 16 Gaussians cost more in contended atomics than the balance gained
CHUNK = wp.constant(512)


@wp.kernel(module="unique", module_options={**MODULE_OPTIONS, "max_unroll": 1})
def project_forward(
    means: wp.array(dtype=wp.vec3),
    quats: wp.array(dtype=wp.vec4),
    scales: wp.array(dtype=wp.vec3),
    covars: wp.array(dtype=wp.mat33),
    use_quats: int,
    opacities: wp.array(dtype=float),
    viewmats: wp.array(dtype=wp.mat44),
    Ks: wp.array(dtype=wp.mat33),
    n_cams: int,
    width: int,
    height: int,
    eps2d: float,
    near: float,
    far: float,
    i1: int,
    next_chunk: wp.array(dtype=wp.int32),
    means2d: wp.array2d(dtype=wp.vec2),
    conics: wp.array2d(dtype=wp.vec3),
    depths: wp.array2d(dtype=float),
    radii: wp.array2d(dtype=wp.vec2i),
):
    """A CHUNK of Gaussians per task (chunk numbers from the counter next_chunk, shared by the
    threads' launches; i1 Gaussians in all), 16 at a time in 16-lane local vectors: the
    loads and stores go lane by lane, and the maths between them runs as loops over the
    lanes, which clang vectorises (one Gaussian at a time was scalar code, ~140 cycles)."""
    c0 = next_task(next_chunk) * CHUNK
    for first in range(c0, wp.min(c0 + CHUNK, i1), LANES):
        # 1. the block's means and shapes (M = R(q̂) diag(s), or Σ), lane by lane
        px = lanes()
        py = lanes()
        pz = lanes()
        # M or Σ, entry by entry
        g00 = lanes()
        g01 = lanes()
        g02 = lanes()
        g10 = lanes()
        g11 = lanes()
        g12 = lanes()
        g20 = lanes()
        g21 = lanes()
        g22 = lanes()
        op = lanes()
        for l in range(LANES):
            i = wp.min(first + l, i1 - 1)
            p = means[i]
            px[l] = p[0]
            py[l] = p[1]
            pz[l] = p[2]
            op[l] = opacities[i]
        # opacity-aware extent (gsplat): beyond it α < 1/255, so the box bounds every pixel used
        extent = lanes()
        for l in range(LANES):
            extent[l] = wp.min(EXTENT_MAX, wp.sqrt(2.0 * log_pos(wp.max(op[l], ALPHA_MIN) / ALPHA_MIN)))
        if use_quats != 0:
            qw = lanes()
            qx = lanes()
            qy = lanes()
            qz = lanes()
            sx = lanes()
            sy = lanes()
            sz = lanes()
            for l in range(LANES):
                i = wp.min(first + l, i1 - 1)
                q = quats[i]
                sc = scales[i]
                qw[l] = q[0]
                qx[l] = q[1]
                qy[l] = q[2]
                qz[l] = q[3]
                sx[l] = sc[0]
                sy[l] = sc[1]
                sz[l] = sc[2]
            for l in range(LANES):
                R = quat_to_rotmat(wp.normalize(wp.vec4(qw[l], qx[l], qy[l], qz[l])))
                M = R * wp.diag(wp.vec3(sx[l], sy[l], sz[l]))
                g00[l] = M[0, 0]
                g01[l] = M[0, 1]
                g02[l] = M[0, 2]
                g10[l] = M[1, 0]
                g11[l] = M[1, 1]
                g12[l] = M[1, 2]
                g20[l] = M[2, 0]
                g21[l] = M[2, 1]
                g22[l] = M[2, 2]
        else:
            for l in range(LANES):
                M = covars[wp.min(first + l, i1 - 1)]
                g00[l] = M[0, 0]
                g01[l] = M[0, 1]
                g02[l] = M[0, 2]
                g10[l] = M[1, 0]
                g11[l] = M[1, 1]
                g12[l] = M[1, 2]
                g20[l] = M[2, 0]
                g21[l] = M[2, 1]
                g22[l] = M[2, 2]
        for cam in range(n_cams):
            V = viewmats[cam]
            K = Ks[cam]
            lim = fov_limits(K, width, height)
            # 2. the projection of all 16, as vector operations
            mx = lanes()
            my = lanes()
            z = lanes()
            ca = lanes()
            cb = lanes()
            cc = lanes()
            # (two loops, as a branch inside one would stop it vectorising; with quats and
            # scales Σ2d = A Aᵀ, A = J Rv M, takes fewer operations than J Rv Σ Rvᵀ Jᵀ:
            # 1.46 -> 1.3 ms at 100k)
            if use_quats != 0:
                for l in range(LANES):
                    Rv, mc = to_camera(V, wp.vec3(px[l], py[l], pz[l]))
                    # behind the camera the maths would divide by ~0: such Gaussians are dropped
                    zc = wp.max(mc[2], near)
                    M = wp.mat33(g00[l], g01[l], g02[l], g10[l], g11[l], g12[l],
                                 g20[l], g21[l], g22[l])
                    A = jacobian(mc, zc, K, lim) * (Rv * M)
                    cov2 = A * wp.transpose(A)
                    mx[l] = K[0, 0] * mc[0] / zc + K[0, 2]
                    my[l] = K[1, 1] * mc[1] / zc + K[1, 2]
                    z[l] = mc[2]
                    ca[l] = cov2[0, 0] + eps2d
                    cb[l] = cov2[0, 1]
                    cc[l] = cov2[1, 1] + eps2d
            else:
                for l in range(LANES):
                    Rv, mc = to_camera(V, wp.vec3(px[l], py[l], pz[l]))
                    zc = wp.max(mc[2], near)
                    J = jacobian(mc, zc, K, lim)
                    cov = wp.mat33(g00[l], g01[l], g02[l], g10[l], g11[l], g12[l],
                                   g20[l], g21[l], g22[l])
                    cov2 = J * (Rv * cov * wp.transpose(Rv)) * wp.transpose(J)
                    mx[l] = K[0, 0] * mc[0] / zc + K[0, 2]
                    my[l] = K[1, 1] * mc[1] / zc + K[1, 2]
                    z[l] = mc[2]
                    ca[l] = cov2[0, 0] + eps2d
                    cb[l] = cov2[0, 1]
                    cc[l] = cov2[1, 1] + eps2d
            # 3. conics and radii, still as vector operations
            rx = lanes()
            ry = lanes()
            for l in range(LANES):
                a = ca[l]
                b = cb[l]
                c = cc[l]
                det = a * c - b * b
                inv_det = 1.0 / wp.where(det > 0.0, det, 1.0)
                ca[l] = c * inv_det
                cb[l] = -b * inv_det
                cc[l] = a * inv_det
                r_x = wp.ceil(extent[l] * wp.sqrt(wp.max(a, 0.0)))
                r_y = wp.ceil(extent[l] * wp.sqrt(wp.max(c, 0.0)))
                # masks as 0/1 floats: `and` would be a branch in the lane loop
                keep = wp.where(z[l] >= near, 1.0, 0.0) * wp.where(z[l] <= far, 1.0, 0.0)
                keep = keep * wp.where(det > 0.0, 1.0, 0.0) * wp.where(op[l] >= ALPHA_MIN, 1.0, 0.0)
                keep = keep * wp.where(mx[l] + r_x > 0.0, 1.0, 0.0)
                keep = keep * wp.where(mx[l] - r_x < float(width), 1.0, 0.0)
                keep = keep * wp.where(my[l] + r_y > 0.0, 1.0, 0.0)
                keep = keep * wp.where(my[l] - r_y < float(height), 1.0, 0.0)
                rx[l] = r_x * keep
                ry[l] = r_y * keep
            # 4. results, lane by lane
            for l in range(LANES):
                i = first + l
                if i < i1:
                    conics[cam, i] = wp.vec3(ca[l], cb[l], cc[l])
                    means2d[cam, i] = wp.vec2(mx[l], my[l])
                    depths[cam, i] = z[l]
                    radii[cam, i] = wp.vec2i(int(rx[l]), int(ry[l]))



@wp.kernel
def project_backward(
    means: wp.array(dtype=wp.vec3),
    quats: wp.array(dtype=wp.vec4),
    scales: wp.array(dtype=wp.vec3),
    covars: wp.array(dtype=wp.mat33),
    use_quats: int,
    viewmats: wp.array(dtype=wp.mat44),
    Ks: wp.array(dtype=wp.mat33),
    n_cams: int,
    width: int,
    height: int,
    eps2d: float,
    near: float,
    n: int,
    next_chunk: wp.array(dtype=wp.int32),
    conics: wp.array2d(dtype=wp.vec3),
    radii: wp.array2d(dtype=wp.vec2i),
    v_means2d: wp.array2d(dtype=wp.vec2),
    v_conics: wp.array2d(dtype=wp.vec3),
    v_depths: wp.array2d(dtype=float),
    v_means: wp.array(dtype=wp.vec3),
    v_quats: wp.array(dtype=wp.vec4),
    v_scales: wp.array(dtype=wp.vec3),
    v_covars: wp.array(dtype=wp.mat33),
    want_views: int,
    v_views: wp.array2d(dtype=wp.mat44),
):
    """A CHUNK of Gaussians per task, from the shared counter next_chunk, as in
    `project_forward`; each Gaussian's backward for all cameras. With want_views, each task
    also sums its Gaussians' adjoints of every view matrix into its own row of v_views
    (tasks, cameras): no two tasks write one row, so no atomics contend."""
    task = next_task(next_chunk)
    first = task * CHUNK
    for i in range(first, wp.min(first + CHUNK, n)):
        # Σ2d = A Aᵀ, A = J Rv M: dL/dA = 2 dL/dΣ2d · A and dL/dM = Σ_cams (J Rv)ᵀ dL/dA
        qn, R, s, M, cov = shape(i, use_quats, quats, scales, covars)
        v_mean = wp.vec3(0.0)
        v_cov = wp.mat33(0.0)
        v_M = wp.mat33(0.0)
        for cam in range(n_cams):
            r = radii[cam, i]
            # dropped Gaussians reach no pixel: their adjoints are zero
            if r[0] > 0:
                V = viewmats[cam]
                K = Ks[cam]
                fx = K[0, 0]
                fy = K[1, 1]
                Rv, mc = to_camera(V, means[i])
                z = mc[2]
                lim = fov_limits(K, width, height)
                J = jacobian(mc, z, K, lim)

                # conic = Σ2d⁻¹ (upper triangle; the off-diagonal stored once)
                q = conics[cam, i]
                inv = wp.mat22(q[0], q[1], q[1], q[2])
                vq = v_conics[cam, i]
                Vq = wp.mat22(vq[0], 0.5 * vq[1], 0.5 * vq[1], vq[2])
                v_cov2 = -(inv * Vq * inv)
                # Σ2d = J Σc Jᵀ (+ eps2d, constant), Σc = Rv Σ Rvᵀ
                v_J = mat23(0.0)
                v_Rv = wp.mat33(0.0)  # through the shape; the mean's part is added below
                if use_quats != 0:
                    B = Rv * M
                    v_A = 2.0 * (v_cov2 * (J * B))
                    v_J = v_A * wp.transpose(B)
                    v_B = wp.transpose(J) * v_A
                    v_M += wp.transpose(Rv) * v_B
                    v_Rv = v_B * wp.transpose(M)
                else:
                    v_J = 2.0 * (v_cov2 * J * (Rv * cov * wp.transpose(Rv)))
                    v_covc = wp.transpose(J) * v_cov2 * J  # symmetric, as Σ is
                    v_cov += wp.transpose(Rv) * v_covc * Rv
                    v_Rv = 2.0 * (v_covc * Rv * cov)

                # μ2d = K μc / z, depth = z
                vm = v_means2d[cam, i]
                rz = 1.0 / z
                rz2 = rz * rz
                v_mc = wp.vec3(
                    fx * rz * vm[0],
                    fy * rz * vm[1],
                    -(fx * mc[0] * vm[0] + fy * mc[1] * vm[1]) * rz2 + v_depths[cam, i],
                )
                # J(μc): the clamped coordinates depend on z only, through jx = z·lim
                jx = mc[0] * rz
                jy = mc[1] * rz
                v_mc[2] += -fx * rz2 * v_J[0, 0] - fy * rz2 * v_J[1, 1]
                if jx <= lim[0] and jx >= -lim[1]:
                    v_mc[0] += -fx * rz2 * v_J[0, 2]
                    v_mc[2] += 2.0 * fx * mc[0] * rz2 * rz * v_J[0, 2]
                else:
                    v_mc[2] += fx * wp.clamp(jx, -lim[1], lim[0]) * rz2 * v_J[0, 2]
                if jy <= lim[2] and jy >= -lim[3]:
                    v_mc[1] += -fy * rz2 * v_J[1, 2]
                    v_mc[2] += 2.0 * fy * mc[1] * rz2 * rz * v_J[1, 2]
                else:
                    v_mc[2] += fy * wp.clamp(jy, -lim[3], lim[2]) * rz2 * v_J[1, 2]
                # μc = Rv μ + tv
                v_mean += wp.transpose(Rv) * v_mc
                if want_views != 0:
                    v_Rv += wp.outer(v_mc, means[i])
                    wp.atomic_add(v_views, task, cam, wp.mat44(
                        v_Rv[0, 0], v_Rv[0, 1], v_Rv[0, 2], v_mc[0],
                        v_Rv[1, 0], v_Rv[1, 1], v_Rv[1, 2], v_mc[1],
                        v_Rv[2, 0], v_Rv[2, 1], v_Rv[2, 2], v_mc[2],
                        0.0, 0.0, 0.0, 0.0))
        v_means[i] = v_mean
        if use_quats != 0:
            # M = R(q̂) diag(s)
            v_scales[i] = wp.vec3(
                v_M[0, 0] * R[0, 0] + v_M[1, 0] * R[1, 0] + v_M[2, 0] * R[2, 0],
                v_M[0, 1] * R[0, 1] + v_M[1, 1] * R[1, 1] + v_M[2, 1] * R[2, 1],
                v_M[0, 2] * R[0, 2] + v_M[1, 2] * R[1, 2] + v_M[2, 2] * R[2, 2],
            )
            v_qn = rotmat_vjp(qn, v_M * wp.diag(s))
            # q̂ = q/|q|: remove the radial part
            v_quats[i] = (v_qn - qn * wp.dot(qn, v_qn)) / wp.length(quats[i])
        else:
            v_covars[i] = v_cov


def _arrays(means, quats, scales, covars):
    """Warp views of the geometry; the unused representation is an empty array."""
    use_quats = covars is None
    if use_quats:
        covars = np.empty((0, 3, 3), np.float32)
    else:
        quats, scales = np.empty((0, 4), np.float32), np.empty((0, 3), np.float32)
    return (
        view(means, dtype=wp.vec3),
        view(quats, dtype=wp.vec4),
        view(scales, dtype=wp.vec3),
        view(covars, dtype=wp.mat33),
        int(use_quats),
    )


def _share(run, n_gaussians, n_chunks):
    """run(slot) on every thread from PARALLEL_MIN Gaussians, else once here; its launches
    take their blocks from a shared counter."""
    if n_gaussians >= _warp.PARALLEL_MIN:
        on_all_threads(run, n_chunks)
    elif n_gaussians:
        run(0)


def project(means, quats, scales, covars, opacities, viewmats, Ks, width, height, eps2d, near,
            far, out):
    """Forward projection. Numpy arrays in (contiguous float32; covars [N,3,3] or None, then
    quats/scales are used); out = (means2d [C,N,2], conics [C,N,3], depths [C,N],
    radii [C,N,2] int32), written in place."""
    N, C = means.shape[0], viewmats.shape[0]
    geo = _arrays(means, quats, scales, covars)
    w_out = (view(out[0], dtype=wp.vec2), view(out[1], dtype=wp.vec3),
             view(out[2]), view(out[3], dtype=wp.vec2i))
    cams = (view(viewmats, dtype=wp.mat44), view(Ks, dtype=wp.mat33))

    n_chunks = (N + CHUNK - 1) // CHUNK
    counter = np.zeros(1, np.int32)
    ins = [*geo, view(opacities), *cams, C, width, height, eps2d, near, far, N, view(counter)]

    def run(_slot):
        wp.launch(project_forward, n_chunks, inputs=ins, outputs=list(w_out), device=DEVICE)

    _share(run, N, n_chunks)


def project_vjp(means, quats, scales, covars, viewmats, Ks, width, height, eps2d, near, conics,
                radii, v_means2d, v_conics, v_depths, want_views=False):
    """Backward projection: returns (v_means, v_quats, v_scales) or (v_means, v_covars),
    followed by v_viewmats [C, 4, 4] (None unless want_views)."""
    N, C = means.shape[0], viewmats.shape[0]
    geo = _arrays(means, quats, scales, covars)
    # every Gaussian's task writes its own rows
    v_means = np.empty((N, 3), np.float32)
    v_quats = np.empty((N if covars is None else 0, 4), np.float32)
    v_scales = np.empty((N if covars is None else 0, 3), np.float32)
    v_covars = np.empty((0 if covars is None else N, 3, 3), np.float32)
    ins = [*geo, view(viewmats, dtype=wp.mat44), view(Ks, dtype=wp.mat33), C,
           width, height, eps2d, near]
    tail = [view(conics, dtype=wp.vec3), view(radii, dtype=wp.vec2i),
            view(v_means2d, dtype=wp.vec2), view(v_conics, dtype=wp.vec3),
            view(v_depths)]
    outs = [view(v_means, dtype=wp.vec3), view(v_quats, dtype=wp.vec4),
            view(v_scales, dtype=wp.vec3), view(v_covars, dtype=wp.mat33)]

    n_chunks = (N + CHUNK - 1) // CHUNK
    counter = np.zeros(1, np.int32)
    v_views = np.zeros((n_chunks if want_views else 0, C, 4, 4), np.float32)
    outs += [int(want_views), view(v_views, dtype=wp.mat44)]

    def run(_slot):
        wp.launch(project_backward, n_chunks, inputs=[*ins, N, view(counter), *tail],
                  outputs=outs, device=DEVICE)

    _share(run, N, n_chunks)
    v_viewmats = v_views.sum(0) if want_views else None
    if covars is None:
        return v_means, v_quats, v_scales, v_viewmats
    return v_means, v_covars, v_viewmats
