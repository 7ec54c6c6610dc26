"""Posing an avatar's Gaussians in warp kernels: for rendering, and for fitting the lean model.

Per Gaussian, the maths of `model.common.blend_skinning` and `canonical_directions` and the
lean model's `colors` (the torch reference the tests hold these kernels to):

1. T = Σⱼ wⱼ Aⱼ, the blend of the body's 24 skinning transforms (3 × 4);
2. centre T·[x, 1] + trans, covariance L Lᵀ with L = T[:, :3] · R(q) S (positive
   semi-definite by construction);
3. with SH coefficients, colour Σ basis(d)·c + 0.5 clamped at 0, d the unit view direction
   taken back into canonical space by T[:, :3]ᵀ (degree ≤ 1: what the lean model stores).

In torch these are some twenty small ops a frame, each a pass over every Gaussian, and as
many again in autograd's backward: 45 ms a frame to render 25k Gaussians on the CI machine,
and the largest part of a fitting iteration. Here a frame is one pass (`GaussianPoser`, over
sparse skinning weights: see WEIGHT_MIN), and fitting has two autograd functions with
hand-written backward passes (`skin_gaussians`, `view_colors`), one thread walking the Gaussians
in order, so gradients accumulate without atomics.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from splat_cpu import KERNEL_OPTIONS, quat_to_rotmat, rotmat_vjp

wp.set_module_options(KERNEL_OPTIONS)

# Dropping the weights below this (and rescaling the rest) moves a Gaussian by the dropped
# mass (at most 24 × 1e-5) times the distance between two joints' transforms of it: under
# 0.2 mm on a fitted avatar, which keeps 2.4 weights a Gaussian on average of its softmax's 24.
WEIGHT_MIN = 1e-5
CHUNK = 512  # Gaussians per warp thread: warp's CPU threads cost too much to spend one each
SH_C0 = wp.constant(0.28209479177387814)
SH_C1 = wp.constant(0.4886025119029199)
SH_C2 = wp.constant(1.0925484305920792)
SH_C2_Z = wp.constant(0.31539156525252005)
SH_C2_XY = wp.constant(0.5462742152960396)


@wp.func
def _sh_color(sh: wp.array3d(dtype=float), i: int, n_sh: int, M: wp.mat33, v: wp.vec3):
    """Gaussian i's colour from its degree-0 or 1 SH seen along world direction v (taken into
    canonical space by Mᵀ): gsplat's Σ basis·coeffs + 0.5, clamped at 0."""
    rgb = SH_C0 * wp.vec3(sh[i, 0, 0], sh[i, 0, 1], sh[i, 0, 2])
    if n_sh > 1:
        d = wp.normalize(wp.transpose(M) * v)
        for k in range(3):
            rgb[k] = rgb[k] + SH_C1 * (-d[1] * sh[i, 1, k] + d[2] * sh[i, 2, k] - d[0] * sh[i, 3, k])
    return wp.vec3(wp.max(rgb[0] + 0.5, 0.0), wp.max(rgb[1] + 0.5, 0.0), wp.max(rgb[2] + 0.5, 0.0))


@wp.func
def _irradiance(light: wp.array2d(dtype=float), n: wp.vec3):
    """Degree-2 SH irradiance (9 × 3 coefficients, splat_cpu.sh's basis) at unit normal n,
    clamped at 0: the lean model's `irradiance`."""
    x, y, z = n[0], n[1], n[2]
    b0 = SH_C0
    b1 = -SH_C1 * y
    b2 = SH_C1 * z
    b3 = -SH_C1 * x
    b4 = SH_C2 * x * y
    b5 = -SH_C2 * y * z
    b6 = SH_C2_Z * (2.0 * z * z - x * x - y * y)
    b7 = -SH_C2 * x * z
    b8 = SH_C2_XY * (x * x - y * y)
    e = wp.vec3(0.0)
    for k in range(3):
        e[k] = wp.max(b0 * light[0, k] + b1 * light[1, k] + b2 * light[2, k] + b3 * light[3, k]
                      + b4 * light[4, k] + b5 * light[5, k] + b6 * light[6, k] + b7 * light[7, k]
                      + b8 * light[8, k], 0.0)
    return e


