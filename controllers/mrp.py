"""MRP attitude feedback laws of section 2.3.4 and their linear gain design.

Pure numpy; every law is a function of the attitude error sigma (MRP, short or shadow set as the
caller's switching dictates), the body rates and the gains, vectorised over leading axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _vec3(name: str, x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{name} must have shape (..., 3), got {a.shape}")
    return a


def _gain_matrix(name: str, P: float | np.ndarray) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim <= 1 and P.shape in ((), (3,)):
        if np.any(~(P > 0)):
            raise ValueError(f"{name} must be positive, got {P.tolist()}")
        return np.diag(np.broadcast_to(P, (3,)))
    if P.shape != (3, 3):
        raise ValueError(f"{name} must be a scalar, 3 diagonal entries or a 3x3 matrix, got shape {P.shape}")
    if np.any(np.linalg.eigvalsh(0.5 * (P + P.T)) <= 0):
        raise ValueError(f"{name} must be positive definite, got {P.tolist()}")
    return P


def gain_matrix(P: float | np.ndarray) -> np.ndarray:
    """A rate gain [P] (scalar, 3 diagonal entries or 3x3) as a validated positive-definite 3x3 matrix."""
    return _gain_matrix("P", P)


def _skew(w: np.ndarray) -> np.ndarray:
    z = np.zeros_like(w[..., 0])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def mrp_tracking(
    sigma: np.ndarray,
    omega: np.ndarray,
    *,
    K: float,
    P: float | np.ndarray,
    inertia: np.ndarray,
    omega_r: np.ndarray | None = None,
    omega_r_dot: np.ndarray | None = None,
) -> np.ndarray:
    """Tracking law (2.70): u = -K sigma - [P] d_omega + [I] omega_r_dot + [omega~][I] omega.

    Parameters
    ----------
    sigma : (..., 3)
        MRP attitude error of the body relative to the reference.
    omega : (..., 3)
        Body angular velocity (body frame).
    K : float
        Attitude gain (> 0).
    P : float, (3,) or (3, 3)
        Rate gain, positive definite.
    inertia : (3, 3)
        Body inertia [I].
    omega_r, omega_r_dot : (..., 3), optional
        Reference rate and its derivative, body components (default 0).
    """
    sigma, omega = _vec3("sigma", sigma), _vec3("omega", omega)
    I = np.asarray(inertia, float)
    if I.shape != (3, 3):
        raise ValueError(f"inertia must be 3x3, got {I.shape}")
    P = _gain_matrix("P", P)
    w_r = np.zeros_like(omega) if omega_r is None else _vec3("omega_r", omega_r)
    wd_r = np.zeros_like(omega) if omega_r_dot is None else _vec3("omega_r_dot", omega_r_dot)
    return tracking_torque(sigma, omega, w_r, wd_r, K=float(K), P=P, inertia=I)  # (2.70)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b on (..., 3) arrays, written out (np.cross's axis handling costs more than the product)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def tracking_torque(
    sigma: np.ndarray,
    omega: np.ndarray,
    omega_r: np.ndarray,
    omega_r_dot: np.ndarray,
    *,
    K: float,
    P: np.ndarray,
    inertia: np.ndarray,
) -> np.ndarray:
    """(2.70) on validated arguments ((..., 3) vectors, [P] and [I] 3x3): the arithmetic of
    :func:`mrp_tracking`, for a loop that validates its gains once."""
    d_omega = omega - omega_r  # (2.60)
    gyro = cross3(omega, omega @ inertia.T)
    return -K * sigma - d_omega @ P.T + omega_r_dot @ inertia.T + gyro  # (2.70)


def mrp_regulator(sigma: np.ndarray, omega: np.ndarray, *, K: float, P: float | np.ndarray) -> np.ndarray:
    """Regulation law (2.71) about a stationary reference: u = -K sigma - [P] omega."""
    sigma, omega = _vec3("sigma", sigma), _vec3("omega", omega)
    if not (np.isfinite(K) and K >= 0):
        raise ValueError(f"K must be a non-negative number, got {K!r}")
    return -K * sigma - omega @ _gain_matrix("P", P).T  # (2.71)


def mrp_saturated(
    sigma: np.ndarray, omega: np.ndarray, *, K: float, P: float | np.ndarray, u_max: float | np.ndarray
) -> np.ndarray:
    """Saturated law (2.88): each axis uses (2.87) unless it exceeds u_max_i, then u_max_i sign(u_us_i)."""
    u_max = np.broadcast_to(np.asarray(u_max, float), (3,))
    if np.any(~np.isfinite(u_max)) or (u_max <= 0).any():
        raise ValueError(f"u_max must be positive, got {u_max.tolist()}")
    u_us = mrp_regulator(sigma, omega, K=K, P=P)  # (2.87)
    return np.where(np.abs(u_us) <= u_max, u_us, u_max * np.sign(u_us))  # (2.88)


def _run_gains(K: float | np.ndarray, P: float | np.ndarray, per_run: bool) -> tuple[np.ndarray, np.ndarray]:
    """Gains for batched evaluation: K (), P (3, 3) shared, or K (B,), P (B, 3, 3) per run."""
    if not per_run:
        if not (np.isfinite(K) and K >= 0):
            raise ValueError(f"K must be a non-negative number, got {K!r}")
        return np.asarray(float(K)), _gain_matrix("P", P)
    Kb = np.asarray(K, dtype=float)
    if Kb.ndim != 1 or not np.all(np.isfinite(Kb) & (Kb >= 0)):
        raise ValueError(f"per-run K must be a (B,) array of non-negative numbers, got shape {Kb.shape}")
    Pb = np.asarray(P, dtype=float)
    if Pb.ndim == 0 or Pb.shape == (3,) or Pb.shape == (3, 3):
        Pb = np.broadcast_to(_gain_matrix("P", Pb), (Kb.size, 3, 3)).copy()
    elif Pb.shape == (Kb.size,):
        Pb = np.stack([_gain_matrix("P", p) for p in Pb])
    elif Pb.shape == (Kb.size, 3):
        Pb = np.stack([_gain_matrix("P", p) for p in Pb])
    elif Pb.shape == (Kb.size, 3, 3):
        Pb = np.stack([_gain_matrix("P", p) for p in Pb])
    else:
        raise ValueError(f"per-run P must be (B,), (B, 3) or (B, 3, 3) for B = {Kb.size}, got {Pb.shape}")
    return Kb, Pb


def _regulate(K: np.ndarray, P: np.ndarray, sigma: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """-K sigma - [P] omega on (k, 3) rows, the product written out (same rounding for any k)."""  # (2.71)
    if P.ndim == 1:  # a shared diagonal [P]: P_ii omega_i, as P @ omega rounds it
        return -K * sigma - omega * P
    w0, w1, w2 = omega[:, 0:1], omega[:, 1:2], omega[:, 2:3]
    Pw = w0 * P[..., 0] + w1 * P[..., 1] + w2 * P[..., 2]
    return -K * sigma - Pw


def _batch_gain(P: np.ndarray) -> np.ndarray:
    """The diagonal of a diagonal (3, 3) [P] (elementwise products), else [P] itself."""
    return np.diag(P).copy() if P.ndim == 2 and np.array_equal(P, np.diag(np.diag(P))) else P


def _rows(sigma: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """sigma, omega (..., 3) as (k, 3) rows, and the leading shape to give back."""
    sigma, omega = _vec3("sigma", sigma), _vec3("omega", omega)
    if sigma.ndim == 2 and sigma.shape == omega.shape:  # rows already (a loop's stage)
        return sigma, omega, sigma.shape[:1]
    lead = np.broadcast_shapes(sigma.shape, omega.shape)[:-1]
    return np.broadcast_to(sigma, lead + (3,)).reshape(-1, 3), np.broadcast_to(omega, lead + (3,)).reshape(-1, 3), lead


@dataclass(frozen=True, kw_only=True, eq=False)
class _MRPGains:
    """K and [P] of (2.71)/(2.87), validated once: shared, or one set per run (``per_run``)."""

    K: float | np.ndarray
    P: float | np.ndarray
    per_run: bool = False
    Kb: np.ndarray = field(init=False, repr=False, compare=False)
    Pb: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        Kb, Pb = _run_gains(self.K, self.P, self.per_run)
        object.__setattr__(self, "Kb", Kb)
        object.__setattr__(self, "Pb", Pb if self.per_run else _batch_gain(Pb))

    def _gains(self, k: int, runs: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if not self.per_run:
            return self.Kb, self.Pb
        if runs is None:
            if k != self.Kb.size:
                raise ValueError(f"per-run gains for {self.Kb.size} runs, {k} states given without their runs")
            return self.Kb[:, None], self.Pb
        return self.Kb[runs][:, None], self.Pb[runs]

    def _regulated(self, sigma: np.ndarray, omega: np.ndarray, runs: np.ndarray | None) -> np.ndarray:
        s, w, lead = _rows(sigma, omega)
        K, P = self._gains(len(s), runs)
        return _regulate(K, P, s, w).reshape(lead + (3,))  # (2.71), (2.87)

    def run_gains(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Each run's gains as arrays, K (n,) and [P] (n, 3, 3) (shared gains repeated)."""
        if self.per_run:
            if self.Kb.size != n:
                raise ValueError(f"per-run gains for {self.Kb.size} runs, batch of {n}")
            return self.Kb.copy(), self.Pb.copy()
        P = np.diag(self.Pb) if self.Pb.ndim == 1 else self.Pb
        return np.full(n, float(self.Kb)), np.broadcast_to(P, (n, 3, 3)).copy()


