"""The one RK4 (eqv.rk4): the tableau against the RK4 stability polynomial, fourth order on a
nonlinear ODE against its exact solution, and the compiled MuJoCo-plant stage (eqv.lie) against it."""

from __future__ import annotations

import numpy as np

from eqv import mjc, rk4
from eqv.sim import kernel
from eqv.system import System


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


def test_compiled_plant_stage_is_the_tableau() -> None:
    """eqv.sim.kernel's compiled stage (the MuJoCo plant's one compiled RK4, mj_integratePos through ctypes)
    on a hinge chain: each stage's state and the step's end are eqv.rk4's A and B combinations, bit for bit."""
    stages = kernel.stage_kernels()
    assert stages is not None
    step, _, ipos = stages
    m = System("three_link").model
    rng = np.random.default_rng(0)
    n, h = m.nv, 0.01
    q0, v0 = rng.standard_normal(n), rng.standard_normal(n)
    F = [rng.standard_normal(n) for _ in range(4)]
    W = np.zeros((11, n))
    W[0], W[1] = q0, v0
    qpos, qvel = q0.copy(), v0.copy()
    vs = [v0]
    for i in range(4):
        step(i, W, qpos, qvel, F[i].copy(), h, mjc.model_pointer(m), np.zeros(0, dtype=np.int64), ipos)
        if i < 3:
            assert np.array_equal(qvel, v0 + (rk4.A_SUB[i] * F[i]) * h)
            assert np.array_equal(qpos, q0 + (rk4.A_SUB[i] * vs[-1]) * h)
            vs.append(qvel.copy())
    assert np.array_equal(qvel, v0 + rk4.combine(rk4.B, F) * h)
    assert np.array_equal(qpos, q0 + rk4.combine(rk4.B, vs) * h)