@wp.func
def _specular(lobes: wp.array2d(dtype=float), n_lobes: int, n: wp.vec3, v: wp.vec3):
    """The lean model's specular lobes (rows: unit direction, sharpness, RGB amplitude) seen
    along the reflection of unit view vector v (towards the eye) about unit normal n."""
    r = 2.0 * wp.dot(n, v) * n - v
    s = wp.vec3(0.0)
    for k in range(n_lobes):
        e = wp.exp(lobes[k, 3] * (r[0] * lobes[k, 0] + r[1] * lobes[k, 1] + r[2] * lobes[k, 2] - 1.0))
        s = s + e * wp.vec3(lobes[k, 4], lobes[k, 5], lobes[k, 6])
    return s


@wp.kernel
def _pose(offsets: wp.array(dtype=int), joints: wp.array(dtype=int), weights: wp.array(dtype=float),
          xyz: wp.array(dtype=wp.vec3), RS: wp.array(dtype=wp.mat33), A: wp.array(dtype=wp.mat33),
          At: wp.array(dtype=wp.vec3), trans: wp.vec3, eye: wp.vec3,
          sh: wp.array3d(dtype=float), n_sh: int, light: wp.array2d(dtype=float), n_light: int,
          spec: wp.array(dtype=float), lobes: wp.array2d(dtype=float), n_lobes: int,
          means: wp.array(dtype=wp.vec3), covs: wp.array(dtype=wp.mat33), colors: wp.array(dtype=wp.vec3)):
    start = wp.tid() * CHUNK
    stop = wp.min(start + CHUNK, xyz.shape[0])
    for i in range(start, stop):
        M = wp.mat33(0.0)
        t = wp.vec3(0.0)
        for k in range(offsets[i], offsets[i + 1]):
            w = weights[k]
            M = M + w * A[joints[k]]
            t = t + w * At[joints[k]]
        m = M * xyz[i] + t + trans
        means[i] = m
        L = M * RS[i]
        covs[i] = L * wp.transpose(L)
        if n_sh > 0:
            c = _sh_color(sh, i, n_sh, M, m - eye)
            # the normal: the disc's third axis, RS's third column, posed by M
            RSi = RS[i]
            n = wp.normalize(M * wp.vec3(RSi[0, 2], RSi[1, 2], RSi[2, 2]))
            if n_light > 0:
                c = wp.cw_mul(c, _irradiance(light, n))
            if n_lobes > 0:
                c = c + spec[i] * _specular(lobes, n_lobes, n, wp.normalize(eye - m))
            colors[i] = c


