"""Compiled faces of the VSCMG laws for the simulation loop (numba; numpy where numba is absent).

The laws of :mod:`eqv.vscmg.closed_loop` run at every RK4 stage of a 500 s study: 40 000 evaluations
per run. The reference formulas are the validated numpy functions of :mod:`controllers.vscmg` and
:mod:`controllers.cmg`; the kernels here compute the same quantities from the raw state in one
compiled call, without validation (the law factories validate their parameters once, the loop checks
its states), and the tests hold them to the reference at 1e-12 relative. Each kernel returns the
command's arrays; :mod:`eqv.vscmg.closed_loop` wraps them into a :class:`~eqv.vscmg.closed_loop.Command`.

Frames are rows, as in :func:`eqv.vscmg.model.gimbal_frames`: ``g_s0``, ``g_t0``, ``g_g`` are (N, 3).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from controllers.vscmg import RANK_TOL
from eqv.nbcopy import copy1

try:  # numba is a core dependency; the numpy fallback keeps an install without it working
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None  # type: ignore[assignment]

__all__ = [
    "velocity_command",
    "acceleration_command",
    "cmg_command",
    "mixed_qfrc",
    "hub_state",
    "velocity_level_rates",
    "null_command",
    "recorded_terms",
    "hub_states",
    "recorded_rows",
    "velocity_rows",
    "acceleration_rows",
    "cmg_rows",
    "null_rows",
    "NULL_KINDS",
    "FACE_KINDS",
    "face_row",
    "face_failure",
    "steering_face",
]

_SINGULAR = (
    "[Q][W][Q]^T is singular: [Q] (or its weighted columns) is rank-deficient; the gimbal axes must not "
    "all be parallel and at least 3 weighted columns must span 3-D space"
)


def _frames(g_s0: np.ndarray, g_t0: np.ndarray, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spin and transverse axes (N, 3) at gimbal angles ``gamma``.  # (4.1), (4.2)"""
    n = gamma.shape[0]
    gs, gt = np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        c, s = math.cos(gamma[i]), math.sin(gamma[i])
        for k in range(3):
            gs[i, k] = c * g_s0[i, k] + s * g_t0[i, k]  # (4.1)
            gt[i, k] = -s * g_s0[i, k] + c * g_t0[i, k]  # (4.2)
    return gs, gt


def _det3(A: np.ndarray) -> float:
    return (
        A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
        - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
        + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
    )


_NOT_SPD = "a matrix that must be symmetric positive definite is not (numerically): a singular configuration"