@dataclass(frozen=True, kw_only=True, eq=False)
class MRPRegulator(_MRPGains):
    """The regulator (2.71) u = -K sigma - [P] omega, its gains validated once: shared, or one set per run.

    Parameters
    ----------
    K : float, or (B,) with ``per_run``
        Attitude gain (>= 0).
    P : float, (3,) or (3, 3); with ``per_run`` also (B,), (B, 3) or (B, 3, 3)
        Rate gain, positive definite.
    per_run : bool
        Whether the gains have a leading run axis of B.

    ``law(sigma, omega)`` is (2.71) on (..., 3) arrays (equal to :func:`mrp_regulator`, tested);
    ``law(sigma, omega, runs)`` on (k, 3) rows, row r with the gains of run ``runs[r]``.
    """

    def __call__(self, sigma: np.ndarray, omega: np.ndarray, runs: np.ndarray | None = None) -> np.ndarray:
        return self._regulated(sigma, omega, runs)  # (2.71)


@dataclass(frozen=True, kw_only=True, eq=False)
class SaturatedMRP(_MRPGains):
    """The gains of the saturated law (2.88): each axis is (2.87) unless |u_us,i| > u_max,i, then
    u_max,i sign(u_us,i). Shared gains, or one set per run (``per_run``: u_max (B,) or (B, 3)).

    The law is pure: ``law(sigma, omega[, runs])`` equals :func:`mrp_saturated`; a loop that locates the
    kinks (where :meth:`kinks` changes sign) freezes each axis' branch with :meth:`branches` at the
    start of a step and evaluates :meth:`on_branches` at its stages (:class:`eqv.laws.RigidBodyLoop`).
    """

    u_max: float | np.ndarray
    ub: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        um = np.asarray(self.u_max, dtype=float)
        if self.per_run:
            um = np.broadcast_to(um[:, None] if um.ndim == 1 else um, (self.Kb.size, 3)).copy()
        else:
            um = np.broadcast_to(um, (3,)).copy()
        if np.any(~(um > 0)) or not np.isfinite(um).all():
            raise ValueError(f"u_max must be positive, got {um.tolist()}")
        object.__setattr__(self, "ub", um)

    def limits(self, k: int, runs: np.ndarray | None = None) -> np.ndarray:
        """u_max of k rows: (3,) shared, or (k, 3) of the runs ``runs``."""
        if not self.per_run:
            return self.ub
        return self.ub if runs is None else self.ub[runs]

    def run_limits(self, n: int) -> np.ndarray:
        """Each run's u_max, (n, 3)."""
        return self.ub.copy() if self.per_run else np.broadcast_to(self.ub, (n, 3)).copy()

    def unsaturated(self, sigma: np.ndarray, omega: np.ndarray, runs: np.ndarray | None = None) -> np.ndarray:
        """(2.87) on (k, 3) rows."""
        return self._regulated(sigma, omega, runs)  # (2.87)

    def kinks(self, sigma: np.ndarray, omega: np.ndarray, runs: np.ndarray | None = None) -> np.ndarray:
        """|u_us,i| - u_max,i: changes sign where axis i enters or leaves saturation."""
        return np.abs(self.unsaturated(sigma, omega, runs)) - self.limits(len(sigma), runs)

    def branches(self, sigma: np.ndarray, omega: np.ndarray, runs: np.ndarray | None = None) -> np.ndarray:
        """Each axis' branch at (sigma, omega): 0 unsaturated, +-1 saturated at +-u_max."""
        u = self.unsaturated(sigma, omega, runs)
        return np.where(np.abs(u) <= self.limits(len(sigma), runs), 0.0, np.sign(u))

    def on_branches(
        self, sigma: np.ndarray, omega: np.ndarray, modes: np.ndarray, runs: np.ndarray | None = None
    ) -> np.ndarray:
        """(2.88) with each axis on the given branch (``modes`` of :meth:`branches`)."""
        u = self.unsaturated(sigma, omega, runs)
        return np.where(modes == 0, u, modes * self.limits(len(sigma), runs))  # (2.88)

    def __call__(self, sigma: np.ndarray, omega: np.ndarray, runs: np.ndarray | None = None) -> np.ndarray:
        return self.on_branches(sigma, omega, self.branches(sigma, omega, runs), runs)  # (2.88)


