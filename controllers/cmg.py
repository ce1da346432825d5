"""The classical single-gimbal CMG baseline of section 4.3.1 (Oh and Vadali's modified SRSL).

Constant wheel speeds; the gimbal rates follow the singularity robustness steering law (4.92) with
``alpha = alpha0 exp(-delta)`` (4.93); the angular-velocity gain becomes the skew-perturbed matrix
(4.94) with ``deltaP`` driven by the orthogonality index (4.95). ``[D1] = [... J_s Omega_i g_t_i ...]``
is the classical CMG matrix (the ``J_s omega_s`` term of the VSCMG (4.62b) neglected, as the text
after (4.64) says). Pure numpy; see :mod:`controllers.vscmg` for the index definitions.

The orthogonality index that sets ``deltaP`` needs an ``L_r``; it is evaluated with the nominal
diagonal gain (``deltaP = 0``), then ``L_r`` is recomputed with the modified gain. The dissertation
does not say which ``L_r`` it uses there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from controllers.vscmg import _per_vscmg, _vec3, orthogonality_index, regulator_required_torque, singularity_index

__all__ = ["CMGCommand", "cmg_D1", "srsl", "srsl_alpha", "variable_gain", "cmg_steering", "cmg_null_motion"]


def cmg_D1(gt: npt.ArrayLike, Js: npt.ArrayLike, Omega: npt.ArrayLike) -> np.ndarray:
    """Classical CMG matrix ``[D1] = [... J_s Omega_i g_t_i ...]`` (3 x N)."""
    gt = np.asarray(gt, dtype=float)
    if gt.ndim != 2 or gt.shape[1] != 3 or gt.shape[0] < 2:
        raise ValueError(f"gt must have shape (N, 3) with N >= 2, got {gt.shape}")
    n = gt.shape[0]
    h = _per_vscmg(Js, "Js", n, positive=True) * _per_vscmg(Omega, "Omega", n)
    return (gt * h[:, None]).T


def srsl_alpha(delta: float, *, alpha0: float) -> float:
    """SR parameter ``alpha = alpha0 exp(-delta)``.  # (4.93)"""
    if not alpha0 >= 0:
        raise ValueError(f"alpha0 must be non-negative, got {alpha0}")
    return float(alpha0) * float(np.exp(-delta))  # (4.93)


def srsl(D1: npt.ArrayLike, L_r: npt.ArrayLike, alpha: float) -> np.ndarray:
    """Singularity robustness steering ``gamma_dot = [D1]^T([D1][D1]^T + alpha I)^{-1} L_r``.  # (4.92)"""
    D1 = np.asarray(D1, dtype=float)
    if D1.ndim != 2 or D1.shape[0] != 3:
        raise ValueError(f"D1 must have shape (3, N), got {D1.shape}")
    A = D1 @ D1.T + float(alpha) * np.eye(3)
    try:
        return D1.T @ np.linalg.solve(A, _vec3(L_r, "L_r"))  # (4.92)
    except np.linalg.LinAlgError:
        raise ValueError("[D1][D1]^T + alpha I is singular: use alpha0 > 0 near CMG singularities") from None


def variable_gain(P: npt.ArrayLike, O: float, *, O0: float, dP0: float) -> np.ndarray:
    """Variable feedback gain (4.94) with ``deltaP`` from the orthogonality index (4.95).

    ``P`` holds the nominal diagonal ``(P1, P2, P3)``.
    """
    p = np.asarray(P, dtype=float)
    if p.shape != (3,):
        raise ValueError(f"P must be the (3,) diagonal of the nominal gain, got shape {p.shape}")
    if not O0 > 0:
        raise ValueError(f"O0 must be positive, got {O0}")
    dP = float(dP0) * (O0 - O) / O0 if O < O0 else 0.0  # (4.95)
    return np.array([[p[0], -dP, dP], [dP, p[1], -dP], [-dP, dP, p[2]]])  # (4.94)


@dataclass(frozen=True)
class CMGCommand:
    """Output of the classical CMG law: gimbal rates, required and actual torque, indices."""

    gamma_dot: np.ndarray
    L_r: np.ndarray
    L_a: np.ndarray  # [D1] gamma_dot
    delta: float
    O: float
    alpha: float
    P: np.ndarray  # the gain matrix (4.94) used


def cmg_steering(
    sigma: npt.ArrayLike,
    omega: npt.ArrayLike,
    gt: npt.ArrayLike,
    Js: npt.ArrayLike,
    Omega: npt.ArrayLike,
    *,
    K: float,
    P: npt.ArrayLike,
    alpha0: float,
    O0: float,
    dP0: float,
    h_bar: float = 1.0,
    L: npt.ArrayLike | None = None,
) -> CMGCommand:
    """Oh and Vadali's modified SRSL (4.92)-(4.95) for the regulator ``L_r = K sigma + [P] omega + L`` (4.61).

    ``delta`` (4.70) and ``O`` (4.73) use ``h_bar`` (1: dimensional, as in Fig 4.4).
    """
    D1 = cmg_D1(gt, Js, Omega)
    delta = singularity_index(D1, h_bar=h_bar)
    O = orthogonality_index(
        D1, regulator_required_torque(sigma, omega, K=K, P=np.diag(np.asarray(P, float)), L=L), h_bar=h_bar
    )
    Pm = variable_gain(P, O, O0=O0, dP0=dP0)
    L_r = regulator_required_torque(sigma, omega, K=K, P=Pm, L=L)
    alpha = srsl_alpha(delta, alpha0=alpha0)
    gd = srsl(D1, L_r, alpha)
    return CMGCommand(gd, L_r, D1 @ gd, delta, O, alpha, Pm)


def cmg_null_motion(
    D1: npt.ArrayLike, gamma: npt.ArrayLike, gamma_f: npt.ArrayLike, *, k_e: float, alpha: float
) -> np.ndarray:
    """Classical CMG null motion ``gamma_dot = k_e ([I] - [D1]^T([D1][D1]^T + alpha I)^{-1}[D1])(gamma_f - gamma)``.

    The SR inverse (``alpha > 0``) replaces the inverse near singular gimbal sets (section 4.2.5), at
    the price of a small torque on the spacecraft.
    """
    D1 = np.asarray(D1, dtype=float)
    if D1.ndim != 2 or D1.shape[0] != 3:
        raise ValueError(f"D1 must have shape (3, N), got {D1.shape}")
    n = D1.shape[1]
    e = _per_vscmg(gamma_f, "gamma_f", n) - _per_vscmg(gamma, "gamma", n)
    A = D1 @ D1.T + float(alpha) * np.eye(3)
    try:
        return float(k_e) * (e - D1.T @ np.linalg.solve(A, D1 @ e))
    except np.linalg.LinAlgError:
        raise ValueError("[D1][D1]^T + alpha I is singular: use alpha > 0 for the CMG null motion") from None
