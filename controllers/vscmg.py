"""VSCMG feedback and steering laws of Schaub (1998), chapter IV, as pure numpy functions.

Every law here is a function of the gimbal frames (``gs``, ``gt``, ``gg``: (N, 3) arrays whose rows
are the body-frame unit vectors of each VSCMG's spin, transverse and gimbal axes), the VSCMG inertias
(``Js``, ``Jt``, ``Jg``: scalars or (N,) arrays), the wheel speeds ``Omega`` (N,), the body angular
velocity ``omega`` (3,) and the gains. Nothing here imports MuJoCo: the same law drives the MuJoCo
spacecraft and the velocity-level simulation of section 4.3.1.

Sign convention (the dissertation's): the stability constraints read ``[Q] eta_dot = L_r`` with the
*required torque* ``L_r = K sigma + [P] omega + L`` (4.61); the VSCMGs then act on the hub with
``-L_r`` (plus the gyroscopic terms the constraint accounts for), so the closed loop has
``Vdot = -omega^T [P] omega``. The torque a law actually realises is ``L_a = [Q] eta_dot`` (for the
classical CMG law ``L_a = [D1] gamma_dot``).

Errata applied (derived; see /work/shared/REFERENCE.md):

* (4.48): ``d/dt_B [I] = sum gamma_dot_i (J_s - J_t)(g_s g_t^T + g_t g_s^T)``.
* (4.75): with the regulator matrices (4.62), ``[D] = [D1] - [D2]`` (not ``+``).
* (4.84), (4.91): the identity of the projector has size 2N.
* (4.73)/(4.74): ``L_r^T [D1]^T [D1] L_r`` does not conform (``[D1]`` is 3 x N); the dimensionally
  consistent orthogonality index, zero exactly when ``L_r`` is orthogonal to every transverse axis
  (``[D1]^T L_r = 0``, the gimbal-lock case the text describes), is
  ``O = L_r^T [D1][D1]^T L_r / |L_r|^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "StabilityMatrices",
    "VelocityCommand",
    "AccelerationCommand",
    "frame_rates",
    "check_frames",
    "tracking_matrices",
    "tracking_required_torque",
    "regulator_matrices",
    "regulator_required_torque",
    "singularity_index",
    "orthogonality_index",
    "steering_weights",
    "weighted_min_norm",
    "velocity_steering",
    "acceleration_steering",
    "null_projector",
    "null_motion",
    "rw_null_motion",
    "absolute_work_rate",
    "wheel_speed_excursion",
]

#: Smallest admissible ratio of the eigenvalues of [Q][W][Q]^T (below it [Q] is rank-deficient).
RANK_TOL = 1e-12


# ----------------------------------------------------------------------------- input checks
def check_frames(gs: npt.ArrayLike, gt: npt.ArrayLike, gg: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate three (N, 3) gimbal-frame arrays (N >= 2) and return them as float arrays."""
    if (
        type(gs) is np.ndarray
        and type(gt) is np.ndarray
        and type(gg) is np.ndarray
        and gs.ndim == 2
        and gs.shape[1] == 3
        and gs.shape[0] >= 2
        and gs.shape == gt.shape == gg.shape
        and gs.dtype == gt.dtype == gg.dtype == np.float64
        and math.isfinite(float(gs.sum() + gt.sum() + gg.sum()))
    ):
        return gs, gt, gg  # fast path for the simulation loop: already valid float arrays
    out = []
    for name, g in (("gs", gs), ("gt", gt), ("gg", gg)):
        a = np.asarray(g, dtype=float)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"{name} must have shape (N, 3) (one body-frame axis per VSCMG), got {a.shape}")
        out.append(a)
    n = out[0].shape[0]
    if out[1].shape[0] != n or out[2].shape[0] != n:
        raise ValueError(f"gs, gt, gg must have the same number of rows, got {[o.shape[0] for o in out]}")
    if n < 2:
        raise ValueError(f"a VSCMG cluster needs at least 2 VSCMGs, got N = {n}")
    if not all(np.isfinite(o).all() for o in out):
        raise ValueError("gimbal frames must be finite")
    return out[0], out[1], out[2]