def mrp_lyapunov(sigma: np.ndarray, omega: np.ndarray, *, K: float, inertia: np.ndarray) -> np.ndarray:
    """Lyapunov function (2.62) with omega_r = 0: V = 1/2 w^T I w + 2 K log(1 + s^T s)."""
    sigma, omega = _vec3("sigma", sigma), _vec3("omega", omega)
    I = np.asarray(inertia, float)
    return 0.5 * np.einsum("...i,ij,...j->...", omega, I, omega) + 2 * K * np.log1p(np.sum(sigma**2, -1))


def mrp_lyapunov_rate(sigma: np.ndarray, omega: np.ndarray, u: np.ndarray, *, K: float) -> np.ndarray:
    """V-dot along the rigid-body motion with control u and omega_r = 0 (2.86): w^T (u + K sigma)."""
    sigma, omega, u = _vec3("sigma", sigma), _vec3("omega", omega), _vec3("u", u)
    return np.sum(omega * (u + K * sigma), -1)  # (2.86)


@dataclass(frozen=True)
class LinearDesign:
    """Linearised closed-loop response per axis of (2.78) (diagonal [I] and [P]).

    Attributes: roots (3, 2) complex (2.79), natural frequencies omega_n (2.80), damping ratios
    zeta (2.81), decay times T (2.82), damped frequencies omega_d (2.83).
    """

    roots: np.ndarray
    omega_n: np.ndarray
    zeta: np.ndarray
    T: np.ndarray
    omega_d: np.ndarray


