"""Inverse kinematics: SMPL poses from joint positions (MDM, MLD, HumanML3D joints).

The analytic pass (:func:`joints_to_smpl`) computes each joint's global rotation top-down:

1. Rest skeleton. Generated motions do not keep bone lengths (MDM's vary by up to 10 % per
   bone), so unless ``rest_joints`` is given the rest skeleton takes the input's median bone
   lengths along SMPL's neutral rest directions. The pelvis and spine3 have several children
   whose rest offsets differ between skeletons; their offsets are estimated from the input:
   alternately the best per-frame rotation (step 2) and the mean, over frames, of each
   child's offset expressed in that rotation's frame.
2. Joints with several children (pelvis: hips and spine1; spine3: neck and collars) get, per
   frame, the rotation that best aligns the children's rest directions with the observed ones
   (Wahba's problem, solved by SVD as in Kabsch's algorithm). When the children's relative
   geometry changes over time, as in MDM's output, no rotation fits all of them exactly; this
   one spreads the misfit.
3. Limbs are hinges (hip-knee-ankle, shoulder-elbow-wrist). The upper joint aligns its bone
   and takes its twist from the bend: the hinge keeps the lower bone's component along its
   axis, which has two closed-form twist roots per frame, one bending forwards and one
   backwards. A Viterbi pass over frames picks the sequence that bends forwards where the
   limb is clearly bent, stays continuous, and does not buy a large twist with a slight bend.
   As the limb straightens the twist becomes unobservable; the twist sequence is then smoothed
   (:func:`_smooth_twist`) so that a change of bend plane across a straight pose is spread
   over the neighbouring frames instead of landing in one. The lower joint then turns about
   that hinge, with a residual swing so its bone direction is matched exactly.
4. The remaining single-child joints (spine1, spine2, neck, collars, ankles, wrists when
   hands are given) are swing-only: the smallest rotation taking the bone's direction under
   the parent's rotation onto the observed one. Their twist about the bone cannot be
   observed from positions and is kept at zero, as are the rotations of joints with no
   observed child (head, feet, wrists of 22-joint inputs, hands). The smallest rotation turns
   fast when a bone nears the opposite of its rest direction (a foot pointing up the shin),
   so such extreme poses can show jumps there.

An optional torch refinement (``refine=True``) then minimises the FK position error plus a
velocity-smoothness term, starting from the analytic solution.
"""

from __future__ import annotations

import math

import numpy as np

from bridge.motion import Motion, check_array
from bridge.rotations import (axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, quat_to_matrix,
                              rot6d_to_matrix)
from bridge.skeleton import NEUTRAL_REST_JOINTS, NUM_JOINTS, PARENTS, bone_offsets, forward_kinematics

__all__ = ["joints_to_smpl", "estimate_rest_skeleton", "rotation_between"]

# Joints with several children, which get the rotation that best fits all of them.
_MULTI = ((0, (1, 2, 3)), (9, (12, 13, 14)))
_ALTERNATIONS = 4
_REST_FRAMES = 2000  # frames, evenly spread, that estimate a long clip's rest skeleton
# Hinge limbs: (upper joint, middle joint, end joint, rest hinge axis in the T-pose).
# Knee flexion turns the shin backwards about +X; elbow flexion turns the forearm forwards
# (towards +Z), about -Y for the left arm (along +X) and +Y for the right arm (along -X).
_LIMBS = ((1, 4, 7, (1.0, 0, 0)), (2, 5, 8, (1.0, 0, 0)),
          (16, 18, 20, (0, -1.0, 0)), (17, 19, 21, (0, 1.0, 0)))
# Swing-only joints and the child that orients them; wrists only when hands are observed.
_SWINGS = ((3, 6), (6, 9), (12, 15), (13, 16), (14, 17), (7, 10), (8, 11))
_HAND_SWINGS = ((20, 22), (21, 23))
_STRAIGHT = np.sin(np.radians(20.0))
# Weight of the squared twist step (per frame at 20 fps) against the squared residual swing.
# On MDM's sample 0.1-1 all give the fewest jumps (benchmarks/motion.py); 0.01 or 3 give 2x more.
_TWIST_SMOOTH = 0.3


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotation_between(a, b):
    """Smallest rotations (..., 3, 3) taking directions a (..., 3) onto b (..., 3), numpy: the
    half-way quaternion; a half turn about an axis perpendicular to a where they are opposite."""
    a, b = _unit(np.asarray(a, dtype=np.float64)), _unit(np.asarray(b, dtype=np.float64))
    c = (a * b).sum(-1, keepdims=True)
    q = np.concatenate([1.0 + c, np.cross(a, b)], -1)
    # Opposite vectors: a half turn about any axis perpendicular to a.
    perp = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    q = np.where(1.0 + c < 1e-12, np.concatenate([np.zeros_like(c), _unit(perp)], -1), q)
    return quat_to_matrix(q)