class GaussianPoser:
    """Canonical Gaussians made ready to pose, frame after frame, without autograd.

    weights (N, 24) skinning weights, xyz (N, 3) canonical centres, RS (N, 3, 3) the canonical
    rotation times the scales (Σ = RS RSᵀ), sh (N, K, 3) SH coefficients with K = 1 or 4
    (degree 0 or 1) or None (colours stay the caller's), light (9, 3) the lean model's shared
    irradiance or None (unshaded), spec (N,) each Gaussian's specular strength and lobes (K, 7)
    the shared specular lobes (unit direction, sharpness, RGB amplitude), or None (no
    highlights); float32 numpy arrays or torch tensors, copied once."""

    def __init__(self, weights, xyz, RS, sh=None, light=None, spec=None, lobes=None):
        from splat_cpu import init_warp

        init_warp()
        if sh is not None and sh.shape[1] not in (1, 4):
            raise ValueError(f"GaussianPoser: SH of degree 0 or 1 ((N, 1 or 4, 3)), got {tuple(sh.shape)}")
        f32 = (lambda x: np.ascontiguousarray(x if isinstance(x, np.ndarray) else x.detach().cpu().numpy(),
                                              dtype=np.float32))
        self.n = xyz.shape[0]
        # each Gaussian's weights as a sparse row: those above WEIGHT_MIN, rescaled to sum to 1
        w = f32(weights)
        keep = w > WEIGHT_MIN
        w = np.where(keep, w, 0.0) / np.maximum((w * keep).sum(1, keepdims=True), 1e-12)
        rows, cols = np.nonzero(keep)
        offsets = np.zeros(self.n + 1, np.int32)
        np.cumsum(np.bincount(rows, minlength=self.n), out=offsets[1:])
        self._offsets = wp.array(offsets, dtype=int, device="cpu")
        self._joints = wp.array(cols.astype(np.int32), dtype=int, device="cpu")
        self._weights = wp.array(w[rows, cols].astype(np.float32), dtype=float, device="cpu")
        self._xyz = wp.array(f32(xyz), dtype=wp.vec3, device="cpu")
        self._RS = wp.array(f32(RS), dtype=wp.mat33, device="cpu")
        self.n_sh = 0 if sh is None else sh.shape[1]
        self._sh = wp.array(f32(sh) if sh is not None else np.zeros((1, 1, 3), np.float32), dtype=float, device="cpu")
        if light is not None and (sh is None or tuple(light.shape) != (9, 3)):
            raise ValueError(f"GaussianPoser: light must be (9, 3) SH and needs sh, got {tuple(light.shape)}")
        self.n_light = 0 if light is None else 9
        self._light = wp.array(f32(light) if light is not None else np.zeros((1, 3), np.float32), dtype=float,
                               device="cpu")
        if (spec is None) != (lobes is None) or (lobes is not None and (sh is None or lobes.shape[1:] != (7,))):
            raise ValueError("GaussianPoser: spec (N,) and lobes (K, 7) go together and need sh, got "
                             f"{None if spec is None else tuple(spec.shape)} and "
                             f"{None if lobes is None else tuple(lobes.shape)}")
        self.n_lobes = 0 if lobes is None else lobes.shape[0]
        self._spec = wp.array(f32(spec) if spec is not None else np.zeros(1, np.float32), dtype=float, device="cpu")
        self._lobes = wp.array(f32(lobes) if lobes is not None else np.zeros((1, 7), np.float32), dtype=float,
                               device="cpu")

    def __call__(self, transforms, trans, eye):
        """transforms (24, 4, 4) the body's skinning transforms, trans (3,), eye (3,) the camera
        centre -> means (N, 3), covariances (N, 3, 3), colours (N, 3) (None without SH): numpy
        arrays for numpy transforms, torch tensors for tensors."""
        tensor = not isinstance(transforms, np.ndarray)
        A = np.ascontiguousarray(transforms.detach().numpy() if tensor else transforms, dtype=np.float32)[:, :3, :]
        means = np.empty((self.n, 3), np.float32)
        covs = np.empty((self.n, 3, 3), np.float32)
        colors = np.empty((self.n if self.n_sh else 1, 3), np.float32)
        wp.launch(_pose, dim=(self.n + CHUNK - 1) // CHUNK, device="cpu",
                  inputs=[self._offsets, self._joints, self._weights, self._xyz, self._RS,
                          wp.array(np.ascontiguousarray(A[:, :, :3]), dtype=wp.mat33, device="cpu"),
                          wp.array(np.ascontiguousarray(A[:, :, 3]), dtype=wp.vec3, device="cpu"),
                          wp.vec3(*map(float, trans)), wp.vec3(*map(float, eye)),
                          self._sh, self.n_sh, self._light, self.n_light, self._spec, self._lobes, self.n_lobes,
                          wp.array(means, dtype=wp.vec3, copy=False), wp.array(covs, dtype=wp.mat33, copy=False),
                          wp.array(colors, dtype=wp.vec3, copy=False)])
        if tensor:
            import torch

            means, covs, colors = (torch.from_numpy(x) for x in (means, covs, colors))
        return means, covs, colors if self.n_sh else None


# ------------------------------------------------------------------------------- fitting


@wp.func
def _rs(q: wp.vec4, s: wp.vec3):
    R = quat_to_rotmat(q)
    return wp.mat33(R[0, 0] * s[0], R[0, 1] * s[1], R[0, 2] * s[2],
                    R[1, 0] * s[0], R[1, 1] * s[1], R[1, 2] * s[2],
                    R[2, 0] * s[0], R[2, 1] * s[1], R[2, 2] * s[2])


