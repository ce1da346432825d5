"""Tests of controllers.velocity: the feedback laws of 3.6 against identities and independent builds.

Independent truths: numpy ``eigh`` factors (M = C^T S^2 C built here, not by the code under test),
explicit per-mode sums, the EQV forcing identity epsilon = S^-1 C Q = -P eta (3.72)/(3.85), the power
identities (3.86)/(3.108), and analytic inverses for the gain-matching rule. Tolerance 1e-12 relative
for algebra (a few roundings of O(1) numbers at n <= 6).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.velocity import (
    control_effort,
    eqv_feedback,
    eqv_feedback_scalar,
    momentum_feedback,
    rate_feedback,
    velocity_feedback,
)
from eqv.tuning import GainMatch, match_gain

RTOL = 1e-12


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.5 * np.eye(n)


def _factors(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lam, E = np.linalg.eigh(M)
    return E.T, np.sqrt(lam)


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_scalar_eqv_equals_momentum_shortcut(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(50):
        M, v = _spd(rng, n), rng.normal(size=n)
        C, S = _factors(M)
        Q87 = eqv_feedback(C, S, v, gain=0.7)
        Q88 = eqv_feedback_scalar(M, v, gain=0.7)
        np.testing.assert_allclose(Q87, -0.7 * M @ v, rtol=RTOL, atol=RTOL * np.abs(M @ v).max())
        np.testing.assert_allclose(Q88, -0.7 * M @ v, rtol=0, atol=RTOL * np.abs(M @ v).max())


@pytest.mark.parametrize("kind", ["vector", "matrix"])
def test_eqv_forcing_is_minus_p_eta(kind: str) -> None:
    """(3.72) with (3.87): epsilon = S^-1 C Q = -P^eta eta, and T-dot = v^T Q = -eta^T P eta (3.86)."""
    rng = np.random.default_rng(7)
    n = 4
    for _ in range(50):
        M, v = _spd(rng, n), rng.normal(size=n)
        C, S = _factors(M)
        P = rng.uniform(0.2, 2.0, size=n) if kind == "vector" else _spd(rng, n)
        Pm = np.diag(P) if kind == "vector" else P
        Q = eqv_feedback(C, S, v, gain=P)
        eta = S * (C @ v)
        eps = (C @ Q) / S
        np.testing.assert_allclose(eps, -Pm @ eta, rtol=RTOL, atol=RTOL * np.abs(Pm @ eta).max())
        assert abs(v @ Q + eta @ Pm @ eta) <= RTOL * (eta @ Pm @ eta)


def test_per_mode_gain_is_sum_over_modes() -> None:
    """Diagonal P: Q = -sum_i p_i lam_i c_i (c_i . v), a loop over eigenpairs."""
    rng = np.random.default_rng(3)
    M, v = _spd(rng, 3), rng.normal(size=3)
    C, S = _factors(M)
    p = np.array([0.5, 0.7, 0.9])
    expected = -sum(p[i] * S[i] ** 2 * C[i] * (C[i] @ v) for i in range(3))
    np.testing.assert_allclose(eqv_feedback(C, S, v, gain=p), expected, rtol=RTOL)
    # the sign of an eigenvector is immaterial for a diagonal gain
    C2 = C * np.array([[1.0], [-1.0], [1.0]])
    np.testing.assert_allclose(eqv_feedback(C2, S, v, gain=p), expected, rtol=RTOL)


def test_eqv_batched_matches_loop() -> None:
    rng = np.random.default_rng(11)
    Ms = np.stack([_spd(rng, 3) for _ in range(8)])
    vs = rng.normal(size=(8, 3))
    lam, E = np.linalg.eigh(Ms)
    C, S = np.swapaxes(E, -1, -2), np.sqrt(lam)
    P = _spd(rng, 3)
    batched = eqv_feedback(C, S, vs, gain=P)
    loop = np.stack([eqv_feedback(C[k], S[k], vs[k], gain=P) for k in range(8)])
    np.testing.assert_allclose(batched, loop, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(
        eqv_feedback_scalar(Ms, vs, gain=0.3),
        np.stack([-0.3 * Ms[k] @ vs[k] for k in range(8)]),
        rtol=0,
        atol=1e-14 * 0.3 * np.abs(Ms).max(),
    )


def test_potential_gradient_is_added() -> None:
    rng = np.random.default_rng(5)
    M, v, Vx = _spd(rng, 3), rng.normal(size=3), rng.normal(size=3)
    C, S = _factors(M)
    np.testing.assert_allclose(eqv_feedback(C, S, v, gain=0.4, potential_gradient=Vx), Vx - 0.4 * M @ v, rtol=RTOL)
    np.testing.assert_allclose(eqv_feedback_scalar(M, v, gain=0.4, potential_gradient=Vx), Vx - 0.4 * M @ v, rtol=RTOL)
    np.testing.assert_allclose(velocity_feedback(v, gain=2.0, potential_gradient=Vx), Vx - 2.0 * v, rtol=RTOL)


def test_classical_and_rigid_body_laws() -> None:
    rng = np.random.default_rng(9)
    v = rng.normal(size=3)
    P = _spd(rng, 3)
    np.testing.assert_array_equal(velocity_feedback(v, gain=1.5), -1.5 * v)
    np.testing.assert_allclose(velocity_feedback(v, gain=P), -P @ v, rtol=RTOL)
    np.testing.assert_array_equal(rate_feedback(v, gain=np.array([1.0, 2.0, 3.0])), -np.array([1.0, 2.0, 3.0]) * v)
    I = np.array([[7.0, 3.0, 1.0], [3.0, 4.0, -2.0], [1.0, -2.0, 7.0]])
    u = momentum_feedback(I, v, gain=0.33)
    np.testing.assert_allclose(u, -0.33 * I @ v, rtol=RTOL)
    T = 0.5 * v @ I @ v
    assert abs(v @ u + 2 * 0.33 * T) <= RTOL * T  # (3.108)
    np.testing.assert_allclose(control_effort(np.stack([u, 2 * u])), [np.linalg.norm(u), 2 * np.linalg.norm(u)])


@pytest.mark.parametrize(
    "call, err",
    [
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.ones(2), gain=1.0), ValueError),  # C vs v
        (lambda: eqv_feedback(np.eye(3), np.ones(2), np.ones(3), gain=1.0), ValueError),  # S vs v
        (lambda: eqv_feedback(np.eye(3), -np.ones(3), np.ones(3), gain=1.0), ValueError),  # S <= 0
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.ones(3), gain=np.ones(2)), ValueError),
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.ones(3), gain=-1.0), ValueError),
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.ones(3), gain=np.array([1.0, 0.0, 1.0])), ValueError),
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.ones(3), gain=np.diag([1.0, -1.0, 1.0])), ValueError),
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.ones(3), gain=np.triu(np.ones((3, 3)))), ValueError),
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.array([1.0, np.nan, 0.0]), gain=1.0), ValueError),
        (lambda: eqv_feedback(np.eye(3), np.ones(3), "abc", gain=1.0), TypeError),
        (lambda: eqv_feedback(np.eye(3), np.ones(3), np.ones(3), gain=True), TypeError),
        (lambda: eqv_feedback_scalar(np.eye(3), np.ones(3), gain=np.ones(3)), ValueError),  # scalar only
        (lambda: eqv_feedback_scalar(np.eye(2), np.ones(3), gain=1.0), ValueError),
        (lambda: eqv_feedback_scalar(np.eye(3), np.ones(3), gain=1.0, potential_gradient=np.ones(2)), ValueError),
        (lambda: velocity_feedback(np.ones(3), gain=np.ones((2, 2))), ValueError),
        (lambda: momentum_feedback(np.diag([1.0, -1.0, 1.0]), np.ones(3), gain=1.0), ValueError),
        (lambda: momentum_feedback(np.eye(3), np.ones(3), gain=np.ones(3)), ValueError),
        (lambda: rate_feedback(np.ones(3), gain=float("inf")), ValueError),
        (lambda: rate_feedback(None, gain=1.0), TypeError),
    ],
)
def test_bad_input(call, err) -> None:
    with pytest.raises(err):
        call()


def test_match_gain_linear_and_nonlinear() -> None:
    m = match_gain(lambda g: 3.0 * g, 6.9)
    assert isinstance(m, GainMatch)
    assert abs(m.gain - 2.3) <= 1e-9 * 2.3 and abs(m.peak - 6.9) <= 1e-8
    # nonlinear, increasing; root outside the initial bracket (needs widening upwards)
    f = lambda g: g**2 + np.sqrt(g)  # noqa: E731
    m = match_gain(f, 1000.0, bracket=(0.5, 1.0))
    exact = __import__("scipy.optimize", fromlist=["brentq"]).brentq(lambda g: f(g) - 1000.0, 1.0, 100.0, xtol=1e-14)
    assert abs(m.gain - exact) <= 1e-9 * exact
    assert m.bracket[0] <= m.gain <= m.bracket[1]
    # root below the bracket (needs widening downwards)
    m = match_gain(lambda g: 2.0 * g, 0.01, bracket=(1.0, 2.0))
    assert abs(m.gain - 0.005) <= 1e-9 * 0.005


def test_match_gain_errors() -> None:
    with pytest.raises(ValueError, match="no gain"):
        match_gain(lambda g: 1.0, 5.0, max_expand=5)
    with pytest.raises(ValueError, match="target"):
        match_gain(lambda g: g, -1.0)
    with pytest.raises(ValueError, match="bracket"):
        match_gain(lambda g: g, 1.0, bracket=(2.0, 1.0))
    with pytest.raises(ValueError, match="non-finite"):
        match_gain(lambda g: float("nan"), 1.0)
    with pytest.raises(TypeError):
        match_gain(3.0, 1.0)  # type: ignore[arg-type]