def _choose_roots(roots, backwards, rho, w, penalty=2.0, twist_prior=0.1):
    """Viterbi over frames with two states (the two twist roots of a hinge limb).

    Cost: squared twist change between consecutive frames, weighted by how observable the
    twist is in both (``w``, 0 for a straight limb), plus ``penalty * rho^2`` for a root that
    bends the joint backwards (rho = sine of the bend). Switching roots is free where the limb
    is straight, so the chosen sequence bends forwards wherever the limb is clearly bent
    without introducing flips. ``twist_prior * phi^2`` keeps a slight bend from buying a
    large twist (hips and shoulders twist little: at a 45-degree bend a forward root still
    wins up to ~170 degrees of twist, at 10 degrees only up to ~35).
    """
    T = len(roots)
    unary = (penalty * rho[:, None] ** 2 * backwards + twist_prior * roots**2).tolist()
    # Two states: the recursion in Python floats, which for 2x2 steps is several times faster
    # than numpy's per-call overhead.
    weight = (w[1:] * w[:-1]).tolist()
    r = roots.tolist()
    c0, c1 = unary[0]
    back = [(0, 0)] * T
    tau = 2 * np.pi
    for t in range(1, T):
        (n0, n1), (p0, p1), wt = r[t], r[t - 1], weight[t - 1]
        j00 = wt * ((n0 - p0 + np.pi) % tau - np.pi) ** 2
        j01 = wt * ((n0 - p1 + np.pi) % tau - np.pi) ** 2
        j10 = wt * ((n1 - p0 + np.pi) % tau - np.pi) ** 2
        j11 = wt * ((n1 - p1 + np.pi) % tau - np.pi) ** 2
        a0, a1 = c0 + j00, c1 + j01  # into state 0 from 0, from 1
        b0, b1 = c0 + j10, c1 + j11
        u0, u1 = unary[t]
        back[t] = (0 if a0 <= a1 else 1, 0 if b0 <= b1 else 1)
        c0, c1 = min(a0, a1) + u0, min(b0, b1) + u1
    states = np.empty(T, dtype=np.int64)
    states[-1] = 0 if c0 <= c1 else 1
    for t in range(T - 1, 0, -1):
        states[t - 1] = back[t][states[t]]
    return states


def _smooth_twist(observed, w, rho, lam):
    """Twist angles (T,) of a hinge limb from its per-frame roots ``observed``.

    Minimises sum_t rho_t^2 (phi_t - o_t)^2 + lam * sum_t (phi_t - phi_{t-1})^2 + eps phi_t^2:
    a twist error of delta leaves the lower bone rho * delta off the hinge plane (taken up by
    the lower joint's residual swing), so the first term is that swing and the second the
    twist's speed. Where the limb passes through straight (rho -> 0) the twist is free and the
    change of bend plane is spread over the neighbouring frames instead of landing in one.
    ``o_t`` is the root unwrapped against a running estimate that only follows frames whose
    bend shows the plane (weight ``w``); nothing observed at all gives zero twist.
    """
    T = len(observed)
    # The recursions run on Python floats: per-element numpy calls cost ten times as much.
    obs, wl = observed.tolist(), w.tolist()
    o = [0.0] * T
    held, tau = 0.0, 2 * math.pi
    for t in range(T):
        o[t] = held + ((obs[t] - held + math.pi) % tau - math.pi)
        held = held + wl[t] * (o[t] - held)
    c = (rho**2 + 1e-6).tolist()
    # Tridiagonal normal equations, solved by the Thomas algorithm.
    diag = [c[t] + lam * (t > 0) + lam * (t < T - 1) for t in range(T)]
    off = -lam
    cp, dp = [0.0] * T, [0.0] * T
    cp[0], dp[0] = off / diag[0], c[0] * o[0] / diag[0]
    for t in range(1, T):
        m = diag[t] - off * cp[t - 1]
        cp[t] = off / m
        dp[t] = (c[t] * o[t] - off * dp[t - 1]) / m
    phi = [0.0] * T
    phi[-1] = dp[-1]
    for t in range(T - 2, -1, -1):
        phi[t] = dp[t] - cp[t] * phi[t + 1]
    phi = np.array(phi)
    return phi


def _wrap(x):
    return np.arctan2(np.sin(x), np.cos(x))


def _axis_rotation(axis, angle):
    """Rotations (..., 3, 3) by ``angle`` about unit ``axis``."""
    return axis_angle_to_matrix(axis * angle[..., None])


def _mv(R, v):
    return np.einsum("...ij,...j->...i", R, v)