def _per_vscmg(x: npt.ArrayLike, name: str, n: int, *, positive: bool = False, nonneg: bool = False) -> np.ndarray:
    if isinstance(x, (int, float)):
        v = float(x)
        if not math.isfinite(v) or (positive and v <= 0) or (nonneg and v < 0):
            return _per_vscmg(np.array(v), name, n, positive=positive, nonneg=nonneg)  # raises below
        return np.full(n, v)
    a = np.asarray(x, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {a.shape}")
    lo = a.min()
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    if positive and lo <= 0:
        raise ValueError(
            f"{name} must be positive (a VSCMG with zero wheel inertia produces no torque), got {a.tolist()}"
        )
    if nonneg and lo < 0:
        raise ValueError(f"{name} must be non-negative, got {a.tolist()}")
    return a


def _vec3(x: npt.ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    return a


def _gain3(P: npt.ArrayLike, name: str = "P") -> np.ndarray:
    a = np.asarray(P, dtype=float)
    if a.ndim == 0:
        return a * np.eye(3)
    if a.shape == (3,):
        return np.diag(a)
    if a.shape == (3, 3):
        return a
    raise ValueError(f"{name} must be a scalar, a (3,) diagonal or a (3, 3) matrix, got shape {a.shape}")


# ----------------------------------------------------------------------------- stability constraints
@dataclass(frozen=True)
class StabilityMatrices:
    """The 3 x N matrices of a stability constraint ``[D0] Omega_dot + [B] gamma_ddot + [D] gamma_dot = L_r``.

    ``D3`` and ``D4`` are zero for the regulator (4.62).
    """

    D0: np.ndarray
    D1: np.ndarray
    D2: np.ndarray
    D3: np.ndarray
    D4: np.ndarray
    B: np.ndarray
    D: np.ndarray


def frame_rates(
    omega: npt.ArrayLike, gs: np.ndarray, gt: np.ndarray, gg: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gimbal-frame components ``(omega_s, omega_t, omega_g)`` of ``omega``, each (N,).  # (4.18)"""
    w = _vec3(omega, "omega")
    return gs @ w, gt @ w, gg @ w  # (4.18)


def tracking_matrices(
    gs: npt.ArrayLike,
    gt: npt.ArrayLike,
    gg: npt.ArrayLike,
    Js: npt.ArrayLike,
    Jt: npt.ArrayLike,
    Jg: npt.ArrayLike,
    Omega: npt.ArrayLike,
    omega: npt.ArrayLike,
    omega_r: npt.ArrayLike,
) -> StabilityMatrices:
    """Matrices of the tracking stability constraint (4.52)-(4.53), ``[D] = D1 - D2 + D3 + D4``.

    ``omega_r`` is the reference angular velocity in body components (4.43).
    """
    gs, gt, gg = check_frames(gs, gt, gg)
    n = gs.shape[0]
    Js = _per_vscmg(Js, "Js", n, positive=True)
    Jt = _per_vscmg(Jt, "Jt", n, nonneg=True)
    Jg = _per_vscmg(Jg, "Jg", n, nonneg=True)
    Om = _per_vscmg(Omega, "Omega", n)
    wr = _vec3(omega_r, "omega_r")
    ws, wt, _ = frame_rates(omega, gs, gt, gg)
    D0 = (gs * Js[:, None]).T  # (4.52a)
    D1 = (Js[:, None] * ((Om + 0.5 * ws)[:, None] * gt + 0.5 * wt[:, None] * gs)).T  # (4.52b)
    D2 = (0.5 * Jt[:, None] * (wt[:, None] * gs + ws[:, None] * gt)).T  # (4.52c)
    D3 = (Jg[:, None] * (wt[:, None] * gs - ws[:, None] * gt)).T  # (4.52d)
    D4 = (0.5 * (Js - Jt)[:, None] * ((gt @ wr)[:, None] * gs + (gs @ wr)[:, None] * gt)).T  # (4.52e)
    B = (gg * Jg[:, None]).T  # (4.52f)
    return StabilityMatrices(D0, D1, D2, D3, D4, B, D1 - D2 + D3 + D4)  # (4.53)


def tracking_required_torque(
    sigma: npt.ArrayLike,
    omega: npt.ArrayLike,
    omega_r: npt.ArrayLike,
    omega_r_dot: npt.ArrayLike,
    I: npt.ArrayLike,  # noqa: E741  (the dissertation's [I])
    gs: npt.ArrayLike,
    gt: npt.ArrayLike,
    gg: npt.ArrayLike,
    Js: npt.ArrayLike,
    Omega: npt.ArrayLike,
    *,
    K: float,
    P: npt.ArrayLike,
    L: npt.ArrayLike | None = None,
) -> np.ndarray:
    """Required torque of the tracking law (4.54).

    ``I`` is the total inertia (4.36) at the current gimbal angles; ``omega_r``, ``omega_r_dot`` the
    reference rate and its (inertial) derivative in body components (4.43)-(4.44); ``sigma`` the MRP of
    the body relative to the reference frame.
    """
    gs, gt, gg = check_frames(gs, gt, gg)
    n = gs.shape[0]
    s, w = _vec3(sigma, "sigma"), _vec3(omega, "omega")
    dw = w - _vec3(omega_r, "omega_r")  # (4.41)
    Im = np.asarray(I, dtype=float)
    if Im.shape != (3, 3):
        raise ValueError(f"I must have shape (3, 3), got {Im.shape}")
    Js = _per_vscmg(Js, "Js", n, positive=True)
    Om = _per_vscmg(Omega, "Omega", n)
    _, wt, wg = frame_rates(w, gs, gt, gg)
    Lext = np.zeros(3) if L is None else _vec3(L, "L")
    h = Js * Om
    return (
        float(K) * s
        + _gain3(P) @ dw
        + Lext
        - np.cross(w, Im @ w)
        - Im @ _vec3(omega_r_dot, "omega_r_dot")
        - (h * wg) @ gt
        + (h * wt) @ gg
    )  # (4.54)


def regulator_matrices(
    gs: npt.ArrayLike,
    gt: npt.ArrayLike,
    gg: npt.ArrayLike,
    Js: npt.ArrayLike,
    Jt: npt.ArrayLike,
    Jg: npt.ArrayLike,
    Omega: npt.ArrayLike,
    omega: npt.ArrayLike,
) -> StabilityMatrices:
    """Matrices of the regulator stability constraint (4.62)-(4.63), ``[D] = D1 - D2``.

    This ``[D]`` is also the one of the acceleration steering law (4.75) (erratum: ``D1 - D2``).
    """
    gs, gt, gg = check_frames(gs, gt, gg)
    n = gs.shape[0]
    Js = _per_vscmg(Js, "Js", n, positive=True)
    Jt = _per_vscmg(Jt, "Jt", n, nonneg=True)
    Jg = _per_vscmg(Jg, "Jg", n, nonneg=True)
    Om = _per_vscmg(Omega, "Omega", n)
    ws = gs @ _vec3(omega, "omega")  # (4.18)
    gtT = gt.T
    D0 = gs.T * Js  # (4.62a)
    D1 = gtT * (Js * (Om + ws))  # (4.62b)
    D2 = gtT * (Jt * ws)  # (4.62c)
    B = gg.T * Jg  # (4.62d)
    zero = np.zeros((3, n))
    return StabilityMatrices(D0, D1, D2, zero, zero, B, D1 - D2)  # (4.63)


def regulator_required_torque(
    sigma: npt.ArrayLike, omega: npt.ArrayLike, *, K: float, P: npt.ArrayLike, L: npt.ArrayLike | None = None
) -> np.ndarray:
    """Required torque of the regulator ``L_r = K sigma + [P] omega + L``.  # (4.61)

    ``P`` may be a scalar, a (3,) diagonal or a full (3, 3) matrix (e.g. the variable gain (4.94)).
    """
    Lext = np.zeros(3) if L is None else _vec3(L, "L")
    return float(K) * _vec3(sigma, "sigma") + _gain3(P) @ _vec3(omega, "omega") + Lext  # (4.61)


# ----------------------------------------------------------------------------- indices
def singularity_index(D1: npt.ArrayLike, *, h_bar: float = 1.0) -> float:
    """Singularity index ``delta = det([D1][D1]^T) / h_bar^2`` (4.70), (4.71) with ``h_bar != 1``.

    (4.71) divides by ``h_bar^2`` as printed; ``h_bar = 1`` gives the dimensional index of (4.70)
    that the dissertation plots (Fig 4.4(i)) and feeds to the weights (4.72).
    """
    D1 = np.asarray(D1, dtype=float)
    if D1.ndim != 2 or D1.shape[0] != 3:
        raise ValueError(f"D1 must have shape (3, N), got {D1.shape}")
    return _det3(D1 @ D1.T) / float(h_bar) ** 2  # (4.70), (4.71)


def orthogonality_index(D1: npt.ArrayLike, L_r: npt.ArrayLike, *, h_bar: float = 1.0) -> float:
    """Orthogonality index ``O = |[D1]^T L_r|^2 / (h_bar^2 |L_r|^2)`` (4.73), (4.74) (see module erratum).

    Returns 0 for ``L_r = 0``.
    """
    D1 = np.asarray(D1, dtype=float)
    Lr = _vec3(L_r, "L_r")
    n2 = float(Lr @ Lr)
    if n2 == 0.0:
        return 0.0
    p = D1.T @ Lr
    return float(p @ p) / (n2 * float(h_bar) ** 2)  # (4.73), (4.74)


# ----------------------------------------------------------------------------- steering
def steering_weights(delta: float, n: int, *, Ws0: npt.ArrayLike, Wg: npt.ArrayLike, mu: float) -> np.ndarray:
    """Diagonal of the 2N x 2N weight matrix ``[W] = diag(W_s, W_g)``, ``W_s = W_s0 exp(-mu delta)``.  # (4.72)"""
    if mu < 0:
        raise ValueError(f"mu must be non-negative, got {mu}")
    w = np.empty(2 * n)
    w[:n] = _per_vscmg(Ws0, "Ws0", n, nonneg=True) * math.exp(-float(mu) * float(delta))  # (4.72)
    w[n:] = _per_vscmg(Wg, "Wg", n, nonneg=True)
    return w


def _det3(A: np.ndarray) -> float:
    """Determinant of a 3 x 3 matrix by cofactors (cheaper than np.linalg.det in the simulation loop)."""
    a = A.tolist()
    return (
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    )


def _qwq_inverse_times(Q: np.ndarray, w: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``([Q][W][Q]^T)^{-1} rhs`` for a (3,) or (3, k) rhs; ValueError when [Q][W][Q]^T is singular."""
    A = (Q * w) @ Q.T
    tr = float(A[0, 0] + A[1, 1] + A[2, 2])
    det = _det3(A)
    # det / tr^3 <= lambda_min / lambda_max for this symmetric PSD 3 x 3 matrix (0 iff singular): a cheap test
    if not (tr > 0 and det > RANK_TOL * tr**3):
        ev = np.linalg.eigvalsh(A)
        raise ValueError(
            "[Q][W][Q]^T is singular: [Q] (or its weighted columns) is rank-deficient; the gimbal axes "
            f"must not all be parallel and at least 3 weighted columns must span 3-D space (eigenvalues {ev.tolist()})"
        )
    return np.linalg.solve(A, rhs)


def weighted_min_norm(Q: npt.ArrayLike, w: npt.ArrayLike, L_r: npt.ArrayLike) -> np.ndarray:
    """Weighted minimum-norm solution ``[W][Q]^T ([Q][W][Q]^T)^{-1} L_r`` of ``[Q] x = L_r``.  # (4.69)

    ``w`` is the diagonal of ``[W]``. Raises ValueError if ``[Q][W][Q]^T`` is singular.
    """
    Q = np.asarray(Q, dtype=float)
    w = np.asarray(w, dtype=float)
    if Q.ndim != 2 or Q.shape[0] != 3 or w.shape != (Q.shape[1],):
        raise ValueError(f"Q must be (3, m) and w (m,), got {Q.shape} and {w.shape}")
    return w * (Q.T @ _qwq_inverse_times(Q, w, _vec3(L_r, "L_r")))  # (4.69)


@dataclass(frozen=True)
class VelocityCommand:
    """Output of the velocity steering law (4.69): commanded ``Omega_dot`` and ``gamma_dot``."""

    Omega_dot: np.ndarray
    gamma_dot: np.ndarray
    L_a: np.ndarray  # [Q] eta_dot, the torque the command realises
    delta: float
    O: float  # noqa: E741  (the dissertation's orthogonality index O, 4.73)
    w: np.ndarray  # diagonal of [W]
    Q: np.ndarray


def velocity_steering(
    gs: npt.ArrayLike,
    gt: npt.ArrayLike,
    gg: npt.ArrayLike,
    Js: npt.ArrayLike,
    Omega: npt.ArrayLike,
    omega: npt.ArrayLike,
    L_r: npt.ArrayLike,
    *,
    Ws0: npt.ArrayLike,
    Wg: npt.ArrayLike,
    mu: float,
    h_bar: float = 1.0,
) -> VelocityCommand:
    """Velocity-based VSCMG steering (4.64)-(4.72) with ``[Q] = [D0 D1]`` of (4.62) (J_t, J_g neglected).

    ``delta`` (4.70)/(4.71) and ``O`` (4.73)/(4.74) use ``h_bar`` (1 gives the dimensional indices).
    """
    gs, gt, gg = check_frames(gs, gt, gg)
    n = gs.shape[0]
    mats = regulator_matrices(gs, gt, gg, Js, 0.0, 0.0, Omega, omega)
    Q = np.hstack([mats.D0, mats.D1])  # (4.66)
    delta = singularity_index(mats.D1, h_bar=h_bar)
    w = steering_weights(delta, n, Ws0=Ws0, Wg=Wg, mu=mu)
    eta_dot = weighted_min_norm(Q, w, L_r)  # (4.69)
    return VelocityCommand(
        eta_dot[:n], eta_dot[n:], Q @ eta_dot, delta, orthogonality_index(mats.D1, L_r, h_bar=h_bar), w, Q
    )


@dataclass(frozen=True)
class AccelerationCommand:
    """Output of the acceleration steering law (4.83)."""

    Omega_dot: np.ndarray
    gamma_ddot: np.ndarray
    eta_dot_d: np.ndarray  # desired (Omega_dot, gamma_dot) of (4.76)
    delta: float
    O: float  # noqa: E741  (the dissertation's orthogonality index O, 4.73)
    w: np.ndarray
    Q: np.ndarray  # [D0 D] of (4.77)
    D1: np.ndarray


def acceleration_steering(
    gs: npt.ArrayLike,
    gt: npt.ArrayLike,
    gg: npt.ArrayLike,
    Js: npt.ArrayLike,
    Jt: npt.ArrayLike,
    Jg: npt.ArrayLike,
    Omega: npt.ArrayLike,
    omega: npt.ArrayLike,
    gamma_dot: npt.ArrayLike,
    L_r: npt.ArrayLike,
    *,
    K_gd: float,
    Ws0: npt.ArrayLike,
    Wg: npt.ArrayLike,
    mu: float,
    h_bar: float = 1.0,
) -> AccelerationCommand:
    """Acceleration-based VSCMG steering (4.75)-(4.83) with ``[Q] = [D0 D]``, ``[D] = D1 - D2`` (erratum).

    Returns ``Omega_dot`` and ``gamma_ddot = K_gd (gamma_dot_d - gamma_dot)`` (4.83); ``eta_dot_d`` is
    the desired (4.76). The weights use ``delta`` of ``[D1]`` (4.70).
    """
    gs, gt, gg = check_frames(gs, gt, gg)
    n = gs.shape[0]
    if not K_gd > 0:
        raise ValueError(f"K_gd must be positive, got {K_gd}")
    gd = _per_vscmg(gamma_dot, "gamma_dot", n)
    mats = regulator_matrices(gs, gt, gg, Js, Jt, Jg, Omega, omega)
    Q = np.hstack([mats.D0, mats.D])  # (4.77)
    delta = singularity_index(mats.D1, h_bar=h_bar)
    w = steering_weights(delta, n, Ws0=Ws0, Wg=Wg, mu=mu)
    eta_d = weighted_min_norm(Q, w, L_r)  # (4.76)
    return AccelerationCommand(
        eta_d[:n],
        float(K_gd) * (eta_d[n:] - gd),
        eta_d,
        delta,  # (4.83)
        orthogonality_index(mats.D1, L_r, h_bar=h_bar),
        w,
        Q,
        mats.D1,
    )


# ----------------------------------------------------------------------------- null motion
def null_projector(Q: npt.ArrayLike, w: npt.ArrayLike) -> np.ndarray:
    """``[tau] = [I_2N] - [W][Q]^T([Q][W][Q]^T)^{-1}[Q]`` (4.84), size 2N (erratum)."""
    Q = np.asarray(Q, dtype=float)
    w = np.asarray(w, dtype=float)
    if Q.ndim != 2 or Q.shape[0] != 3 or w.shape != (Q.shape[1],):
        raise ValueError(f"Q must be (3, m) and w (m,), got {Q.shape} and {w.shape}")
    return np.eye(Q.shape[1]) - w[:, None] * (Q.T @ _qwq_inverse_times(Q, w, Q))  # (4.84)


def null_motion(
    Q: npt.ArrayLike,
    w: npt.ArrayLike,
    Omega: npt.ArrayLike,
    gamma: npt.ArrayLike,
    Omega_f: npt.ArrayLike,
    gamma_f: npt.ArrayLike,
    *,
    k_e: float,
    a_RW: float,
    a_CMG: float,
) -> np.ndarray:
    """VSCMG null motion ``eta_dot = k_e [tau][A](eta_f - eta)`` (4.85)-(4.91); returns (Omega_dot, gamma_dot).

    ``a_RW``, ``a_CMG`` select the preferred wheel speeds / gimbal angles (4.86) (each 0 or 1).
    """
    Q = np.asarray(Q, dtype=float)
    n = Q.shape[1] // 2
    if Q.shape != (3, 2 * n) or n < 2:
        raise ValueError(f"Q must have shape (3, 2N) with N >= 2, got {Q.shape}")
    for name, a in (("a_RW", a_RW), ("a_CMG", a_CMG)):
        if a not in (0, 1):
            raise ValueError(f"{name} must be 0 or 1, got {a!r}")
    if not k_e > 0:
        raise ValueError(f"k_e must be positive, got {k_e}")
    e = np.concatenate(
        [
            a_RW * (_per_vscmg(Omega_f, "Omega_f", n) - _per_vscmg(Omega, "Omega", n)),
            a_CMG * (_per_vscmg(gamma_f, "gamma_f", n) - _per_vscmg(gamma, "gamma", n)),
        ]
    )  # (4.85)
    return float(k_e) * (null_projector(Q, w) @ e)  # (4.91)


def rw_null_motion(D0: npt.ArrayLike, Omega: npt.ArrayLike, Omega_f: npt.ArrayLike, *, k_e: float) -> np.ndarray:
    """Pure reaction-wheel null motion (gimbals held): ``Omega_dot = k_e ([I] - [D0]^+ [D0])(Omega_f - Omega)``.

    The dashed lines of Fig 4.12: the null motion of ``[D0] Omega_dot = 0`` alone, with the
    Moore-Penrose inverse (``[D0][D0]^T`` may be singular, e.g. coplanar spin axes).
    """
    D0 = np.asarray(D0, dtype=float)
    if D0.ndim != 2 or D0.shape[0] != 3:
        raise ValueError(f"D0 must have shape (3, N), got {D0.shape}")
    n = D0.shape[1]
    e = _per_vscmg(Omega_f, "Omega_f", n) - _per_vscmg(Omega, "Omega", n)
    return float(k_e) * (e - np.linalg.pinv(D0) @ (D0 @ e))


def absolute_work_rate(
    Omega: npt.ArrayLike, gamma_dot: npt.ArrayLike, u_s: npt.ArrayLike, u_g: npt.ArrayLike
) -> np.ndarray:
    """Absolute work rate ``W_dot = sum |Omega_i u_si| + |gamma_dot_i u_gi|`` (4.96); leading axes are kept.

    The energy-use measure of the steering comparisons (every motor's power counted as spent, whatever
    its sign). Not the signed power T-dot of (4.40) (``eqv.vscmg.power``).
    """
    Om, gd, us, ug = (np.asarray(x, dtype=float) for x in (Omega, gamma_dot, u_s, u_g))
    if not (Om.shape == gd.shape == us.shape == ug.shape):
        raise ValueError(
            f"Omega, gamma_dot, u_s, u_g must have one shape, got {[Om.shape, gd.shape, us.shape, ug.shape]}"
        )
    return np.sum(np.abs(Om * us) + np.abs(gd * ug), axis=-1)  # (4.96)


def wheel_speed_excursion(
    t: npt.ArrayLike, Omega: npt.ArrayLike, limit: float
) -> dict[str, float | int | bool | list[int] | None]:
    """Saturation report for wheel-speed histories ``Omega`` (k, N) against ``|Omega| <= limit``.

    Nothing is clipped: the report says whether, when first and for how long (sum of the recorded
    intervals whose start exceeds the limit) a wheel exceeded the limit.
    """
    t = np.asarray(t, dtype=float)
    Om = np.asarray(Omega, dtype=float)
    if not limit > 0:
        raise ValueError(f"the wheel-speed limit must be positive, got {limit}")
    if Om.ndim != 2 or Om.shape[0] != t.shape[0]:
        raise ValueError(f"Omega must be (k, N) with k = len(t) = {t.shape[0]}, got {Om.shape}")
    over = np.any(np.abs(Om) > limit, axis=1)
    first = int(np.argmax(over)) if over.any() else None
    dt = np.diff(t, append=t[-1])
    return {
        "limit": float(limit),
        "saturated": bool(over.any()),
        "first_time": None if first is None else float(t[first]),
        "time_over_limit": float(np.sum(dt[over])),
        "max_abs_Omega": float(np.max(np.abs(Om))),
        "wheels_over": [int(i) for i in np.flatnonzero(np.any(np.abs(Om) > limit, axis=0))],
    }
