"""Compiled faces of the VSCMG laws for the simulation loop (numba; numpy where numba is absent).

The laws of :mod:`eqv.vscmg.closed_loop` run at every RK4 stage of a 500 s study: 40 000 evaluations
per run. The reference formulas are the validated numpy functions of :mod:`controllers.vscmg` and
:mod:`controllers.cmg`; the kernels here compute the same quantities from the raw state in one
compiled call, without validation (the law factories validate their parameters once, the loop checks
its states), and the tests hold them to the reference at 1e-12 relative. Each law's arithmetic is
written once, into a workspace (``_velocity_into``, ``_acceleration_into``, ``_cmg_into``,
``_mixed_qfrc_into``): the velocity, acceleration and CMG faces take theirs from the run's row and
allocate nothing (the null-motion face calls :func:`null_command`, which allocates its arrays), the rows
kernels (k states) one array a call, and the one-state commands are row 0 of the rows kernels, so the
three give the same bits. A rows kernel runs as a Python loop over the compiled one-state kernel until
its process has computed ``ROWS_BEFORE_COMPILING`` rows, then compiled (:class:`_Tiered`). The commands
return arrays; :mod:`eqv.vscmg.closed_loop` wraps them into a :class:`~eqv.vscmg.closed_loop.Command`.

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


def _frames_into(g_s0: np.ndarray, g_t0: np.ndarray, gamma: np.ndarray, gs: np.ndarray, gt: np.ndarray) -> None:
    """Spin and transverse axes (N, 3) at gimbal angles ``gamma`` into gs, gt.  # (4.1), (4.2)"""
    for i in range(gamma.shape[0]):
        c, s = math.cos(gamma[i]), math.sin(gamma[i])
        for k in range(3):
            gs[i, k] = c * g_s0[i, k] + s * g_t0[i, k]  # (4.1)
            gt[i, k] = -s * g_s0[i, k] + c * g_t0[i, k]  # (4.2)