@wp.kernel
def _skin_forward(w: wp.array2d(dtype=float), xyz: wp.array(dtype=wp.vec3), quats: wp.array(dtype=wp.vec4),
                  log_scales: wp.array(dtype=wp.vec3), A: wp.array(dtype=wp.mat33), At: wp.array(dtype=wp.vec3),
                  trans: wp.vec3, means: wp.array(dtype=wp.vec3), covs: wp.array(dtype=wp.mat33),
                  covs_canonical: wp.array(dtype=wp.mat33), Ms: wp.array(dtype=wp.mat33)):
    start = wp.tid() * CHUNK
    for i in range(start, wp.min(start + CHUNK, xyz.shape[0])):
        M = wp.mat33(0.0)
        t = wp.vec3(0.0)
        for j in range(w.shape[1]):
            M = M + w[i, j] * A[j]
            t = t + w[i, j] * At[j]
        s = log_scales[i]
        RS = _rs(wp.normalize(quats[i]), wp.vec3(wp.exp(s[0]), wp.exp(s[1]), wp.exp(s[2])))
        L = M * RS
        means[i] = M * xyz[i] + t + trans
        covs[i] = L * wp.transpose(L)
        covs_canonical[i] = RS * wp.transpose(RS)
        Ms[i] = M


@wp.kernel
def _skin_backward(w: wp.array2d(dtype=float), xyz: wp.array(dtype=wp.vec3), quats: wp.array(dtype=wp.vec4),
                   log_scales: wp.array(dtype=wp.vec3), A: wp.array(dtype=wp.mat33), At: wp.array(dtype=wp.vec3),
                   Ms: wp.array(dtype=wp.mat33), g_means: wp.array(dtype=wp.vec3), g_covs: wp.array(dtype=wp.mat33),
                   g_covs_canonical: wp.array(dtype=wp.mat33), g_Ms: wp.array(dtype=wp.mat33),
                   g_w: wp.array2d(dtype=float), g_xyz: wp.array(dtype=wp.vec3), g_quats: wp.array(dtype=wp.vec4),
                   g_log_scales: wp.array(dtype=wp.vec3)):
    start = wp.tid() * CHUNK
    for i in range(start, wp.min(start + CHUNK, xyz.shape[0])):
        M = Ms[i]
        x = xyz[i]
        s = log_scales[i]
        S = wp.vec3(wp.exp(s[0]), wp.exp(s[1]), wp.exp(s[2]))
        q = quats[i]
        qn = wp.normalize(q)
        R = quat_to_rotmat(qn)
        RS = _rs(qn, S)
        L = M * RS
        gm = g_means[i]
        gC = g_covs[i]
        gL = (gC + wp.transpose(gC)) * L  # cov = L Lᵀ
        gM = g_Ms[i] + wp.outer(gm, x) + gL * wp.transpose(RS)
        g_xyz[i] = wp.transpose(M) * gm
        gc = g_covs_canonical[i]
        gRS = wp.transpose(M) * gL + (gc + wp.transpose(gc)) * RS
        gR = wp.mat33(0.0)
        gs = wp.vec3(0.0)
        for r in range(3):
            for k in range(3):
                gR[r, k] = gRS[r, k] * S[k]
                gs[k] = gs[k] + gRS[r, k] * R[r, k] * S[k]  # d exp(s) / ds = exp(s)
        g_log_scales[i] = gs
        gqn = rotmat_vjp(qn, gR)
        g_quats[i] = (gqn - qn * wp.dot(qn, gqn)) / wp.length(q)
        for j in range(w.shape[1]):
            Aj = A[j]
            acc = wp.dot(gm, At[j])
            for r in range(3):
                for c in range(3):
                    acc = acc + gM[r, c] * Aj[r, c]
            g_w[i, j] = acc


@wp.kernel
def _colors_forward(sh: wp.array3d(dtype=float), means: wp.array(dtype=wp.vec3), Ms: wp.array(dtype=wp.mat33),
                    centres: wp.array(dtype=wp.vec3), n_sh: int, colors: wp.array2d(dtype=wp.vec3)):
    start = wp.tid() * CHUNK
    for i in range(start, wp.min(start + CHUNK, means.shape[0])):
        for c in range(centres.shape[0]):
            colors[c, i] = _sh_color(sh, i, n_sh, Ms[i], means[i] - centres[c])


