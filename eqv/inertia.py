"""Physical rigid-body inertias and batched runs of Euler's equations under the feedback laws of 3.6.3.2.

Table 3.5's inertia is lost in the OCR. What its claims say about it can be searched for:
:func:`physical_inertias` draws real mass distributions (positive principal moments meeting the triangle
inequality, turned by random rotations so that [I] is fully populated), and :func:`euler_feedback_runs`
integrates Euler's equations (3.73) for all of them at once under momentum feedback (3.107) or rate
feedback (3.76), with the dissertation's classical RK4 (:mod:`eqv.rk4`) at its fixed step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.mrp import cross3
from controllers.velocity import control_effort, momentum_feedback, rate_feedback
from eqv import rk4
from eqv.errors import InputError

__all__ = ["EulerRuns", "euler_feedback_runs", "physical_inertias"]


def physical_inertias(n: int, *, moments: tuple[float, float] = (0.5, 20.0), seed: int = 0) -> np.ndarray:
    """``n`` random physical inertias, fully populated.

    Principal moments are drawn log-uniformly in ``moments`` and kept when the largest is at most the sum
    of the other two (the triangle inequality every real mass distribution meets); each is turned by a
    uniformly random rotation R: [I] = R diag(J) R^T.

    Parameters
    ----------
    n : int
        Number of inertias (> 0).
    moments : (float, float)
        Range ``0 < lo < hi`` of the principal moments (kg m^2).
    seed : int
        Seed of the generator (the draw is reproducible).

    Returns
    -------
    ndarray, (n, 3, 3)
        Symmetric positive-definite inertias.
    """
    from scipy.spatial.transform import Rotation

    if not (isinstance(n, (int, np.integer)) and n > 0):
        raise InputError(f"n must be a positive integer number of inertias, got {n!r}")
    lo, hi = (float(m) for m in moments)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise InputError(f"moments must be a range 0 < lo < hi of principal moments (kg m^2), got {moments!r}")
    rng = np.random.default_rng(seed)
    kept = np.zeros((0, 3))
    while len(kept) < n:
        J = np.sort(np.exp(rng.uniform(np.log(lo), np.log(hi), size=(2 * n, 3))), axis=1)
        kept = np.concatenate([kept, J[J[:, 0] + J[:, 1] >= J[:, 2]]])
    R = Rotation.random(n, random_state=rng).as_matrix()
    return np.einsum("kij,kj,klj->kil", R, kept[:n], R)


@dataclass(frozen=True)
class EulerRuns:
    """Runs of :func:`euler_feedback_runs`: ``t`` (m,), ``omega`` (n, m, 3), ``T`` and ``effort`` (n, m)."""

    t: np.ndarray
    omega: np.ndarray
    T: np.ndarray
    effort: np.ndarray


def euler_feedback_runs(
    inertia: np.ndarray,
    omega0: np.ndarray,
    *,
    kind: str,
    gain: float | np.ndarray,
    dt: float,
    t_final: float,
) -> EulerRuns:
    """Euler's equations (3.73) of n rigid bodies under one feedback law, classical RK4 at the step ``dt``.

    Parameters
    ----------
    inertia : array_like, (n, 3, 3)
        Symmetric positive-definite inertias (kg m^2), one per run.
    omega0 : array_like, (3,)
        Initial body rate of every run (rad/s).
    kind : {"momentum", "rate"}
        Momentum feedback u = -P [I] omega (3.107) or rate feedback u = -P omega (3.76).
    gain : float or array_like (n,)
        The scalar gain P, one for all runs or one per run.
    dt, t_final : float
        Fixed RK4 step and duration (s); ``t_final / dt`` is rounded to whole steps.

    Returns
    -------
    EulerRuns
        The recorded rates, kinetic energies 1/2 omega^T [I] omega and efforts |u| at every step.
    """
    I = np.asarray(inertia, dtype=float)
    if I.ndim != 3 or I.shape[1:] != (3, 3) or not np.all(np.isfinite(I)):
        raise InputError(f"inertia must be a finite (n, 3, 3) array, got shape {I.shape}")
    if not np.allclose(I, np.swapaxes(I, 1, 2), rtol=0, atol=1e-12) or np.linalg.eigvalsh(I)[:, 0].min() <= 0:
        raise InputError("inertia must hold symmetric positive-definite matrices")
    if kind not in ("momentum", "rate"):
        raise InputError(f"kind must be 'momentum' or 'rate', got {kind!r}")
    P = np.broadcast_to(np.asarray(gain, dtype=float), (len(I),))[:, None]
    if not (np.all(np.isfinite(P)) and np.all(P > 0)):
        raise InputError(f"gain must be positive and finite, one or one per run, got {gain!r}")
    if not (dt > 0 and t_final > 0):
        raise InputError(f"dt and t_final must be positive, got {dt!r}, {t_final!r}")
    I_inv = np.linalg.inv(I)
    w = np.broadcast_to(np.asarray(omega0, dtype=float), (len(I), 3)).copy()

    def torque(w: np.ndarray) -> np.ndarray:
        if kind == "momentum":
            return P * momentum_feedback(I, w, gain=1.0)  # (3.107), linear in the gain
        return P * rate_feedback(w, gain=1.0)  # (3.76)

    def rate(_: int, w: np.ndarray) -> np.ndarray:
        Iw = np.einsum("kij,kj->ki", I, w)
        return np.einsum("kij,kj->ki", I_inv, -cross3(w, Iw) + torque(w))  # (3.73)

    steps = int(round(t_final / dt))
    omega = np.empty((len(I), steps + 1, 3))
    omega[:, 0] = w
    for k in range(steps):
        w = rk4.step(rate, w, dt)
        omega[:, k + 1] = w
    T = 0.5 * np.einsum("kmi,kij,kmj->km", omega, I, omega)
    effort = control_effort(np.stack([torque(omega[:, m]) for m in range(steps + 1)], axis=1))
    return EulerRuns(np.arange(steps + 1) * dt, omega, T, effort)