def _frames(g_s0: np.ndarray, g_t0: np.ndarray, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_frames_into` into new arrays."""
    n = gamma.shape[0]
    gs, gt = np.empty((n, 3)), np.empty((n, 3))
    _frames_into(g_s0, g_t0, gamma, gs, gt)
    return gs, gt


def _det3(A: np.ndarray) -> float:
    return (
        A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
        - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
        + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0])
    )


def _mat(buf: np.ndarray, o: int, r: int, c: int) -> np.ndarray:
    """The (r, c) row-major matrix at ``buf[o : o + r c]`` of a contiguous float array, as a view (compiled:
    :func:`_mat_nb`)."""
    return buf[o : o + r * c].reshape(r, c)


def _mat_nb(buf: np.ndarray, o: int, r: int, c: int) -> np.ndarray:
    """:func:`_mat` in compiled code: ``numba.carray`` at the address, a C-contiguous view, not ``reshape``
    (numba's reshape calls a C helper each time, ~35 ns, and a face took a dozen a call). C, the layout
    of the laws' own arrays, so that a law compiles for one signature whether its face (matrices read out
    of the run's row), its rows kernel or Python calls it. The view does not own ``buf``: buf must outlive
    it (an argument or the caller's array, never a temporary)."""
    return _numba.carray(f64_pointer(buf.ctypes.data + 8 * o), (r, c))


_NOT_SPD = "a matrix that must be symmetric positive definite is not (numerically): a singular configuration"


def _spd_solve_into(A: np.ndarray, b: np.ndarray, n: int, L: np.ndarray, x: np.ndarray) -> None:
    """``x = A^-1 b`` of the leading n x n block of a symmetric positive-definite A by Cholesky,
    ``A = L L^T`` from A's lower triangle into the scratch L (n, n; its lower triangle written before it
    is read), x (n,) (a small system costs tens of ns, LAPACK's call about 0.7 us here). ValueError where
    a pivot is not positive (A singular or indefinite)."""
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


def _spd_solve(A: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """:func:`_spd_solve_into` into a new x."""
    x = np.empty(n)
    _spd_solve_into(A, b, n, np.empty((n, n)), x)
    return x


def _gram_into(D: np.ndarray, G: np.ndarray) -> None:
    """``G = D D^T`` (3, 3) of a (3, m) matrix."""
    for a in range(3):
        for b in range(3):
            s = 0.0
            for j in range(D.shape[1]):
                s += D[a, j] * D[b, j]
            G[a, b] = s


def _gram(D: np.ndarray) -> np.ndarray:
    """:func:`_gram_into` into a new G."""
    G = np.empty((3, 3))
    _gram_into(D, G)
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


def _min_norm_into(Q: np.ndarray, w: np.ndarray, L_r: np.ndarray, eta: np.ndarray, tmp: np.ndarray) -> None:
    """``eta = [W][Q]^T ([Q][W][Q]^T)^{-1} L_r`` (tmp: 21 floats of scratch); ValueError when
    [Q][W][Q]^T is singular.  # (4.69)"""
    m = Q.shape[1]
    A, L, y = _mat(tmp, 0, 3, 3), _mat(tmp, 9, 3, 3), tmp[18:21]
    for a in range(3):
        for b in range(3):
            s = 0.0
            for j in range(m):
                s += Q[a, j] * w[j] * Q[b, j]
            A[a, b] = s
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    if not (tr > 0 and _det3(A) > RANK_TOL * tr**3):
        raise ValueError(_SINGULAR)
    _spd_solve_into(A, L_r, 3, L, y)
    for j in range(m):
        eta[j] = w[j] * (Q[0, j] * y[0] + Q[1, j] * y[1] + Q[2, j] * y[2])  # (4.69)


def _min_norm(Q: np.ndarray, w: np.ndarray, L_r: np.ndarray) -> np.ndarray:
    """:func:`_min_norm_into` into a new eta."""
    eta = np.empty(Q.shape[1])
    _min_norm_into(Q, w, L_r, eta, np.empty(21))
    return eta


def _regulator_torque_into(K: float, P: np.ndarray, sigma: np.ndarray, omega: np.ndarray, L: np.ndarray) -> None:
    """``L = K sigma + [P] omega`` with a (3, 3) gain.  # (4.61)"""
    for a in range(3):
        L[a] = K * sigma[a] + (P[a, 0] * omega[0] + P[a, 1] * omega[1] + P[a, 2] * omega[2])


def _times_into(Q: np.ndarray, x: np.ndarray, lo: int, hi: int, out: np.ndarray) -> None:
    """``out = Q[:, lo:hi] @ x`` (3,)."""
    for a in range(3):
        s = 0.0
        for j in range(lo, hi):
            s += Q[a, j] * x[j - lo]
        out[a] = s


def _times(Q: np.ndarray, x: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """:func:`_times_into` into a new (3,) array."""
    out = np.empty(3)
    _times_into(Q, x, lo, hi, out)
    return out


def _regulator_Q_into(
    gs: np.ndarray, gt: np.ndarray, Js: np.ndarray, Jt: np.ndarray, Omega: np.ndarray, omega: np.ndarray,
    Q: np.ndarray, D1: np.ndarray,
) -> None:  # fmt: skip
    """``[Q] = [D0  D1 - D2]`` (3, 2N) and ``[D1]`` of the regulator matrices into Q, D1.  # (4.62), (4.63)"""
    n = gs.shape[0]
    for i in range(n):
        ws = gs[i, 0] * omega[0] + gs[i, 1] * omega[1] + gs[i, 2] * omega[2]  # (4.18)
        d1 = Js[i] * (Omega[i] + ws)  # (4.62b)
        d2 = Jt[i] * ws  # (4.62c)
        for a in range(3):
            Q[a, i] = gs[i, a] * Js[i]  # (4.62a)
            D1[a, i] = gt[i, a] * d1
            Q[a, n + i] = gt[i, a] * d1 - gt[i, a] * d2  # (4.63)


def _regulator_Q(
    gs: np.ndarray, gt: np.ndarray, Js: np.ndarray, Jt: np.ndarray, Omega: np.ndarray, omega: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_regulator_Q_into` into new arrays."""
    n = gs.shape[0]
    Q, D1 = np.empty((3, 2 * n)), np.empty((3, n))
    _regulator_Q_into(gs, gt, Js, Jt, Omega, omega, Q, D1)
    return Q, D1


def _steering_into(
    Q: np.ndarray, D1: np.ndarray, L_r: np.ndarray, Ws0: np.ndarray, Wg: np.ndarray, mu: float, h_bar: float,
    eta: np.ndarray, w: np.ndarray, tmp: np.ndarray,
) -> tuple[float, float]:  # fmt: skip
    """``eta_dot`` of (4.69) and the weights (4.72) into eta, w (2N each; tmp: 21 floats of scratch);
    returns delta (4.70) and O (4.73)."""
    n = D1.shape[1]
    G = _mat(tmp, 0, 3, 3)
    _gram_into(D1, G)
    delta = _det3(G) / (h_bar * h_bar)  # (4.70), (4.71)
    e = math.exp(-mu * delta)
    for i in range(n):
        w[i] = Ws0[i] * e  # (4.72)
        w[n + i] = Wg[i]
    _min_norm_into(Q, w, L_r, eta, tmp)
    return delta, _orthogonality(D1, L_r, h_bar)


def velocity_command(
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

    Returns ``(Omega_dot, gamma_dot, L_r, L_a, delta, O, W_s)``: row 0 of :func:`velocity_rows`.
    """
    r = velocity_rows(g_s0, g_t0, Js, K, P, Ws0, Wg, mu, h_bar, *_one_row(sigma, omega, gamma, Omega))
    return r[0][0], r[1][0], r[2][0], r[3][0], float(r[4][0]), float(r[5][0]), r[6][0]


def _one_row(*state: np.ndarray) -> tuple[np.ndarray, ...]:
    """One state's arrays as the one row of the rows kernels (float, C-contiguous, (1, ...))."""
    return tuple(np.ascontiguousarray(x, dtype=float)[None] for x in state)


def _velocity_ws(n: int) -> int:
    """The workspace of :func:`_velocity_into` (floats) for N wheels."""
    return 20 * n + 27


def _velocity_into(
    g_s0: np.ndarray, g_t0: np.ndarray, Js: np.ndarray, K: float, P: np.ndarray, Ws0: np.ndarray, Wg: np.ndarray,
    mu: float, h_bar: float, sigma: np.ndarray, omega: np.ndarray, gamma: np.ndarray, Omega: np.ndarray,
    ws: np.ndarray,
) -> tuple[float, float]:  # fmt: skip
    """:func:`velocity_command` into the workspace ws (:func:`_velocity_ws` floats; no allocation):
    eta = (Omega_dot, gamma_dot) in ws[:2N], L_r in ws[2N:2N+3], L_a in ws[2N+3:2N+6], the weights
    (W_s, W_g) in ws[2N+6:4N+6]; returns (delta, O)."""
    n = gamma.shape[0]
    eta, L_r, L_a, w = ws[: 2 * n], ws[2 * n : 2 * n + 3], ws[2 * n + 3 : 2 * n + 6], ws[2 * n + 6 : 4 * n + 6]
    o = 4 * n + 6
    gs, gt = _mat(ws, o, n, 3), _mat(ws, o + 3 * n, n, 3)
    Q, D1 = _mat(ws, o + 6 * n, 3, 2 * n), _mat(ws, o + 12 * n, 3, n)
    Jt, tmp = ws[o + 15 * n : o + 16 * n], ws[o + 16 * n : o + 16 * n + 21]
    for i in range(n):
        Jt[i] = 0.0
    _frames_into(g_s0, g_t0, gamma, gs, gt)
    _regulator_torque_into(K, P, sigma, omega, L_r)  # (4.61)
    _regulator_Q_into(gs, gt, Js, Jt, Omega, omega, Q, D1)  # (4.66)
    delta, O = _steering_into(Q, D1, L_r, Ws0, Wg, mu, h_bar, eta, w, tmp)
    _times_into(Q, eta, 0, 2 * n, L_a)
    return delta, O


def acceleration_command(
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
    constraint (4.75) with the actual gimbal rates and ``[B] gamma_ddot``; row 0 of :func:`acceleration_rows`.
    """
    state = _one_row(sigma, omega, gamma, gamma_dot, Omega)
    r = acceleration_rows(g_s0, g_t0, g_g, Js, Jt, Jg, K, P, K_gd, Ws0, Wg, mu, h_bar, *state)
    return r[0][0], r[1][0], r[2][0], r[3][0], float(r[4][0]), float(r[5][0]), r[6][0]


def _acceleration_ws(n: int) -> int:
    """The workspace of :func:`_acceleration_into` (floats) for N wheels."""
    return 20 * n + 30


def _acceleration_into(
    g_s0: np.ndarray, g_t0: np.ndarray, g_g: np.ndarray, Js: np.ndarray, Jt: np.ndarray, Jg: np.ndarray, K: float,
    P: np.ndarray, K_gd: float, Ws0: np.ndarray, Wg: np.ndarray, mu: float, h_bar: float, sigma: np.ndarray,
    omega: np.ndarray, gamma: np.ndarray, gamma_dot: np.ndarray, Omega: np.ndarray, ws: np.ndarray,
) -> tuple[float, float]:  # fmt: skip
    """:func:`acceleration_command` into the workspace ws (:func:`_acceleration_ws` floats; no
    allocation): eta = (Omega_dot, gamma_dot_d) in ws[:2N], gamma_ddot in ws[2N:3N], L_r in
    ws[3N:3N+3], L_a in ws[3N+3:3N+6]; returns (delta, O)."""
    n = gamma.shape[0]
    eta, gdd, L_r, L_a = ws[: 2 * n], ws[2 * n : 3 * n], ws[3 * n : 3 * n + 3], ws[3 * n + 3 : 3 * n + 6]
    o = 3 * n + 6
    gs, gt = _mat(ws, o, n, 3), _mat(ws, o + 3 * n, n, 3)
    Q, D1 = _mat(ws, o + 6 * n, 3, 2 * n), _mat(ws, o + 12 * n, 3, n)
    w, t2, tmp = ws[o + 15 * n : o + 17 * n], ws[o + 17 * n : o + 17 * n + 3], ws[o + 17 * n + 3 : o + 17 * n + 24]
    _frames_into(g_s0, g_t0, gamma, gs, gt)
    _regulator_torque_into(K, P, sigma, omega, L_r)  # (4.61)
    _regulator_Q_into(gs, gt, Js, Jt, Omega, omega, Q, D1)  # (4.77)
    delta, O = _steering_into(Q, D1, L_r, Ws0, Wg, mu, h_bar, eta, w, tmp)  # (4.76)
    for i in range(n):
        gdd[i] = K_gd * (eta[n + i] - gamma_dot[i])  # (4.83)
    _times_into(Q, eta, 0, n, L_a)
    _times_into(Q, gamma_dot, n, 2 * n, t2)
    for a in range(3):
        L_a[a] = L_a[a] + t2[a]
        for i in range(n):
            L_a[a] += g_g[i, a] * Jg[i] * gdd[i]  # [B] gamma_ddot, (4.62d), (4.75)
    return delta, O


def cmg_command(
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

    Returns ``(gamma_dot, L_r, L_a, delta, O, alpha, dP)``: row 0 of :func:`cmg_rows`.
    """
    r = cmg_rows(g_s0, g_t0, Js, K, P, alpha0, O0, dP0, h_bar, *_one_row(sigma, omega, gamma, Omega))
    return r[0][0], r[1][0], r[2][0], float(r[3][0]), float(r[4][0]), float(r[5][0]), float(r[6][0])


def _cmg_ws(n: int) -> int:
    """The workspace of :func:`_cmg_into` (floats) for N wheels."""
    return 10 * n + 39


def _cmg_into(
    g_s0: np.ndarray, g_t0: np.ndarray, Js: np.ndarray, K: float, P: np.ndarray, alpha0: float, O0: float,
    dP0: float, h_bar: float, sigma: np.ndarray, omega: np.ndarray, gamma: np.ndarray, Omega: np.ndarray,
    ws: np.ndarray,
) -> tuple[float, float, float, float]:  # fmt: skip
    """:func:`cmg_command` into the workspace ws (:func:`_cmg_ws` floats; no allocation): gamma_dot in
    ws[:N], L_r in ws[N:N+3], L_a in ws[N+3:N+6]; returns (delta, O, alpha, dP)."""
    n = gamma.shape[0]
    gd, L_r, L_a = ws[:n], ws[n : n + 3], ws[n + 3 : n + 6]
    o = n + 6
    gs, gt = _mat(ws, o, n, 3), _mat(ws, o + 3 * n, n, 3)
    D1, G = _mat(ws, o + 6 * n, 3, n), _mat(ws, o + 9 * n, 3, 3)
    o += 9 * n + 9
    L0, Pm, L, y = (
        ws[o : o + 3],
        _mat(ws, o + 3, 3, 3),
        _mat(ws, o + 12, 3, 3),
        ws[o + 21 : o + 24],
    )
    _frames_into(g_s0, g_t0, gamma, gs, gt)
    for i in range(n):
        h = Js[i] * Omega[i]
        for a in range(3):
            D1[a, i] = gt[i, a] * h  # classical [D1]
    _gram_into(D1, G)
    delta = _det3(G) / (h_bar * h_bar)  # (4.70), (4.71)
    for a in range(3):
        L0[a] = K * sigma[a] + P[a] * omega[a]  # (4.61) with the nominal gain
    O = _orthogonality(D1, L0, h_bar)  # (4.73)
    dP = dP0 * (O0 - O) / O0 if O < O0 else 0.0  # (4.95)
    Pm[0, 0], Pm[0, 1], Pm[0, 2] = P[0], -dP, dP
    Pm[1, 0], Pm[1, 1], Pm[1, 2] = dP, P[1], -dP
    Pm[2, 0], Pm[2, 1], Pm[2, 2] = -dP, dP, P[2]
    _regulator_torque_into(K, Pm, sigma, omega, L_r)  # (4.94)
    alpha = alpha0 * math.exp(-delta)  # (4.93)
    for a in range(3):
        G[a, a] += alpha
    _spd_solve_into(G, L_r, 3, L, y)  # G + alpha [I], alpha > 0
    for i in range(n):
        gd[i] = D1[0, i] * y[0] + D1[1, i] * y[1] + D1[2, i] * y[2]  # (4.92)
    _times_into(D1, gd, 0, n, L_a)
    return delta, O, alpha, dP


def _mixed_qfrc(
    M: np.ndarray, net: np.ndarray, gimbal_dofs: np.ndarray, wheel_dofs: np.ndarray, gdd: np.ndarray, Omd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Motor forces of prescribed gimbal/wheel accelerations with the hub (dofs 0-5) free and unloaded.

    ``qacc_h = M_hh^-1 (net_h - M_hj qacc_j)``, ``f_j = M_jh qacc_h + M_jj qacc_j - net_j`` with
    ``net = passive - bias``. Returns ``(qfrc, qacc)``, each (nv,) (:func:`_mixed_qfrc_into`).
    """
    nv = net.shape[0]
    f, a = np.empty(nv), np.empty(nv)
    gi, wi = gimbal_dofs.astype(np.float64), wheel_dofs.astype(np.float64)  # the faces' dofs are their rows' floats
    _mixed_qfrc_into(M, net, gi, wi, gdd, Omd, f, a, np.empty(48))
    return f, a


def _mixed_qfrc_into(
    M: np.ndarray, net: np.ndarray, gimbal_dofs: np.ndarray, wheel_dofs: np.ndarray, gdd: np.ndarray, Omd: np.ndarray,
    f: np.ndarray, a: np.ndarray, tmp: np.ndarray,
) -> None:  # fmt: skip
    """:func:`_mixed_qfrc` into f (the motor forces), a (qacc) (tmp: 48 floats of scratch; the dof indices
    as floats)."""
    nv = net.shape[0]
    r, L, x = tmp[:6], _mat(tmp, 6, 6, 6), tmp[42:48]
    for j in range(nv):
        a[j] = 0.0
        f[j] = 0.0
    for i in range(gdd.shape[0]):
        a[int(gimbal_dofs[i])] = gdd[i]
        a[int(wheel_dofs[i])] = Omd[i]
    for h in range(6):
        s = net[h]
        for j in range(6, nv):
            s -= M[h, j] * a[j]
        r[h] = s
    _spd_solve_into(M, r, 6, L, x)  # the hub block of M
    copy1(a[:6], x)
    for j in range(6, nv):
        s = 0.0
        for k in range(nv):
            s += M[j, k] * a[k]
        f[j] = s - net[j]


def _hub_state(q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The short MRP set (2.31) of the hub quaternion ``q[3:7]`` (|sigma| <= 1) and omega = ``v[3:6]``."""
    sigma, omega = np.empty(3), np.empty(3)
    _hub_state_into(q, v, sigma, omega)
    return sigma, omega


def _hub_state_into(q: np.ndarray, v: np.ndarray, sigma: np.ndarray, omega: np.ndarray) -> None:
    """:func:`_hub_state` into sigma, omega."""
    nb = math.sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6])
    b0 = q[3] / nb
    sgn = -1.0 if b0 < 0 else 1.0  # the same attitude; the short set
    for k in range(3):
        sigma[k] = (sgn * q[4 + k] / nb) / (1.0 + sgn * b0)  # (2.31)
        omega[k] = v[3 + k]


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
    _always = _numba.njit(cache=True, inline="always")
    _jit = _numba.njit(cache=True)
    from eqv.mjc import f64_pointer

    _frames_into, _frames, _det3, _mat = _always(_frames_into), _always(_frames), _always(_det3), _always(_mat_nb)
    _spd_solve_into, _spd_solve = _jit(_spd_solve_into), _always(_spd_solve)
    _gram_into, _gram, _orthogonality = _always(_gram_into), _always(_gram), _jit(_orthogonality)
    _min_norm_into, _min_norm = _jit(_min_norm_into), _always(_min_norm)
    _regulator_torque_into = _always(_regulator_torque_into)
    _times_into, _times = _always(_times_into), _always(_times)
    _regulator_Q_into, _regulator_Q, _steering_into = (
        _jit(_regulator_Q_into),
        _always(_regulator_Q),
        _jit(_steering_into),
    )
    _velocity_ws, _acceleration_ws, _cmg_ws = _always(_velocity_ws), _always(_acceleration_ws), _always(_cmg_ws)
    _velocity_into, _acceleration_into, _cmg_into = _jit(_velocity_into), _jit(_acceleration_into), _jit(_cmg_into)
    _mixed_qfrc_into, _hub_state_into = _jit(_mixed_qfrc_into), _always(_hub_state_into)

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
        _hub_state_into(q[r], v[r], sigma[r], omega[r])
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
        La_r, hs_r, hg_r, tq_r = recorded_terms(
            I_s, g_s0, g_t0, g_g, Js, Jt, Jg, I_Ws, omega[r], gamma[r], gamma_dot[r], Omega[r], Omega_dot[r],
            omega_dot[r],
        )  # fmt: skip
        copy1(L_a[r], La_r)  # element copies (no shape-checked assignment)
        copy1(h_s[r], hs_r)
        copy1(h_g[r], hg_r)
        copy1(tq[r], tq_r)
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
    """Velocity steering (4.69) of k states (:func:`_velocity_into` of each row): the outputs of
    :func:`velocity_command` with a leading axis k."""
    k, n = gamma.shape
    Od, gd, Ws = np.empty((k, n)), np.empty((k, n)), np.empty((k, n))
    L_r, L_a, delta, O = np.empty((k, 3)), np.empty((k, 3)), np.empty(k), np.empty(k)
    ws = np.empty(_velocity_ws(n))
    for r in range(k):
        delta[r], O[r] = _velocity_into(
            g_s0, g_t0, Js, K, P, Ws0, Wg, mu, h_bar, sigma[r], omega[r], gamma[r], Omega[r], ws
        )
        copy1(Od[r], ws[:n])
        copy1(gd[r], ws[n : 2 * n])
        copy1(L_r[r], ws[2 * n : 2 * n + 3])
        copy1(L_a[r], ws[2 * n + 3 : 2 * n + 6])
        copy1(Ws[r], ws[2 * n + 6 : 3 * n + 6])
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
    """Acceleration steering (4.83) of k states (:func:`_acceleration_into` of each row): the outputs of
    :func:`acceleration_command` with a leading axis k."""
    k, n = gamma.shape
    Od, gdd, gd_d = np.empty((k, n)), np.empty((k, n)), np.empty((k, n))
    L_r, L_a, delta, O = np.empty((k, 3)), np.empty((k, 3)), np.empty(k), np.empty(k)
    ws = np.empty(_acceleration_ws(n))
    for r in range(k):
        delta[r], O[r] = _acceleration_into(
            g_s0, g_t0, g_g, Js, Jt, Jg, K, P, K_gd, Ws0, Wg, mu, h_bar, sigma[r], omega[r], gamma[r], gamma_dot[r],
            Omega[r], ws,
        )  # fmt: skip
        copy1(Od[r], ws[:n])
        copy1(gd_d[r], ws[n : 2 * n])
        copy1(gdd[r], ws[2 * n : 3 * n])
        copy1(L_r[r], ws[3 * n : 3 * n + 3])
        copy1(L_a[r], ws[3 * n + 3 : 3 * n + 6])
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
    """The CMG SRSL (4.92)-(4.95) of k states (:func:`_cmg_into` of each row): the outputs of
    :func:`cmg_command` with a leading axis k."""
    k, n = gamma.shape
    gd, L_r, L_a = np.empty((k, n)), np.empty((k, 3)), np.empty((k, 3))
    delta, O, alpha, dP = np.empty(k), np.empty(k), np.empty(k), np.empty(k)
    ws = np.empty(_cmg_ws(n))
    for r in range(k):
        delta[r], O[r], alpha[r], dP[r] = _cmg_into(
            g_s0, g_t0, Js, K, P, alpha0, O0, dP0, h_bar, sigma[r], omega[r], gamma[r], Omega[r], ws
        )
        copy1(gd[r], ws[:n])
        copy1(L_r[r], ws[n : n + 3])
        copy1(L_a[r], ws[n + 3 : n + 6])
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
        Od_r, gd_r, L_r, delta[r], res[r] = null_command(
            kind, g_s0, g_t0, Js, w, Omega_f, gamma_f, k_e, a_RW, a_CMG, alpha0, h_bar, omega[r], gamma[r], Omega[r]
        )
        copy1(Od[r], Od_r)  # element copies (no shape-checked assignment)
        copy1(gd[r], gd_r)
        copy1(L_a[r], L_r)
    return Od, gd, L_a, delta, res


#: Rows a rows kernel computes by calling its one-state kernel from Python (about 5 us a row) before it
#: compiles: about the CPU its compilation costs (1-2 s each, the law's code linked in again), so a study
#: of a few runs never compiles it and a sweep's batches pay at most that much before they do.
ROWS_BEFORE_COMPILING = 200_000


class _Tiered:
    """A rows kernel that runs its Python loop (each row a call of the compiled one-state kernel, so the
    same numbers bit for bit) until the process has computed ``ROWS_BEFORE_COMPILING`` rows with it, then
    its compiled loop (``compiled``). The rows are the leading axis of the last argument."""

    def __init__(self, loop: Any):
        self.loop, self.compiled, self.rows = loop, _compile(loop), 0

    def __call__(self, *args: Any) -> Any:
        if self.rows >= ROWS_BEFORE_COMPILING:
            return self.compiled(*args)
        self.rows += len(args[-1])
        return self.loop(*args)


hub_states = _compile(_hub_states)
recorded_rows = _Tiered(_recorded_rows)
velocity_rows = _Tiered(_velocity_rows)
acceleration_rows = _Tiered(_acceleration_rows)
cmg_rows = _Tiered(_cmg_rows)
null_rows = _Tiered(_null_rows)


# ----------------------------------------------------------------------------- the laws' batch face
#: Law kinds of a face row (the factories of :mod:`eqv.vscmg.closed_loop`).
FACE_KINDS = ("velocity", "acceleration", "cmg", "null")
#: Head of a face row: width, kind, N, servo gain, null-motion code, error flag, workspace start.
FACE_HEAD = 7
#: A face row's error flags (``row[5]``): a law's solve failed; the row's workspace is too small for the model.
_FACE_SINGULAR, _FACE_WORKSPACE = 1.0, 2.0


def face_row(
    kind: int, null_code: int, law_params: np.ndarray, servo_gain: float, dofs: tuple[np.ndarray, ...], nv: int
) -> np.ndarray:
    """One run's row of :func:`steering_face` for a model of nv dofs: the head, the gimbal qpos / gimbal
    dof / wheel dof indices (N each), the law's packed parameters (frames g_s0, g_t0 (N, 3), J_s, and its
    gains), then the face's workspace (:func:`_face_workspace` floats: the velocity, acceleration and CMG
    faces allocate nothing, and the workspace is the run's own, so threads never share one)."""
    n = len(dofs[0])
    body = np.concatenate([np.asarray(x, dtype=float).ravel() for x in (*dofs, law_params)])
    start = FACE_HEAD + body.size
    head = np.array([start + _face_workspace(n, int(nv)), kind, n, float(servo_gain), null_code, 0.0, start])
    return np.concatenate([head, body, np.zeros(_face_workspace(n, int(nv)))])


def face_failure(row: np.ndarray) -> str | None:
    """Why :func:`steering_face` failed for a run (its row's error flag), or None."""
    if row[5] == _FACE_WORKSPACE:
        return "the law's compiled face was given a row built for a model with fewer dofs (its workspace is too small)"
    return f"{_SINGULAR} (or another singular solve), in the law's compiled face" if row[5] != 0.0 else None


def _face_workspace(n: int, nv: int) -> int:
    """The floats of a face's workspace: :func:`_face_io`'s nv + 5N + 6, the law's <= 20N + 39
    (:func:`_velocity_ws`, :func:`_acceleration_ws`, :func:`_cmg_ws`), :func:`_face_force`'s nv + 48."""
    return 2 * nv + 25 * n + 93


def _face_failed(row: np.ndarray, out: np.ndarray) -> None:
    """A law that raised (a singular [Q][W][Q]^T): the row's error flag and a NaN force (a C function
    cannot raise: the kernel fails the run by the NaN)."""
    if row[5] == 0.0:
        row[5] = _FACE_SINGULAR
    for j in range(out.shape[0]):
        out[j] = np.nan


def _face_row(row_p: Any, nv: int, out_p: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    """The run's row and the force out of a face call (views of the kernel's buffers), and whether the
    row's workspace fits the model (else the row is flagged and the force NaN: the face must return)."""
    width = int(_numba.carray(row_p, (FACE_HEAD,), np.float64)[0])
    row, out = _numba.carray(row_p, (width,), np.float64), _numba.carray(out_p, (nv,), np.float64)
    fits = width - int(row[6]) >= _face_workspace(int(row[2]), nv)
    if not fits:
        row[5] = _FACE_WORKSPACE
        _face_failed(row, out)
    return row, out, fits


def _face_io(row: np.ndarray, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any) -> tuple[Any, ...]:
    """A face call's arrays, all views, nothing allocated: of the kernel's buffers (M (nv, nv)) and of the
    run's row (the gimbal / wheel dof indices as floats, the frames g_s0, g_t0 (N, 3), J_s, where the law's
    own parameters start, and the row's workspace: ``net = passive - bias``, the hub's (sigma, omega),
    (gamma, gamma_dot, Omega), (gamma_ddot, Omega_dot) for the commanded accelerations (Omega_dot zeroed),
    and the rest for the law and :func:`_face_force`), which fits (:func:`_face_row`)."""
    q, v = _numba.carray(q_p, (nq,), np.float64), _numba.carray(v_p, (nv,), np.float64)
    buf = _numba.carray(M_p, (nv * (nv + 2),), np.float64)
    n, o, start = int(row[2]), FACE_HEAD, int(row[6])
    M, ws = _mat(buf, 0, nv, nv), row[start:]
    net, sigma, omega = ws[:nv], ws[nv : nv + 3], ws[nv + 3 : nv + 6]
    k = nv + 6
    gamma, gamma_dot, Omega = ws[k : k + n], ws[k + n : k + 2 * n], ws[k + 2 * n : k + 3 * n]
    gdd, Od = ws[k + 3 * n : k + 4 * n], ws[k + 4 * n : k + 5 * n]
    for j in range(nv):
        net[j] = buf[nv * nv + nv + j] - buf[nv * nv + j]  # passive - bias
    gdof, wdof = row[o + n : o + 2 * n], row[o + 2 * n : o + 3 * n]
    for i in range(n):
        gamma[i], gamma_dot[i], Omega[i], Od[i] = q[int(row[o + i])], v[int(gdof[i])], v[int(wdof[i])], 0.0
    o += 3 * n
    gs0, gt0, Js = (
        _mat(row, o, n, 3),
        _mat(row, o + 3 * n, n, 3),
        row[o + 6 * n : o + 7 * n],
    )
    _hub_state_into(q, v, sigma, omega)
    return M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o + 7 * n, gdd, Od, ws[k + 5 * n :]


def _face_force(
    out: np.ndarray, M: np.ndarray, net: np.ndarray, gdof: np.ndarray, wdof: np.ndarray, gdd: np.ndarray,
    Od: np.ndarray, ws: np.ndarray,
) -> None:  # fmt: skip
    """The motor forces of the commanded accelerations with the hub free (``mixed_qfrc``) into ``out``,
    with the last nv + 48 floats of the workspace ws as its scratch."""
    nv, m = out.shape[0], ws.shape[0]
    _mixed_qfrc_into(M, net, gdof, wdof, gdd, Od, out, ws[m - nv - 48 : m - 48], ws[m - 48 :])


if _numba is not None:
    _face_io = _numba.njit(cache=True, inline="always")(_face_io)
    _face_row = _numba.njit(cache=True, inline="always")(_face_row)
    _face_workspace = _numba.njit(cache=True, inline="always")(_face_workspace)
    _face_force = _numba.njit(cache=True)(_face_force)
    _face_failed = _numba.njit(cache=True, inline="always")(_face_failed)


# One C function per law kind, so that a study compiles only the law it runs. Each is the arithmetic of
# :class:`eqv.vscmg.closed_loop.SteeringLoop` called as a scalar law (``state_of``, the law's compiled
# command, ``servo_gamma_ddot``, ``motor_forces`` with M, qfrc_bias and qfrc_passive from the kernel).
def _velocity_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of velocity steering (4.69) with the gimbal-rate servo."""
    row, out, fits = _face_row(row_p, nv, out_p)
    if not fits:
        return
    try:
        M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o, gdd, Od, ws = _face_io(
            row, nq, nv, q_p, v_p, M_p
        )
        n = gamma.shape[0]
        P, w0, wg = _mat(row, o + 1, 3, 3), row[o + 10 : o + 10 + n], row[o + 10 + n : o + 10 + 2 * n]
        _velocity_into(
            gs0, gt0, Js, row[o], P, w0, wg, row[o + 10 + 2 * n], row[o + 11 + 2 * n], sigma, omega, gamma, Omega, ws
        )
        for i in range(n):
            gdd[i] = row[3] * (ws[n + i] - gamma_dot[i])  # servo_gamma_ddot
        _face_force(out, M, net, gdof, wdof, gdd, ws[:n], ws)
    except Exception:  # noqa: BLE001
        _face_failed(row, out)


def _acceleration_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of acceleration steering (4.83)."""
    row, out, fits = _face_row(row_p, nv, out_p)
    if not fits:
        return
    try:
        M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o, gdd, Od, ws = _face_io(
            row, nq, nv, q_p, v_p, M_p
        )
        n = gamma.shape[0]
        gg, Jt, Jg = _mat(row, o, n, 3), row[o + 3 * n : o + 4 * n], row[o + 4 * n : o + 5 * n]
        o += 5 * n
        P, kgd = _mat(row, o + 1, 3, 3), row[o + 10]
        w0, wg, mu, hb = (
            row[o + 11 : o + 11 + n],
            row[o + 11 + n : o + 11 + 2 * n],
            row[o + 11 + 2 * n],
            row[o + 12 + 2 * n],
        )
        _acceleration_into(
            gs0, gt0, gg, Js, Jt, Jg, row[o], P, kgd, w0, wg, mu, hb, sigma, omega, gamma, gamma_dot, Omega, ws
        )
        _face_force(out, M, net, gdof, wdof, ws[2 * n : 3 * n], ws[:n], ws)
    except Exception:  # noqa: BLE001
        _face_failed(row, out)


def _cmg_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of the CMG SRSL (4.92)-(4.95), wheel speeds held, with the gimbal-rate servo."""
    row, out, fits = _face_row(row_p, nv, out_p)
    if not fits:
        return
    try:
        M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o, gdd, Od, ws = _face_io(
            row, nq, nv, q_p, v_p, M_p
        )
        _cmg_into(
            gs0, gt0, Js, row[o], row[o + 1 : o + 4], row[o + 4], row[o + 5], row[o + 6], row[o + 7], sigma, omega,
            gamma, Omega, ws,
        )  # fmt: skip
        for i in range(gamma.shape[0]):
            gdd[i] = row[3] * (ws[i] - gamma_dot[i])  # servo_gamma_ddot
        _face_force(out, M, net, gdof, wdof, gdd, Od, ws)
    except Exception:  # noqa: BLE001
        _face_failed(row, out)


def _null_face_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face of the null motion (4.91) with the gimbal-rate servo."""
    row, out, fits = _face_row(row_p, nv, out_p)
    if not fits:
        return
    try:
        M, net, gdof, wdof, gs0, gt0, Js, sigma, omega, gamma, gamma_dot, Omega, o, gdd, Od, ws = _face_io(
            row, nq, nv, q_p, v_p, M_p
        )
        n = gamma.shape[0]
        w, Om_f, g_f = row[o : o + 2 * n], row[o + 2 * n : o + 3 * n], row[o + 3 * n : o + 4 * n]
        c = row[o + 4 * n : o + 4 * n + 5]
        res = null_command(int(row[4]), gs0, gt0, Js, w, Om_f, g_f, c[0], c[1], c[2], c[3], c[4], omega, gamma, Omega)
        for i in range(n):
            gdd[i] = row[3] * (res[1][i] - gamma_dot[i])  # servo_gamma_ddot
        _face_force(out, M, net, gdof, wdof, gdd, res[0], ws)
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