def _spd_solve(A: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """``x = A^-1 b`` of the leading n x n block of a symmetric positive-definite A by Cholesky,
    ``A = L L^T`` from A's lower triangle (no copy of A; a small system costs tens of ns, LAPACK's call
    about 0.7 us here). ValueError where a pivot is not positive (A singular or indefinite)."""
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            raise ValueError(_NOT_SPD)
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    x = np.empty(n)
    for i in range(n):  # L y = b
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


def _gram(D: np.ndarray) -> np.ndarray:
    """``D D^T`` (3, 3) of a (3, m) matrix."""
    G = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            s = 0.0
            for j in range(D.shape[1]):
                s += D[a, j] * D[b, j]
            G[a, b] = s
    return G


def _orthogonality(D1: np.ndarray, L_r: np.ndarray, h_bar: float) -> float:
    """``O = |[D1]^T L_r|^2 / (h_bar^2 |L_r|^2)``, 0 for ``L_r = 0``.  # (4.73), (4.74)"""
    n2 = L_r[0] * L_r[0] + L_r[1] * L_r[1] + L_r[2] * L_r[2]
    if n2 == 0.0:
        return 0.0
    p2 = 0.0
    for j in range(D1.shape[1]):
        p = D1[0, j] * L_r[0] + D1[1, j] * L_r[1] + D1[2, j] * L_r[2]
        p2 += p * p
    return p2 / (n2 * h_bar * h_bar)


def _min_norm(Q: np.ndarray, w: np.ndarray, L_r: np.ndarray) -> np.ndarray:
    """``[W][Q]^T ([Q][W][Q]^T)^{-1} L_r``; ValueError when [Q][W][Q]^T is singular.  # (4.69)"""
    m = Q.shape[1]
    A = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            s = 0.0
            for j in range(m):
                s += Q[a, j] * w[j] * Q[b, j]
            A[a, b] = s
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    if not (tr > 0 and _det3(A) > RANK_TOL * tr**3):
        raise ValueError(_SINGULAR)
    y = _spd_solve(A, L_r, 3)
    eta = np.empty(m)
    for j in range(m):
        eta[j] = w[j] * (Q[0, j] * y[0] + Q[1, j] * y[1] + Q[2, j] * y[2])  # (4.69)
    return eta


def _regulator_torque(K: float, P: np.ndarray, sigma: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``L_r = K sigma + [P] omega`` with a (3, 3) gain.  # (4.61)"""
    L = np.empty(3)
    for a in range(3):
        L[a] = K * sigma[a] + (P[a, 0] * omega[0] + P[a, 1] * omega[1] + P[a, 2] * omega[2])
    return L


def _times(Q: np.ndarray, x: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """``Q[:, lo:hi] @ x`` (3,)."""
    out = np.zeros(3)
    for a in range(3):
        s = 0.0
        for j in range(lo, hi):
            s += Q[a, j] * x[j - lo]
        out[a] = s
    return out


def _regulator_Q(
    gs: np.ndarray, gt: np.ndarray, Js: np.ndarray, Jt: np.ndarray, Omega: np.ndarray, omega: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``[Q] = [D0  D1 - D2]`` (3, 2N) and ``[D1]`` of the regulator matrices.  # (4.62), (4.63)"""
    n = gs.shape[0]
    Q, D1 = np.empty((3, 2 * n)), np.empty((3, n))
    for i in range(n):
        ws = gs[i, 0] * omega[0] + gs[i, 1] * omega[1] + gs[i, 2] * omega[2]  # (4.18)
        d1 = Js[i] * (Omega[i] + ws)  # (4.62b)
        d2 = Jt[i] * ws  # (4.62c)
        for a in range(3):
            Q[a, i] = gs[i, a] * Js[i]  # (4.62a)
            D1[a, i] = gt[i, a] * d1
            Q[a, n + i] = gt[i, a] * d1 - gt[i, a] * d2  # (4.63)
    return Q, D1


def _steering(
    Q: np.ndarray, D1: np.ndarray, L_r: np.ndarray, Ws0: np.ndarray, Wg: np.ndarray, mu: float, h_bar: float
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """``eta_dot`` of (4.69) with the weights (4.72), the weights, delta (4.70) and O (4.73)."""
    n = D1.shape[1]
    delta = _det3(_gram(D1)) / (h_bar * h_bar)  # (4.70), (4.71)
    w = np.empty(2 * n)
    e = math.exp(-mu * delta)
    for i in range(n):
        w[i] = Ws0[i] * e  # (4.72)
        w[n + i] = Wg[i]
    return _min_norm(Q, w, L_r), w, delta, _orthogonality(D1, L_r, h_bar)


def _velocity_command(
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    Js: np.ndarray,
    K: float,
    P: np.ndarray,
    Ws0: np.ndarray,
    Wg: np.ndarray,
    mu: float,
    h_bar: float,
    sigma: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float, np.ndarray]:
    """Velocity steering (4.69) of the regulator (4.61) with [Q] = [D0 D1] (J_t, J_g neglected).

    Returns ``(Omega_dot, gamma_dot, L_r, L_a, delta, O, W_s)``.
    """
    n = gamma.shape[0]
    gs, gt = _frames(g_s0, g_t0, gamma)
    L_r = _regulator_torque(K, P, sigma, omega)  # (4.61)
    Q, D1 = _regulator_Q(gs, gt, Js, np.zeros(n), Omega, omega)  # (4.66)
    eta, w, delta, O = _steering(Q, D1, L_r, Ws0, Wg, mu, h_bar)
    return eta[:n].copy(), eta[n:].copy(), L_r, _times(Q, eta, 0, 2 * n), delta, O, w[:n].copy()


def _acceleration_command(
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    g_g: np.ndarray,
    Js: np.ndarray,
    Jt: np.ndarray,
    Jg: np.ndarray,
    K: float,
    P: np.ndarray,
    K_gd: float,
    Ws0: np.ndarray,
    Wg: np.ndarray,
    mu: float,
    h_bar: float,
    sigma: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    gamma_dot: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float, np.ndarray]:
    """Acceleration steering (4.83) with [Q] = [D0 D], [D] = D1 - D2 (erratum).

    Returns ``(Omega_dot, gamma_ddot, L_r, L_a, delta, O, gamma_dot_d)``; ``L_a`` is the torque of the
    constraint (4.75) with the actual gimbal rates and ``[B] gamma_ddot``.
    """
    n = gamma.shape[0]
    gs, gt = _frames(g_s0, g_t0, gamma)
    L_r = _regulator_torque(K, P, sigma, omega)  # (4.61)
    Q, D1 = _regulator_Q(gs, gt, Js, Jt, Omega, omega)  # (4.77)
    eta, _, delta, O = _steering(Q, D1, L_r, Ws0, Wg, mu, h_bar)  # (4.76)
    Omega_dot, gdd = eta[:n].copy(), np.empty(n)
    for i in range(n):
        gdd[i] = K_gd * (eta[n + i] - gamma_dot[i])  # (4.83)
    L_a = _times(Q, Omega_dot, 0, n) + _times(Q, gamma_dot, n, 2 * n)
    for a in range(3):
        for i in range(n):
            L_a[a] += g_g[i, a] * Jg[i] * gdd[i]  # [B] gamma_ddot, (4.62d), (4.75)
    return Omega_dot, gdd, L_r, L_a, delta, O, eta[n:].copy()


def _cmg_command(
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    Js: np.ndarray,
    K: float,
    P: np.ndarray,
    alpha0: float,
    O0: float,
    dP0: float,
    h_bar: float,
    sigma: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float, float]:
    """Oh and Vadali's modified SRSL (4.92)-(4.95) for the regulator (4.61); ``P`` the (3,) nominal diagonal.

    Returns ``(gamma_dot, L_r, L_a, delta, O, alpha, dP)``.
    """
    n = gamma.shape[0]
    _, gt = _frames(g_s0, g_t0, gamma)
    D1 = np.empty((3, n))
    for i in range(n):
        h = Js[i] * Omega[i]
        for a in range(3):
            D1[a, i] = gt[i, a] * h  # classical [D1]
    G = _gram(D1)
    delta = _det3(G) / (h_bar * h_bar)  # (4.70), (4.71)
    L0 = np.empty(3)
    for a in range(3):
        L0[a] = K * sigma[a] + P[a] * omega[a]  # (4.61) with the nominal gain
    O = _orthogonality(D1, L0, h_bar)  # (4.73)
    dP = dP0 * (O0 - O) / O0 if O < O0 else 0.0  # (4.95)
    Pm = np.empty((3, 3))  # (4.94)
    Pm[0, 0], Pm[0, 1], Pm[0, 2] = P[0], -dP, dP
    Pm[1, 0], Pm[1, 1], Pm[1, 2] = dP, P[1], -dP
    Pm[2, 0], Pm[2, 1], Pm[2, 2] = -dP, dP, P[2]
    L_r = _regulator_torque(K, Pm, sigma, omega)
    alpha = alpha0 * math.exp(-delta)  # (4.93)
    for a in range(3):
        G[a, a] += alpha
    y = _spd_solve(G, L_r, 3)  # G + alpha [I], alpha > 0
    gd = np.empty(n)
    for i in range(n):
        gd[i] = D1[0, i] * y[0] + D1[1, i] * y[1] + D1[2, i] * y[2]  # (4.92)
    return gd, L_r, _times(D1, gd, 0, n), delta, O, alpha, dP


def _mixed_qfrc(
    M: np.ndarray, net: np.ndarray, gimbal_dofs: np.ndarray, wheel_dofs: np.ndarray, gdd: np.ndarray, Omd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Motor forces of prescribed gimbal/wheel accelerations with the hub (dofs 0-5) free and unloaded.

    ``qacc_h = M_hh^-1 (net_h - M_hj qacc_j)``, ``f_j = M_jh qacc_h + M_jj qacc_j - net_j`` with
    ``net = passive - bias``. Returns ``(qfrc, qacc)``, each (nv,).
    """
    nv = net.shape[0]
    a = np.zeros(nv)
    for i in range(gdd.shape[0]):
        a[gimbal_dofs[i]] = gdd[i]
        a[wheel_dofs[i]] = Omd[i]
    r = np.empty(6)
    for h in range(6):
        s = net[h]
        for j in range(6, nv):
            s -= M[h, j] * a[j]
        r[h] = s
    copy1(a[:6], _spd_solve(M, r, 6))  # the hub block of M
    f = np.zeros(nv)
    for j in range(6, nv):
        s = 0.0
        for k in range(nv):
            s += M[j, k] * a[k]
        f[j] = s - net[j]
    return f, a


def _hub_state(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The short MRP set (2.31) of the hub quaternion ``q[3:7]`` (|sigma| <= 1) and omega = ``v[3:6]``."""
    nb = math.sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6])
    b0 = q[3] / nb
    sgn = -1.0 if b0 < 0 else 1.0  # the same attitude; the short set
    sigma = np.empty(3)
    for k in range(3):
        sigma[k] = (sgn * q[4 + k] / nb) / (1.0 + sgn * b0)  # (2.31)
    return sigma, v[3:6].copy()


def _velocity_level_rates(
    I_s: np.ndarray,
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    g_g: np.ndarray,
    Js: np.ndarray,
    sigma: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    Omega: np.ndarray,
    gamma_dot: np.ndarray,
    Omega_dot: np.ndarray,
    L: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(sigma_dot, omega_dot)`` of section 4.3.1's model: (4.38) with J_t = J_g = 0, and (2.41)."""
    n = gamma.shape[0]
    gs, gt = _frames(g_s0, g_t0, gamma)
    I_tot = I_s.copy()
    rhs = L.copy()
    for i in range(n):
        ws = gs[i, 0] * omega[0] + gs[i, 1] * omega[1] + gs[i, 2] * omega[2]
        wt = gt[i, 0] * omega[0] + gt[i, 1] * omega[1] + gt[i, 2] * omega[2]
        wg = g_g[i, 0] * omega[0] + g_g[i, 1] * omega[1] + g_g[i, 2] * omega[2]
        tau_s = Js[i] * (Omega_dot[i] + gamma_dot[i] * wt)  # (4.37a)
        tau_t = Js[i] * (Omega[i] + ws) * gamma_dot[i] + Js[i] * Omega[i] * wg  # (4.37b)
        tau_g = -Js[i] * Omega[i] * wt  # (4.37c)
        for a in range(3):
            rhs[a] -= gs[i, a] * tau_s + gt[i, a] * tau_t + g_g[i, a] * tau_g
            for b in range(3):
                I_tot[a, b] += Js[i] * gs[i, a] * gs[i, b]  # (4.36), J_t = J_g = 0
    Iw = np.empty(3)
    for a in range(3):
        Iw[a] = I_tot[a, 0] * omega[0] + I_tot[a, 1] * omega[1] + I_tot[a, 2] * omega[2]
    rhs[0] -= omega[1] * Iw[2] - omega[2] * Iw[1]  # - omega x [I] omega, (4.38)
    rhs[1] -= omega[2] * Iw[0] - omega[0] * Iw[2]
    rhs[2] -= omega[0] * Iw[1] - omega[1] * Iw[0]
    s2 = sigma[0] * sigma[0] + sigma[1] * sigma[1] + sigma[2] * sigma[2]
    sw = sigma[0] * omega[0] + sigma[1] * omega[1] + sigma[2] * omega[2]
    sd = np.empty(3)
    cr = (
        sigma[1] * omega[2] - sigma[2] * omega[1],
        sigma[2] * omega[0] - sigma[0] * omega[2],
        sigma[0] * omega[1] - sigma[1] * omega[0],
    )
    for a in range(3):
        sd[a] = 0.25 * ((1.0 - s2) * omega[a] + 2.0 * cr[a] + 2.0 * sigma[a] * sw)  # (2.41)
    return sd, _spd_solve(I_tot, rhs, 3)


def _recorded_terms(
    I_s: np.ndarray,
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    g_g: np.ndarray,
    Js: np.ndarray,
    Jt: np.ndarray,
    Jg: np.ndarray,
    I_Ws: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    gamma_dot: np.ndarray,
    Omega: np.ndarray,
    Omega_dot: np.ndarray,
    omega_dot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The recorded torques and momenta of :func:`eqv.vscmg.closed_loop.run_mujoco` at one state.

    Returns ``(L_a_actual, h_spin, h_gimbal, hub_torque)``: ``[D0] Omega_dot + [D1] gamma_dot`` of the
    regulator matrices with J_t = J_g = 0 (4.62), ``[G_s] I_Ws Omega``, ``[G_g] J_g gamma_dot`` and
    ``[I] omega_dot + omega x [I] omega`` with the total inertia (4.36) (the torque of (4.38)).
    """
    n = gamma.shape[0]
    gs, gt = _frames(g_s0, g_t0, gamma)
    L_a, h_s, h_g = np.zeros(3), np.zeros(3), np.zeros(3)
    I_tot = I_s.copy()
    for i in range(n):
        ws = gs[i, 0] * omega[0] + gs[i, 1] * omega[1] + gs[i, 2] * omega[2]  # (4.18)
        d1 = Js[i] * (Omega[i] + ws)  # (4.62b)
        for a in range(3):
            L_a[a] += gs[i, a] * Js[i] * Omega_dot[i] + gt[i, a] * d1 * gamma_dot[i]  # (4.62a), (4.62b)
            h_s[a] += gs[i, a] * I_Ws[i] * Omega[i]
            h_g[a] += g_g[i, a] * Jg[i] * gamma_dot[i]
            for b in range(3):  # (4.36)
                I_tot[a, b] += Js[i] * gs[i, a] * gs[i, b] + Jt[i] * gt[i, a] * gt[i, b] + Jg[i] * g_g[i, a] * g_g[i, b]
    Iw, tq = np.empty(3), np.empty(3)
    for a in range(3):
        Iw[a] = I_tot[a, 0] * omega[0] + I_tot[a, 1] * omega[1] + I_tot[a, 2] * omega[2]
        tq[a] = I_tot[a, 0] * omega_dot[0] + I_tot[a, 1] * omega_dot[1] + I_tot[a, 2] * omega_dot[2]
    tq[0] += omega[1] * Iw[2] - omega[2] * Iw[1]
    tq[1] += omega[2] * Iw[0] - omega[0] * Iw[2]
    tq[2] += omega[0] * Iw[1] - omega[1] * Iw[0]
    return L_a, h_s, h_g, tq


#: Null-motion kinds of :func:`null_command` (the order of :data:`eqv.vscmg.closed_loop.NULL_MOTION_KINDS`).
NULL_KINDS = ("vscmg", "cmg", "rw")


def _null_command(
    kind: int,
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    Js: np.ndarray,
    w: np.ndarray,
    Omega_f: np.ndarray,
    gamma_f: np.ndarray,
    k_e: float,
    a_RW: float,
    a_CMG: float,
    alpha0: float,
    h_bar: float,
    omega: np.ndarray,
    gamma: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Null motion of kind ``NULL_KINDS[kind]`` with [Q] = [D0 D1] (J_t, J_g neglected) and constant [W].

    ``"vscmg"``: ``eta_dot = k_e [tau] [A] (eta_f - eta)`` (4.84)-(4.91); ``"cmg"``: the classical CMG
    null motion with the SR inverse, ``alpha = alpha0 exp(-delta(D1_cmg))`` (4.93), wheels constant;
    ``"rw"``: ``Omega_dot = k_e ([I] - [D0]^+ [D0])(Omega_f - Omega)``, gimbals held. Returns
    ``(Omega_dot, gamma_dot, L_a, delta, null_residual)`` with ``L_a = [Q] eta_dot`` and the residual
    ``|L_a| / (|Q|_F |eta_dot|)``.
    """
    n = gamma.shape[0]
    gs, gt = _frames(g_s0, g_t0, gamma)
    Q, D1 = _regulator_Q(gs, gt, Js, np.zeros(n), Omega, omega)  # (4.62), (4.66)
    delta = _det3(_gram(D1)) / (h_bar * h_bar)  # (4.70), (4.71)
    Od, gd = np.zeros(n), np.zeros(n)
    if kind == 0:
        e = np.empty(2 * n)  # (4.85)
        for i in range(n):
            e[i] = a_RW * (Omega_f[i] - Omega[i])
            e[n + i] = a_CMG * (gamma_f[i] - gamma[i])
        Qe = _times(Q, e, 0, 2 * n)
        p = _min_norm(Q, w, Qe)  # [W][Q]^T ([Q][W][Q]^T)^-1 [Q] e
        for i in range(n):
            Od[i] = k_e * (e[i] - p[i])  # (4.84), (4.91)
            gd[i] = k_e * (e[n + i] - p[n + i])
    elif kind == 1:
        for i in range(n):
            h = Js[i] * Omega[i]
            for a in range(3):
                Q[a, n + i] = gt[i, a] * h  # the classical CMG [D1]
        Dc = Q[:, n:].copy()
        G = _gram(Dc)
        alpha = alpha0 * math.exp(-_det3(G))  # (4.93), delta of the CMG matrix (h_bar = 1)
        for a in range(3):
            G[a, a] += alpha
        eg = np.empty(n)
        for i in range(n):
            eg[i] = gamma_f[i] - gamma[i]
        y = _spd_solve(G, _times(Dc, eg, 0, n), 3)
        for i in range(n):
            gd[i] = k_e * (eg[i] - (Dc[0, i] * y[0] + Dc[1, i] * y[1] + Dc[2, i] * y[2]))
    else:
        D0 = Q[:, :n].copy()
        eo = np.empty(n)
        for i in range(n):
            eo[i] = Omega_f[i] - Omega[i]
        corr = np.linalg.pinv(D0) @ _times(D0, eo, 0, n)
        for i in range(n):
            Od[i] = k_e * (eo[i] - corr[i])
    eta = np.concatenate((Od, gd))
    L_a = _times(Q, eta, 0, 2 * n)
    qn, en = 0.0, 0.0
    for a in range(3):
        for j in range(2 * n):
            qn += Q[a, j] * Q[a, j]
    for j in range(2 * n):
        en += eta[j] * eta[j]
    la = math.sqrt(L_a[0] * L_a[0] + L_a[1] * L_a[1] + L_a[2] * L_a[2])
    return Od, gd, L_a, delta, la / max(math.sqrt(qn) * math.sqrt(en), 1e-300)


def _compile(f: Any) -> Any:
    return f if _numba is None else _numba.njit(cache=True, nogil=True)(f)


if _numba is not None:
    _frames = _numba.njit(cache=True, inline="always")(_frames)
    _det3 = _numba.njit(cache=True, inline="always")(_det3)
    _spd_solve = _numba.njit(cache=True)(_spd_solve)
    _gram = _numba.njit(cache=True, inline="always")(_gram)
    _orthogonality = _numba.njit(cache=True)(_orthogonality)
    _min_norm = _numba.njit(cache=True)(_min_norm)
    _regulator_torque = _numba.njit(cache=True, inline="always")(_regulator_torque)
    _times = _numba.njit(cache=True, inline="always")(_times)
    _regulator_Q = _numba.njit(cache=True)(_regulator_Q)
    _steering = _numba.njit(cache=True)(_steering)

velocity_command = _compile(_velocity_command)
acceleration_command = _compile(_acceleration_command)
cmg_command = _compile(_cmg_command)
mixed_qfrc = _compile(_mixed_qfrc)
hub_state = _compile(_hub_state)
velocity_level_rates = _compile(_velocity_level_rates)
null_command = _compile(_null_command)
recorded_terms = _compile(_recorded_terms)


# ----------------------------------------------------------------------------- the same kernels over k rows
# One compiled call for the k rows of a batch (leading axis = run): each row is the one-state kernel's,
# called on that row, so the numbers are the one-state kernel's bit for bit.
def _hub_states(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`hub_state` of k rows q (k, nq), v (k, nv): sigma (k, 3) (2.31) and omega (k, 3)."""
    k = q.shape[0]
    sigma, omega = np.empty((k, 3)), np.empty((k, 3))
    for r in range(k):
        sigma[r], omega[r] = hub_state(q[r], v[r])
    return sigma, omega


def _recorded_rows(
    I_s: np.ndarray,
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    g_g: np.ndarray,
    Js: np.ndarray,
    Jt: np.ndarray,
    Jg: np.ndarray,
    I_Ws: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    gamma_dot: np.ndarray,
    Omega: np.ndarray,
    Omega_dot: np.ndarray,
    omega_dot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`recorded_terms` of k rows (state and rate arguments (k, 3) or (k, N)), each (k, 3)."""
    k = omega.shape[0]
    L_a, h_s, h_g, tq = np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3)), np.empty((k, 3))
    for r in range(k):
        L_a[r], h_s[r], h_g[r], tq[r] = recorded_terms(
            I_s, g_s0, g_t0, g_g, Js, Jt, Jg, I_Ws, omega[r], gamma[r], gamma_dot[r], Omega[r], Omega_dot[r],
            omega_dot[r],
        )  # fmt: skip
    return L_a, h_s, h_g, tq


def _velocity_rows(
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    Js: np.ndarray,
    K: float,
    P: np.ndarray,
    Ws0: np.ndarray,
    Wg: np.ndarray,
    mu: float,
    h_bar: float,
    sigma: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`velocity_command` (4.69) of k rows: the same outputs with a leading axis k."""
    k, n = gamma.shape
    Od, gd, Ws = np.empty((k, n)), np.empty((k, n)), np.empty((k, n))
    L_r, L_a, delta, O = np.empty((k, 3)), np.empty((k, 3)), np.empty(k), np.empty(k)
    for r in range(k):
        Od[r], gd[r], L_r[r], L_a[r], delta[r], O[r], Ws[r] = velocity_command(
            g_s0, g_t0, Js, K, P, Ws0, Wg, mu, h_bar, sigma[r], omega[r], gamma[r], Omega[r]
        )
    return Od, gd, L_r, L_a, delta, O, Ws


def _acceleration_rows(
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    g_g: np.ndarray,
    Js: np.ndarray,
    Jt: np.ndarray,
    Jg: np.ndarray,
    K: float,
    P: np.ndarray,
    K_gd: float,
    Ws0: np.ndarray,
    Wg: np.ndarray,
    mu: float,
    h_bar: float,
    sigma: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    gamma_dot: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`acceleration_command` (4.83) of k rows: the same outputs with a leading axis k."""
    k, n = gamma.shape
    Od, gdd, gd_d = np.empty((k, n)), np.empty((k, n)), np.empty((k, n))
    L_r, L_a, delta, O = np.empty((k, 3)), np.empty((k, 3)), np.empty(k), np.empty(k)
    for r in range(k):
        Od[r], gdd[r], L_r[r], L_a[r], delta[r], O[r], gd_d[r] = acceleration_command(
            g_s0, g_t0, g_g, Js, Jt, Jg, K, P, K_gd, Ws0, Wg, mu, h_bar, sigma[r], omega[r], gamma[r], gamma_dot[r],
            Omega[r],
        )  # fmt: skip
    return Od, gdd, L_r, L_a, delta, O, gd_d


def _cmg_rows(
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    Js: np.ndarray,
    K: float,
    P: np.ndarray,
    alpha0: float,
    O0: float,
    dP0: float,
    h_bar: float,
    sigma: np.ndarray,
    omega: np.ndarray,
    gamma: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cmg_command` (4.92)-(4.95) of k rows: the same outputs with a leading axis k."""
    k, n = gamma.shape
    gd, L_r, L_a = np.empty((k, n)), np.empty((k, 3)), np.empty((k, 3))
    delta, O, alpha, dP = np.empty(k), np.empty(k), np.empty(k), np.empty(k)
    for r in range(k):
        gd[r], L_r[r], L_a[r], delta[r], O[r], alpha[r], dP[r] = cmg_command(
            g_s0, g_t0, Js, K, P, alpha0, O0, dP0, h_bar, sigma[r], omega[r], gamma[r], Omega[r]
        )
    return gd, L_r, L_a, delta, O, alpha, dP


def _null_rows(
    kind: int,
    g_s0: np.ndarray,
    g_t0: np.ndarray,
    Js: np.ndarray,
    w: np.ndarray,
    Omega_f: np.ndarray,
    gamma_f: np.ndarray,
    k_e: float,
    a_RW: float,
    a_CMG: float,
    alpha0: float,
    h_bar: float,
    omega: np.ndarray,
    gamma: np.ndarray,
    Omega: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`null_command` (4.91) of k rows: the same outputs with a leading axis k."""
    k, n = gamma.shape
    Od, gd, L_a, delta, res = np.empty((k, n)), np.empty((k, n)), np.empty((k, 3)), np.empty(k), np.empty(k)
    for r in range(k):
        Od[r], gd[r], L_a[r], delta[r], res[r] = null_command(
            kind, g_s0, g_t0, Js, w, Omega_f, gamma_f, k_e, a_RW, a_CMG, alpha0, h_bar, omega[r], gamma[r], Omega[r]
        )
    return Od, gd, L_a, delta, res


hub_states = _compile(_hub_states)
recorded_rows = _compile(_recorded_rows)
velocity_rows = _compile(_velocity_rows)
acceleration_rows = _compile(_acceleration_rows)
cmg_rows = _compile(_cmg_rows)
null_rows = _compile(_null_rows)


# ----------------------------------------------------------------------------- the laws' batch face
#: Law kinds of a face row (the factories of :mod:`eqv.vscmg.closed_loop`).
FACE_KINDS = ("velocity", "acceleration", "cmg", "null")
#: Head of a face row: width, kind, N, servo gain, null-motion code, error flag.
FACE_HEAD = 6


def face_row(
    kind: int, null_code: int, law_params: np.ndarray, servo_gain: float, dofs: tuple[np.ndarray, ...]
) -> np.ndarray:
    """One run's row of :func:`steering_face`: the head, the gimbal qpos / gimbal dof / wheel dof indices
    (N each), then the law's packed parameters (frames g_s0, g_t0 (N, 3), J_s, and its gains)."""
    n = len(dofs[0])
    body = np.concatenate([np.asarray(x, dtype=float).ravel() for x in (*dofs, law_params)])
    head = np.array([FACE_HEAD + body.size, kind, n, float(servo_gain), null_code, 0.0])
    return np.concatenate([head, body])


def face_failure(row: np.ndarray) -> str | None:
    """Why :func:`steering_face` failed for a run (its row's error flag), or None."""
    return f"{_SINGULAR} (or another singular solve), in the law's compiled face" if row[5] != 0.0 else None


def _face_io(row_p: Any, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> tuple[Any, ...]:
    """A face call's arrays, views of the kernel's buffers (no copies): the run's row, q, v, M (nv, nv),
    ``net = passive - bias``, the force out, the gimbal qpos / gimbal dof / wheel dof indices, the
    frames g_s0, g_t0 (N, 3), J_s, the hub's (sigma, omega), (gamma, gamma_dot, Omega) and where the
    law's own parameters start in the row."""
    width = int(_numba.carray(row_p, (FACE_HEAD,), np.float64)[0])
    row = _numba.carray(row_p, (width,), np.float64)
    q, v = _numba.carray(q_p, (nq,), np.float64), _numba.carray(v_p, (nv,), np.float64)
    buf, out = _numba.carray(M_p, (nv * (nv + 2),), np.float64), _numba.carray(out_p, (nv,), np.float64)
    n, o = int(row[2]), FACE_HEAD
    M = buf[: nv * nv].reshape((nv, nv))
    net = np.empty(nv)
    for j in range(nv):
        net[j] = buf[nv * nv + nv + j] - buf[nv * nv + j]  # passive - bias
    gq, gdof, wdof = (
        row[o : o + n].astype(np.int64),
        row[o + n : o + 2 * n].astype(np.int64),
        row[o + 2 * n : o + 3 * n].astype(np.int64),
    )
    o += 3 * n
    gs0, gt0, Js = (
        row[o : o + 3 * n].reshape((n, 3)),
        row[o + 3 * n : o + 6 * n].reshape((n, 3)),
        row[o + 6 * n : o + 7 * n],
    )
    sigma, omega = hub_state(q, v)
    return row, out, M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, q[gq], v[gdof], v[wdof], o + 7 * n


def _face_force(
    out: np.ndarray, M: np.ndarray, net: np.ndarray, gdof: np.ndarray, wdof: np.ndarray, gdd: np.ndarray, Od: np.ndarray
) -> None:
    """The motor forces of the commanded accelerations with the hub free (``mixed_qfrc``) into ``out``."""
    copy1(out, mixed_qfrc(M, net, gdof, wdof, gdd, Od)[0])


def _face_failed(row: np.ndarray, out: np.ndarray) -> None:
    """A law that raised (a singular [Q][W][Q]^T): the row's error flag and a NaN force (a C function
    cannot raise: the kernel fails the run by the NaN)."""
    row[5] = 1.0
    for j in range(out.shape[0]):
        out[j] = np.nan


if _numba is not None:
    _face_io = _numba.njit(cache=True, inline="always")(_face_io)
    _face_force = _numba.njit(cache=True)(_face_force)
    _face_failed = _numba.njit(cache=True, inline="always")(_face_failed)


# One C function per law kind, so that a study compiles only the law it runs. Each is the arithmetic of
# :class:`eqv.vscmg.closed_loop.SteeringLoop` called as a scalar law (``state_of``, the law's compiled
# command, ``servo_gamma_ddot``, ``motor_forces`` with M, qfrc_bias and qfrc_passive from the kernel).
def _velocity_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of velocity steering (4.69) with the gimbal-rate servo."""
    row, out, M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o = _face_io(
        row_p, nq, nv, q_p, v_p, M_p, out_p
    )
    n = gamma.shape[0]
    try:
        P, w0, wg = row[o + 1 : o + 10].reshape((3, 3)), row[o + 10 : o + 10 + n], row[o + 10 + n : o + 10 + 2 * n]
        res = velocity_command(
            gs0, gt0, Js, row[o], P, w0, wg, row[o + 10 + 2 * n], row[o + 11 + 2 * n], sigma, omega, gamma, Omega
        )
        _face_force(out, M, net, gdof, wdof, row[3] * (res[1] - gamma_dot), res[0])  # servo_gamma_ddot
    except Exception:  # noqa: BLE001
        _face_failed(row, out)


def _acceleration_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of acceleration steering (4.83)."""
    row, out, M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o = _face_io(
        row_p, nq, nv, q_p, v_p, M_p, out_p
    )
    n = gamma.shape[0]
    try:
        gg, Jt, Jg = row[o : o + 3 * n].reshape((n, 3)), row[o + 3 * n : o + 4 * n], row[o + 4 * n : o + 5 * n]
        o += 5 * n
        P, kgd = row[o + 1 : o + 10].reshape((3, 3)), row[o + 10]
        w0, wg, mu, hb = (
            row[o + 11 : o + 11 + n],
            row[o + 11 + n : o + 11 + 2 * n],
            row[o + 11 + 2 * n],
            row[o + 12 + 2 * n],
        )
        res = acceleration_command(
            gs0, gt0, gg, Js, Jt, Jg, row[o], P, kgd, w0, wg, mu, hb, sigma, omega, gamma, gamma_dot, Omega
        )
        _face_force(out, M, net, gdof, wdof, res[1], res[0])
    except Exception:  # noqa: BLE001
        _face_failed(row, out)


def _cmg_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of the CMG SRSL (4.92)-(4.95), wheel speeds held, with the gimbal-rate servo."""
    row, out, M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o = _face_io(
        row_p, nq, nv, q_p, v_p, M_p, out_p
    )
    try:
        res = cmg_command(
            gs0, gt0, Js, row[o], row[o + 1 : o + 4], row[o + 4], row[o + 5], row[o + 6], row[o + 7], sigma, omega,
            gamma, Omega,
        )  # fmt: skip
        _face_force(out, M, net, gdof, wdof, row[3] * (res[0] - gamma_dot), np.zeros(gamma.shape[0]))
    except Exception:  # noqa: BLE001
        _face_failed(row, out)


def _null_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of the null motion (4.91) with the gimbal-rate servo."""
    row, out, M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o = _face_io(
        row_p, nq, nv, q_p, v_p, M_p, out_p
    )
    n = gamma.shape[0]
    try:
        w, Om_f, g_f = row[o : o + 2 * n], row[o + 2 * n : o + 3 * n], row[o + 3 * n : o + 4 * n]
        c = row[o + 4 * n : o + 4 * n + 5]
        res = null_command(int(row[4]), gs0, gt0, Js, w, Om_f, g_f, c[0], c[1], c[2], c[3], c[4], omega, gamma, Omega)
        _face_force(out, M, net, gdof, wdof, row[3] * (res[1] - gamma_dot), res[0])
    except Exception:  # noqa: BLE001
        _face_failed(row, out)


_FACES = {
    "velocity": _velocity_face_py,
    "acceleration": _acceleration_face_py,
    "cmg": _cmg_face_py,
    "null": _null_face_py,
}


@functools.lru_cache(maxsize=None)
def steering_face(kind: str) -> Any:
    """The batch-face force of the steering law ``kind`` (one of :data:`FACE_KINDS`; a ctypes function,
    compiled and cached on first use, one per kind), or None without numba. It reads M, qfrc_bias and
    qfrc_passive (``face_reads_dynamics``)."""
    if _numba is None:  # pragma: no cover
        return None
    from eqv.sim.kernel import FACE_SIGNATURES

    return _numba.cfunc(FACE_SIGNATURES["force"], cache=True)(_FACES[kind]).ctypes