@wp.kernel
def _colors_backward(sh: wp.array3d(dtype=float), means: wp.array(dtype=wp.vec3), Ms: wp.array(dtype=wp.mat33),
                     centres: wp.array(dtype=wp.vec3), n_sh: int, colors: wp.array2d(dtype=wp.vec3),
                     g_colors: wp.array2d(dtype=wp.vec3), g_sh: wp.array3d(dtype=float),
                     g_means: wp.array(dtype=wp.vec3), g_Ms: wp.array(dtype=wp.mat33)):
    start = wp.tid() * CHUNK
    for i in range(start, wp.min(start + CHUNK, means.shape[0])):
        M = Ms[i]
        gm = wp.vec3(0.0)
        gM = wp.mat33(0.0)
        g0 = wp.vec3(0.0)
        g1 = wp.vec3(0.0)
        g2 = wp.vec3(0.0)
        g3 = wp.vec3(0.0)
        for c in range(centres.shape[0]):
            col = colors[c, i]
            gc = g_colors[c, i]
            g = wp.vec3(wp.where(col[0] > 0.0, gc[0], 0.0), wp.where(col[1] > 0.0, gc[1], 0.0),
                        wp.where(col[2] > 0.0, gc[2], 0.0))  # through the clamp at 0
            g0 = g0 + SH_C0 * g
            if n_sh > 1:
                v = means[i] - centres[c]
                d = wp.transpose(M) * v
                n = wp.length(d)
                dn = d / n
                g1 = g1 - SH_C1 * dn[1] * g
                g2 = g2 + SH_C1 * dn[2] * g
                g3 = g3 - SH_C1 * dn[0] * g
                s1 = wp.vec3(sh[i, 1, 0], sh[i, 1, 1], sh[i, 1, 2])
                s2 = wp.vec3(sh[i, 2, 0], sh[i, 2, 1], sh[i, 2, 2])
                s3 = wp.vec3(sh[i, 3, 0], sh[i, 3, 1], sh[i, 3, 2])
                g_dn = SH_C1 * wp.vec3(-wp.dot(s3, g), -wp.dot(s1, g), wp.dot(s2, g))
                g_d = (g_dn - dn * wp.dot(dn, g_dn)) / n
                gM = gM + wp.outer(v, g_d)  # d = Mᵀ v
                gm = gm + M * g_d
        for k in range(3):
            g_sh[i, 0, k] = g0[k]
            if n_sh > 1:
                g_sh[i, 1, k] = g1[k]
                g_sh[i, 2, k] = g2[k]
                g_sh[i, 3, k] = g3[k]
        g_means[i] = gm
        g_Ms[i] = gM