def linear_design(inertia: np.ndarray, *, K: float, P: np.ndarray) -> LinearDesign:
    """Predicted decay times and damped frequencies of the linearised loop (2.77)-(2.83).

    Uses the corrected (2.80)/(2.81) of the errata: omega_n = sqrt(K I)/(2 I), zeta = P/sqrt(K I).
    """
    I = np.asarray(inertia, float)
    I = np.diag(I) if I.shape == (3, 3) else I
    P = np.asarray(P, float)
    P = np.diag(P) if P.shape == (3, 3) else np.broadcast_to(P, (3,))
    if I.shape != (3,) or (I <= 0).any() or (P <= 0).any() or not K > 0:
        raise ValueError("linear_design needs three positive inertias, positive P_i and K > 0")
    disc = np.sqrt((P**2 - K * I).astype(complex))
    roots = np.stack([-(P + disc) / (2 * I), -(P - disc) / (2 * I)], -1)  # (2.79)
    omega_n = np.sqrt(K * I) / (2 * I)  # (2.80), corrected
    zeta = P / np.sqrt(K * I)  # (2.81), corrected
    T = 2 * I / P  # (2.82)
    omega_d = np.sqrt(np.maximum(K * I - P**2, 0.0)) / (2 * I)  # (2.83)
    return LinearDesign(roots, omega_n, zeta, T, omega_d)
