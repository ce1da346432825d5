"""The one RK4 (eqv.rk4): the tableau against the RK4 stability polynomial, fourth order on a
nonlinear ODE against its exact solution, and the compiled MuJoCo-plant stage (eqv.lie) against it."""

from __future__ import annotations

import numpy as np

from eqv import rk4
from eqv.lie import rk_final


def test_linear_ode_gives_the_rk4_polynomial() -> None:
    """y' = lam y: one step multiplies y by 1 + z + z^2/2 + z^3/6 + z^4/24, z = lam h (1e-15 relative)."""
    for lam in (-2.0, 0.7, -0.3 + 1.1j):
        for h in (0.1, 0.5):
            y1 = rk4.step(lambda i, y, lam=lam: lam * y, np.array([1.0 + 0j]), h)[0]
            z = lam * h
            assert abs(y1 - (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)) <= 1e-15 * abs(y1)


def test_fourth_order_on_a_nonlinear_ode() -> None:
    """y' = -y^2 from y(0) = 1 (exact y = 1 / (1 + t)): the error at t = 1 falls ~16x per halving of h."""
    errs = []
    for n in (10, 20, 40, 80):
        y, h = np.array([1.0]), 1.0 / n
        for _ in range(n):
            y = rk4.step(lambda i, yy: -(yy**2), y, h)
        errs.append(abs(y[0] - 0.5))
    ratios = [a / b for a, b in zip(errs, errs[1:])]
    assert all(13.0 < r < 17.0 for r in ratios), ratios


def test_time_dependent_rate_sees_the_stage_nodes() -> None:
    """f(i, y) = cos(t + c_i h): the step is Simpson's rule of the integral (1e-15 absolute)."""
    t, h = 0.3, 0.2
    y1 = rk4.step(lambda i, y: np.cos(t + rk4.C[i] * h) + 0 * y, np.zeros(1), h)[0]
    simpson = h / 6 * (np.cos(t) + 4 * np.cos(t + h / 2) + np.cos(t + h))
    assert abs(y1 - simpson) <= 1e-15


def test_compiled_plant_combination_is_the_tableau() -> None:
    """eqv.lie.rk_final (the MuJoCo plant's step, compiled) combines hinge-joint stages with rk4.B bit for bit."""
    rng = np.random.default_rng(0)
    k, n = 3, 4
    q0, v0 = rng.standard_normal((k, n)), rng.standard_normal((k, n))
    c1, c2, v3 = (rng.standard_normal((k, n)) for _ in range(3))
    F = [rng.standard_normal((k, n)) for _ in range(4)]
    h = np.full(k, 0.01)
    lin = np.array([np.arange(n), np.arange(n)], dtype=np.int64)
    quat = np.zeros((2, 0), dtype=np.int64)
    qn, vn = rk_final(q0, v0, c1, c2, v3, np.zeros((k, n)), *F, h, lin, quat)
    assert np.array_equal(vn, v0 + rk4.combine(rk4.B, F) * h[:, None])
    assert np.array_equal(qn, q0 + rk4.combine(rk4.B, [v0, c1, c2, v3]) * h[:, None])