def _launch(kernel, n, inputs):
    wp.launch(kernel, dim=(n + CHUNK - 1) // CHUNK, device="cpu", inputs=inputs)


_AUTOGRAD = None


def _autograd():
    """The fitting's two autograd functions, defined on first use: rendering with
    `GaussianPoser` never imports torch."""
    global _AUTOGRAD
    if _AUTOGRAD is not None:
        return _AUTOGRAD
    import torch

    def _vec(t, dtype):
        return wp.from_torch(t.detach().contiguous(), dtype=dtype)

    class SkinGaussians(torch.autograd.Function):
        @staticmethod
        def forward(ctx, w, xyz, quats, log_scales, transforms, trans):
            n = xyz.shape[0]
            A = transforms[:, :3, :3].contiguous()
            At = transforms[:, :3, 3].contiguous()
            means, covs, covc, Ms = torch.empty(n, 3), torch.empty(n, 3, 3), torch.empty(n, 3, 3), torch.empty(n, 3, 3)
            _launch(_skin_forward, n, [_vec(w, wp.float32), _vec(xyz, wp.vec3), _vec(quats, wp.vec4),
                                       _vec(log_scales, wp.vec3), _vec(A, wp.mat33), _vec(At, wp.vec3),
                                       wp.vec3(*trans.tolist()), _vec(means, wp.vec3), _vec(covs, wp.mat33),
                                       _vec(covc, wp.mat33), _vec(Ms, wp.mat33)])
            ctx.save_for_backward(w, xyz, quats, log_scales, A, At, Ms, covc)
            return means, covs, Ms, covc

        @staticmethod
        def backward(ctx, g_means, g_covs, g_Ms, g_covc):
            w, xyz, quats, log_scales, A, At, Ms, covc = ctx.saved_tensors
            n = xyz.shape[0]
            zero = (lambda g, *shape: torch.zeros(n, *shape) if g is None else g.contiguous())
            g_w, g_xyz, g_q, g_s = (torch.empty_like(x) for x in (w, xyz, quats, log_scales))
            _launch(_skin_backward, n, [_vec(w, wp.float32), _vec(xyz, wp.vec3), _vec(quats, wp.vec4),
                                        _vec(log_scales, wp.vec3), _vec(A, wp.mat33), _vec(At, wp.vec3), _vec(Ms, wp.mat33),
                                        _vec(zero(g_means, 3), wp.vec3), _vec(zero(g_covs, 3, 3), wp.mat33),
                                        _vec(zero(g_covc, 3, 3), wp.mat33), _vec(zero(g_Ms, 3, 3), wp.mat33),
                                        _vec(g_w, wp.float32), _vec(g_xyz, wp.vec3), _vec(g_q, wp.vec4),
                                        _vec(g_s, wp.vec3)])
            g_T = g_t = None
            if ctx.needs_input_grad[4] or ctx.needs_input_grad[5]:  # the pose's: a refined pose, in torch
                gm = zero(g_means, 3)
                # means = sum_j w_j (A_j x + t_j) + trans; M = sum_j w_j A_j; covs = M covc M^T
                G = gm[:, :, None] * xyz[:, None, :] + zero(g_Ms, 3, 3)
                gc = zero(g_covs, 3, 3)
                G = G + (gc + gc.transpose(1, 2)) @ Ms @ covc
                g_T = torch.zeros(A.shape[0], 4, 4)
                g_T[:, :3, :3] = torch.einsum("nj,nab->jab", w, G)
                g_T[:, :3, 3] = w.T @ gm
                g_t = gm.sum(0)
            return g_w, g_xyz, g_q, g_s, g_T, g_t


    class ViewColors(torch.autograd.Function):
        @staticmethod
        def forward(ctx, sh, means, Ms, centres):
            n, C = means.shape[0], centres.shape[0]
            colors = torch.empty(C, n, 3)
            sh = sh.contiguous()
            _launch(_colors_forward, n, [_vec(sh, wp.float32), _vec(means, wp.vec3), _vec(Ms, wp.mat33),
                                         _vec(centres.float(), wp.vec3), sh.shape[1], _vec(colors, wp.vec3)])
            ctx.save_for_backward(sh, means, Ms, centres, colors)
            return colors

        @staticmethod
        def backward(ctx, g_colors):
            sh, means, Ms, centres, colors = ctx.saved_tensors
            n = means.shape[0]
            g_sh, g_means, g_Ms = torch.zeros_like(sh), torch.empty_like(means), torch.empty_like(Ms)
            _launch(_colors_backward, n, [_vec(sh, wp.float32), _vec(means, wp.vec3), _vec(Ms, wp.mat33),
                                          _vec(centres.float(), wp.vec3), sh.shape[1], _vec(colors, wp.vec3),
                                          _vec(g_colors.contiguous(), wp.vec3), _vec(g_sh, wp.float32),
                                          _vec(g_means, wp.vec3), _vec(g_Ms, wp.mat33)])
            return g_sh, g_means, g_Ms, None

    _AUTOGRAD = (SkinGaussians, ViewColors)
    return _AUTOGRAD


def skin_gaussians(weights, xyz, quats, log_scales, transforms, trans):
    """`model.common.blend_skinning` in one kernel each way: weights (N, 24), xyz (N, 3), quats
    (N, 4) (any norm), log_scales (N, 3), transforms (24, 4, 4) and trans (3,) -> posed means
    (N, 3), covariances (N, 3, 3), the blended linear parts M (N, 3, 3) and the canonical
    covariances (N, 3, 3). Gradients reach the transforms and trans too (summed over the
    Gaussians in torch), when they need them: a fit that refines its poses."""
    from splat_cpu import init_warp

    init_warp()
    return _autograd()[0].apply(weights, xyz, quats, log_scales, transforms.float(), trans.float())


def view_colors(sh, means, Ms, centres):
    """SH colours of degree 0 or 1 ((N, 1 or 4, 3) coefficients) seen from camera centres
    (C, 3), view directions taken into canonical space by Mᵀ: (C, N, 3)."""
    if sh.shape[1] not in (1, 4):
        raise ValueError(f"view_colors: SH of degree 0 or 1 ((N, 1 or 4, 3)), got {tuple(sh.shape)}")
    from splat_cpu import init_warp

    init_warp()
    return _autograd()[1].apply(sh, means, Ms, centres.detach())