def _best_rotation(P, off, parent, children):
    """Per-frame rotation (T, 3, 3) best aligning the children's rest offset directions with
    the observed ones (Wahba's problem, solved by SVD as in Kabsch's algorithm)."""
    obs = np.stack([_unit(P[:, c] - P[:, parent]) for c in children], 1)  # (T, C, 3)
    ref = np.stack([_unit(off[c]) for c in children], 0)  # (C, 3)
    U, _, Vt = np.linalg.svd(np.einsum("tci,cj->tij", obs, ref))
    D = np.ones((len(P), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[:, None, :]) @ Vt


def estimate_rest_skeleton(joints) -> np.ndarray:
    """(24, 3) rest skeleton for joint positions (T, 22 or 24, 3); see the module docstring."""
    P = np.asarray(joints, dtype=np.float64)
    if len(P) > _REST_FRAMES:  # medians and means settle long before: spare long clips the SVDs
        P = P[np.linspace(0, len(P) - 1, _REST_FRAMES).round().astype(int)]
    J = P.shape[1]
    tmpl = bone_offsets(NEUTRAL_REST_JOINTS)
    off = tmpl.copy()
    # 1. Median bone lengths along the template's rest directions.
    for j in range(1, J):
        length = np.median(np.linalg.norm(P[:, j] - P[:, PARENTS[j]], axis=-1))
        off[j] = tmpl[j] / np.linalg.norm(tmpl[j]) * length
    if J < NUM_JOINTS:  # no hands observed: scale the template's by the forearm ratio
        for hand, wrist in ((22, 20), (23, 21)):
            off[hand] = tmpl[hand] * np.linalg.norm(off[wrist]) / np.linalg.norm(tmpl[wrist])
    # 2. Children of multi-child joints: alternate the best per-frame rotation and the mean
    #    offset in that rotation's frame (each step lowers the misfit; a few suffice).
    for parent, children in _MULTI:
        for _ in range(_ALTERNATIONS):
            G = _best_rotation(P, off, parent, children)
            for c in children:
                off[c] = np.einsum("tji,tj->ti", G, P[:, c] - P[:, parent]).mean(0)
    rest = off.copy()
    for j in range(1, NUM_JOINTS):
        rest[j] = rest[PARENTS[j]] + off[j]
    return rest


def _global_rotations(P, rest, fps=20.0):
    T, J = P.shape[:2]
    off = bone_offsets(rest)
    G = np.zeros((T, NUM_JOINTS, 3, 3))

    def swing(j, c):
        p = PARENTS[j]
        predicted = _mv(G[:, p], np.broadcast_to(_unit(off[c]), (T, 3)))
        G[:, j] = rotation_between(predicted, _unit(P[:, c] - P[:, j])) @ G[:, p]

    def limb(a, b, c, h0):
        p = PARENTS[a]
        d0, e0 = _unit(off[b]), _unit(off[c])
        h0 = np.asarray(h0)
        h0 = _unit(h0 - (h0 @ d0) * d0)
        d, e = _unit(P[:, b] - P[:, a]), _unit(P[:, c] - P[:, b])
        # Zero-twist candidate: the parent's rotation followed by the bone's swing.
        G0 = rotation_between(_mv(G[:, p], np.broadcast_to(d0, (T, 3))), d) @ G[:, p]
        a0 = _mv(G0, np.broadcast_to(h0, (T, 3)))
        b0 = np.cross(d, a0)
        # Twist phi about d puts the hinge at a(phi) = cos(phi) a0 + sin(phi) b0. A hinge keeps
        # the lower bone's component along its axis, so solve e . a(phi) = e0 . h0 =: k, i.e.
        # rho cos(phi - base) = k: two roots per frame.
        A, B = (e * a0).sum(-1), (e * b0).sum(-1)
        rho = np.hypot(A, B)
        base = np.arctan2(B, A)
        delta = np.arccos(np.clip((e0 @ h0) / np.maximum(rho, 1e-12), -1.0, 1.0))
        roots = np.stack([_wrap(base - delta), _wrap(base + delta)], -1)  # (T, 2)
        # Which root: the two differ in the sign of the flexion; choose the sequence over time
        # that is continuous and bends the joint forwards (see _choose_roots).
        de = np.cross(d, e)
        flex = np.cos(roots) * (de * a0).sum(-1, keepdims=True) + np.sin(roots) * (de * b0).sum(-1, keepdims=True)
        # A straight limb has no bend plane, so its twist is unobservable: below a 20-degree
        # bend the twist (relative to the zero-twist rotation) holds its last observed value.
        # The bend that shows the hinge plane is rho_eff: the lower bone's offset from the upper
        # bone's line less its fixed component k along the axis (the rest pose's own bend).
        rho_eff = np.sqrt(np.maximum(rho**2 - (e0 @ h0) ** 2, 0.0))
        w = np.clip(rho_eff / _STRAIGHT, 0.0, 1.0)
        w = w * w * (3 - 2 * w)
        observed = roots[np.arange(T), _choose_roots(roots, flex < 0, rho_eff, w)]
        phi = _smooth_twist(observed, w, rho_eff, _TWIST_SMOOTH * (fps / 20.0) ** 2)
        hinge = np.cos(phi)[:, None] * a0 + np.sin(phi)[:, None] * b0
        G[:, a] = _axis_rotation(d, phi) @ G0
        # The lower joint turns about the hinge, then a residual swing (identity when the hinge
        # condition holds) matches the bone direction exactly.
        u = _mv(G[:, a], np.broadcast_to(e0, (T, 3)))
        u_perp = u - (u * hinge).sum(-1, keepdims=True) * hinge
        v_perp = e - (e * hinge).sum(-1, keepdims=True) * hinge
        psi = np.arctan2((np.cross(u_perp, v_perp) * hinge).sum(-1), (u_perp * v_perp).sum(-1))
        Gb = _axis_rotation(hinge, psi) @ G[:, a]
        G[:, b] = rotation_between(_mv(Gb, np.broadcast_to(e0, (T, 3))), e) @ Gb

    multi = dict(_MULTI)
    limbs = {l[0]: l for l in _LIMBS}
    middles = {l[1] for l in _LIMBS}  # solved with their limb's upper joint
    swings = dict(_SWINGS + (_HAND_SWINGS if J == NUM_JOINTS else ()))
    for j in range(NUM_JOINTS):  # parents come before children in SMPL's order
        if j in multi:
            G[:, j] = _best_rotation(P, off, j, multi[j])
        elif j in limbs:
            limb(*limbs[j])
        elif j in swings:
            swing(j, swings[j])
        elif j not in middles:
            G[:, j] = G[:, PARENTS[j]]
    return G


def _refine(P, R_local, trans, rest, fps, iters, smooth):
    import torch  # the analytic solve needs no torch; only this refinement does

    J = P.shape[1]
    target = torch.from_numpy(P)
    d6 = torch.from_numpy(matrix_to_rot6d(R_local)).requires_grad_(True)
    tr = torch.from_numpy(trans.copy()).requires_grad_(True)
    rest_t = torch.from_numpy(rest)
    opt = torch.optim.Adam([d6, tr], lr=2e-3)
    dt2 = (fps / 20.0) ** 2  # smoothness weight defined per second, not per frame
    for _ in range(iters):
        opt.zero_grad()
        _, joints = forward_kinematics(rot6d_to_matrix(d6), rest_t, tr)
        loss = (joints[:, :J] - target).square().sum(-1).mean()
        if len(P) > 1:
            loss = loss + smooth * dt2 * (d6[1:] - d6[:-1]).square().sum(-1).mean()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return rot6d_to_matrix(d6).numpy(), tr.detach().numpy()


def joints_to_smpl(joints, *, fps: float, rest_joints=None, refine: bool = False,
                   refine_iters: int = 100, smooth: float = 1e-3) -> Motion:
    """SMPL poses (a :class:`~bridge.motion.Motion`) from joint positions (T, 22 or 24, 3).

    ``joints`` are in metres, Y up, SMPL joint order (HumanML3D's 22 are SMPL's first 22).
    ``rest_joints`` (24, 3) fixes the skeleton; by default it is estimated from the input
    (:func:`estimate_rest_skeleton`) and returned as ``Motion.rest_joints``, so that
    ``motion.joints()`` reproduces the input. ``refine`` runs ``refine_iters`` Adam steps on
    the FK position error plus ``smooth`` times the squared 6D velocity.
    """
    P = check_array(joints, "joints", (None, None, 3), source="joints_to_smpl").astype(np.float64)
    if P.shape[1] not in (22, NUM_JOINTS):
        raise ValueError(f"joints_to_smpl: joints: expected 22 or 24 joints (SMPL order), found {P.shape[1]}")
    if len(P) == 0:
        raise ValueError("joints_to_smpl: joints: expected at least one frame, found 0")
    rest = estimate_rest_skeleton(P) if rest_joints is None else \
        check_array(rest_joints, "rest_joints", (NUM_JOINTS, 3), source="joints_to_smpl").astype(np.float64)
    G = _global_rotations(P, rest, fps)
    R_local = G.copy()
    R_local[:, 1:] = np.swapaxes(G[:, list(PARENTS[1:])], -1, -2) @ G[:, 1:]
    trans = P[:, 0] - rest[0]
    if refine:
        R_local, trans = _refine(P, R_local, trans, rest, fps, refine_iters, smooth)
    return Motion(poses=matrix_to_axis_angle(R_local), trans=trans, fps=fps, rest_joints=rest,
                  source_format="joints")
