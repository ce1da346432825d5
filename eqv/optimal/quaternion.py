"""The problem in Euler parameters (complex-safe): the model of the direct stage and of the cost checks.

It knows nothing of MRPs or of their switching; the attitude penalty is written in (not
necessarily unit) Euler parameters, continuous along the path.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from eqv.optimal.kernels import Array, _cross, _cs_jacobian, _dot, _matvec
from eqv.optimal.problem import OptimalProblem


def _quat_xi_times(beta: NDArray, w: NDArray) -> NDArray:
    """``[Xi(beta)] w`` with ``beta_dot = 1/2 [Xi(beta)] omega`` (scalar first, (2.11))."""
    b0, bv = beta[..., 0:1], beta[..., 1:4]
    return np.concatenate((-_dot(bv, w)[..., None], b0 * w + _cross(bv, w)), axis=-1)


def _quat_xiT_times(beta: NDArray, lam: NDArray) -> NDArray:
    """``[Xi(beta)]^T lam`` for a 4-vector lam."""
    b0, bv = beta[..., 0:1], beta[..., 1:4]
    l0, lv = lam[..., 0:1], lam[..., 1:4]
    return -l0 * bv + b0 * lv - _cross(bv, lv)


def _omega_T_times(w: NDArray, lam: NDArray) -> NDArray:
    """``[Omega(omega)]^T lam`` where ``beta_dot = 1/2 [Omega(omega)] beta``."""
    # Omega = [[0, -w^T], [w, -[w~]]], so Omega^T = [[0, w^T], [-w, [w~]]]
    l0, lv = lam[..., 0:1], lam[..., 1:4]
    return np.concatenate((_dot(w, lv)[..., None], -l0 * w + _cross(w, lv)), axis=-1)


def _dq_dsigma_T_times(sigma: NDArray, lam_beta: NDArray) -> NDArray:
    """``(dq/dsigma)^T lam_beta`` for ``q(sigma)`` of (2.28): maps an Euler-parameter costate to an MRP one."""
    s2 = _dot(sigma, sigma)[..., None]
    d = 1.0 + s2
    l0, lv = lam_beta[..., 0:1], lam_beta[..., 1:4]
    # q0 = (1 - s2)/d: dq0/dsigma = -4 sigma/d^2; q_v = 2 sigma/d: 2 I/d - 4 sigma sigma^T/d^2
    return -4.0 * l0 * sigma / d**2 + 2.0 * lv / d - 4.0 * sigma * _dot(sigma, lv)[..., None] / d**2


def _quat_penalty(beta: NDArray, kind: str, formulation: str) -> NDArray:
    """The attitude penalty in (not necessarily unit) Euler parameters, continuous along the path.

    ``g = 1 - beta0^2`` (2.93) in every formulation. ``G = tan^2(Phi/4)`` (2.95) depends on the MRP
    set: ``(1 - b0)/(1 + b0)`` for sigma, ``(1 + b0)/(1 - b0)`` for sigma^S and
    ``(1 - |b0|)/(1 + |b0|)`` for the switching set (c = 1), with beta continuous from beta(sigma0).
    """
    b0 = beta[..., 0] / np.sqrt(_dot(beta, beta))
    if kind == "g":
        return 1.0 - b0**2  # (2.93)
    if formulation == "sigma":
        return (1.0 - b0) / (1.0 + b0)  # (2.95)
    if formulation == "shadow":
        return (1.0 + b0) / (1.0 - b0)
    a = np.sqrt(b0**2)  # |beta0|, complex-step safe
    return (1.0 - a) / (1.0 + a)


def _quat_penalty_gradient(beta: Array, kind: str, formulation: str) -> Array:
    if kind == "g":  # d(1 - b0^2/|b|^2)/d beta
        n2 = float(beta @ beta)
        return -2.0 * beta[0] * np.eye(4)[0] / n2 + 2.0 * beta[0] ** 2 * beta / n2**2
    return _cs_jacobian(lambda b: _quat_penalty(b, kind, formulation), beta)[0]


def _quat_state_rhs(problem: OptimalProblem, y: NDArray, u: NDArray, formulation: str) -> NDArray:
    """Derivative of ``y = (beta, omega, running cost)`` under torque u (vectorised, complex-safe)."""
    b, w = y[..., 0:4], y[..., 4:7]
    Iw = _matvec(problem.inertia, w)
    p = 0.5 * (
        problem.K3 * _quat_penalty(b, problem.penalty, formulation)
        + _dot(w, _matvec(problem.K4, w))
        + _dot(u, _matvec(problem.R, u))
    )  # (2.98)
    return np.concatenate(
        (0.5 * _quat_xi_times(b, w), _matvec(problem.inertia_inv, -_cross(w, Iw) + u), p[..., None]), axis=-1
    )  # (2.11), (2.100)


def _quat_terminal(problem: OptimalProblem, y: NDArray, formulation: str) -> NDArray:
    b, w = y[..., 0:4], y[..., 4:7]
    h = 0.5 * problem.K1 * _quat_penalty(b, problem.penalty, formulation) + 0.5 * _dot(w, _matvec(problem.K2, w))
    return h + y[..., 7]  # (2.96), (2.97)
