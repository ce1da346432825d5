"""Velocity (damping) feedback laws of dissertation 3.6 (the gain-matching rule of 3.6.3 is in :mod:`eqv.tuning`).

Every law is a pure function of the quantities it needs (numpy only, no simulator):

* :func:`eqv_feedback` -- EQV feedback (3.87), Q = V_x - C^T S P^eta eta with eta = S C v, for a
  scalar, per-mode (diagonal, given as a vector) or full-matrix P^eta. Then the EQV forcing
  (3.72) is epsilon = S^-1 C Q = -P^eta eta (3.85) and the power is T-dot = -eta^T P^eta eta (3.86).
* :func:`eqv_feedback_scalar` -- the scalar shortcut (3.88), Q = V_x - P^eta M v (a momentum-like
  feedback; no eigenfactors needed). Equal to (3.87) for a scalar gain.
* :func:`velocity_feedback` -- classical output velocity feedback (3.89), Q = V_x - P^xdot v.
* :func:`momentum_feedback` -- rigid-body momentum feedback (3.107), u = -P^omega I omega.
* :func:`rate_feedback` -- rigid-body rate feedback (3.76), u = -P^omega omega.

``V_x`` is the gradient of the potential (``potential_gradient``, default none). In MuJoCo a
conservative spring force is ``qfrc_passive = -V_x``, so passing ``-qfrc_passive`` cancels it, as
(3.87)-(3.89) do.

Shapes: ``v`` is ``(..., n)``; ``M``, ``C`` are ``(..., n, n)`` and ``S`` is ``(..., n)`` with
leading axes broadcasting against ``v``'s. Gains: a positive scalar; a vector ``(n,)`` of positive
per-mode (diagonal) gains; or a symmetric positive-definite ``(n, n)`` matrix. Coordinates are the
caller's: the scalar laws (3.88)/(3.107) are invariant under a change of generalised coordinates
(Q_q = T^T Q_theta), the per-mode (3.87) and the classical (3.89) laws are not.
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np

__all__ = [
    "control_effort",
    "eqv_feedback",
    "eqv_feedback_scalar",
    "momentum_feedback",
    "rate_feedback",
    "velocity_feedback",
]


# ----------------------------------------------------------------------------- validation
def _array(x: object, name: str) -> np.ndarray:
    if isinstance(x, (str, bytes)) or x is None:
        raise TypeError(f"{name} must be a numeric array, got {type(x).__name__}")
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array, got {type(x).__name__}") from None
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got non-finite entries")
    return a


def _vector(x: object, name: str, n: int | None = None) -> np.ndarray:
    a = _array(x, name)
    if a.ndim < 1 or (n is not None and a.shape[-1] != n):
        want = "(..., n)" if n is None else f"(..., {n})"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return a


def _square(x: object, name: str, n: int) -> np.ndarray:
    a = _array(x, name)
    if a.ndim < 2 or a.shape[-2:] != (n, n):
        raise ValueError(f"{name} must have shape (..., {n}, {n}) to match v of length {n}, got {a.shape}")
    return a


def _check_spd(P: np.ndarray, name: str) -> None:
    scale = max(float(np.abs(P).max()), np.finfo(float).tiny)
    if np.abs(P - P.T).max() > 1e-12 * scale:
        raise ValueError(f"{name} must be symmetric, max |P - P^T| = {np.abs(P - P.T).max():.3g}")
    if np.linalg.eigvalsh(P).min() <= 0:
        raise ValueError(f"{name} must be positive definite, smallest eigenvalue {np.linalg.eigvalsh(P).min():.6g}")


def _gain(gain: object, n: int, name: str = "gain", *, scalar_only: bool = False) -> float | np.ndarray:
    """A validated gain: float (scalar), (n,) vector (diagonal) or (n, n) SPD matrix."""
    if isinstance(gain, bool):
        raise TypeError(f"{name} must be a number or array, got bool")
    if isinstance(gain, Real):
        g = float(gain)
        if not (math.isfinite(g) and g > 0):
            raise ValueError(f"{name} must be a positive finite number, got {gain!r}")
        return g
    P = _array(gain, name)
    if P.ndim == 0:
        return _gain(float(P), n, name, scalar_only=scalar_only)
    if scalar_only:
        raise ValueError(f"{name} must be a positive scalar for this law, got an array of shape {P.shape}")
    if P.shape == (n,):
        if not (P > 0).all():
            raise ValueError(f"per-mode {name} must be positive, got {P.tolist()}")
        return P
    if P.shape == (n, n):
        _check_spd(P, name)
        return P
    raise ValueError(
        f"{name} must be a positive scalar, a ({n},) vector of per-mode gains or a "
        f"({n}, {n}) positive-definite matrix, got shape {P.shape}"
    )


def _apply(gain: float | np.ndarray, x: np.ndarray) -> np.ndarray:
    """P x on the last axis for a scalar, diagonal (vector) or full-matrix gain."""
    if isinstance(gain, float) or gain.ndim == 1:
        return gain * x
    return x @ gain.T


def _add_potential(Q: np.ndarray, potential_gradient: object | None, n: int) -> np.ndarray:
    if potential_gradient is None:
        return Q
    Vx = _vector(potential_gradient, "potential_gradient", n)
    return Q + Vx


# ----------------------------------------------------------------------------- laws
def eqv_feedback(
    C: np.ndarray,
    S: np.ndarray,
    v: np.ndarray,
    *,
    gain: float | np.ndarray,
    potential_gradient: np.ndarray | None = None,
) -> np.ndarray:
    """EQV velocity feedback (3.87): Q = V_x - C^T S P^eta eta, eta = S C v.

    Parameters
    ----------
    C : array_like, (..., n, n)
        Eigenvector rows of M = C^T diag(S)^2 C (3.14)-(3.16).
    S : array_like, (..., n)
        Square roots of the eigenvalues, positive.
    v : array_like, (..., n)
        Generalised velocities in the coordinates M is expressed in.
    gain : float, (n,) or (n, n)
        P^eta: scalar, per-mode (acts on eta_i) or symmetric positive-definite matrix.
    potential_gradient : array_like, (..., n), optional
        V_x, added to Q (cancels conservative forces).

    Returns
    -------
    ndarray, (..., n)
        Generalised force Q in the coordinates of v.
    """
    v = _vector(v, "v")
    n = v.shape[-1]
    C = _square(C, "C", n)
    S = _vector(S, "S", n)
    if not (S > 0).all():
        raise ValueError(f"S must be positive (square roots of the eigenvalues of M), got min {S.min():.6g}")
    P = _gain(gain, n, "gain")
    eta = S * np.einsum("...ij,...j->...i", C, v)  # (3.20)
    Q = -np.einsum("...ji,...j->...i", C, S * _apply(P, eta))  # (3.87)
    return _add_potential(Q, potential_gradient, n)


def eqv_feedback_scalar(
    M: np.ndarray, v: np.ndarray, *, gain: float, potential_gradient: np.ndarray | None = None
) -> np.ndarray:
    """Scalar EQV feedback (3.88): Q = V_x - P^eta M v (momentum-like; no eigenfactors).

    Parameters
    ----------
    M : array_like, (..., n, n)
        Mass matrix in the coordinates of v.
    v : array_like, (..., n)
        Generalised velocities.
    gain : float
        Positive scalar P^eta; kinetic energy then obeys T-dot = -2 P^eta T (3.97).
    potential_gradient : array_like, (..., n), optional
        V_x, added to Q.
    """
    v = _vector(v, "v")
    n = v.shape[-1]
    M = _square(M, "M", n)
    P = _gain(gain, n, "gain", scalar_only=True)
    Q = -P * np.einsum("...ij,...j->...i", M, v)  # (3.88)
    return _add_potential(Q, potential_gradient, n)


def velocity_feedback(
    v: np.ndarray, *, gain: float | np.ndarray, potential_gradient: np.ndarray | None = None
) -> np.ndarray:
    """Classical velocity feedback (3.89): Q = V_x - P^xdot v.

    ``v`` are the velocities of the coordinates the law is designed in (the dissertation uses the
    absolute link rates theta-dot for chains, the body rates omega for a rigid body); map the force
    back with the transpose of the velocity map (Q_q = T^T Q_theta).
    """
    v = _vector(v, "v")
    n = v.shape[-1]
    P = _gain(gain, n, "gain")
    Q = -_apply(P, v)  # (3.89)
    return _add_potential(Q, potential_gradient, n)


def momentum_feedback(I: np.ndarray, omega: np.ndarray, *, gain: float) -> np.ndarray:
    """Rigid-body momentum feedback (3.107): u = -P^omega [I] omega (then T-dot = -2 P^omega T, 3.108).

    Parameters
    ----------
    I : array_like, (..., n, n)
        Inertia matrix (body frame), symmetric positive definite.
    omega : array_like, (..., n)
        Body angular velocity.
    gain : float
        Positive scalar P^omega (the dissertation's P^eta in 3.111).
    """
    omega = _vector(omega, "omega")
    n = omega.shape[-1]
    I = _square(I, "I", n)
    if I.ndim == 2:
        _check_spd(I, "I")
    P = _gain(gain, n, "gain", scalar_only=True)
    return -P * np.einsum("...ij,...j->...i", I, omega)  # (3.107)


def rate_feedback(omega: np.ndarray, *, gain: float | np.ndarray) -> np.ndarray:
    """Rigid-body rate feedback (3.76): u = -[P^omega] omega (scalar, per-axis or SPD matrix gain)."""
    omega = _vector(omega, "omega")
    P = _gain(gain, omega.shape[-1], "gain")
    return -_apply(P, omega)  # (3.76)


def control_effort(Q: np.ndarray) -> np.ndarray:
    """Control effort |Q| (Euclidean norm over the last axis), the quantity of Figs 3.9-3.11."""
    return np.linalg.norm(_vector(Q, "Q"), axis=-1)
