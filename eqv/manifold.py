"""RK4 on MuJoCo's configuration manifold the way MuJoCo 4's RK4 does it (Runge-Kutta-Munthe-Kaas).

MuJoCo 4's ``mj_RungeKutta`` writes each ball / free-joint orientation of a stage as q = q0 exp(r) and
integrates the rotation vector r, an ODE on a vector space, so the tableau keeps its order: a stage's
body-frame angular velocity omega is mapped to the rate of r by the inverse differential of the
exponential map, r-dot = dexp^-1_{-r}(omega), before it enters the position increments (its
``rkCorrectVel`` with ``mju_derivExpmap``; the stage evaluations keep the uncorrected velocity).
``mju_derivExpmap`` has no Python binding; :func:`dexp_inv` is ours. This module is named so as not to
collide with an ``eqv/lie.py``.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from eqv import rk4


def dexp_inv(rot: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """dexp^-1_{-r}(v) = v + 1/2 r x v + c(|r|) r x (r x v), c = (1 - (x/2) cot(x/2)) / x^2, rows of (k, 3).

    The rate of the rotation vector r of q = q0 exp(r) for the body-frame angular velocity v. |r| is
    first reduced to (-pi, pi] (the same rotation); c by its series below |r| = 1e-3.
    """
    r = np.array(rot, dtype=float, copy=True).reshape(-1, 3)
    v = np.asarray(vel, dtype=float).reshape(-1, 3)
    x = np.linalg.norm(r, axis=1)
    big = x > np.pi
    if big.any():
        xr = x[big] - 2 * np.pi * np.floor(x[big] / (2 * np.pi) + 0.5)
        r[big] *= (xr / x[big])[:, None]
        x = np.linalg.norm(r, axis=1)
    xx = x * x
    small = x < 1e-3
    c = np.empty_like(x)
    c[small] = 1.0 / 12.0 + xx[small] / 720.0 + xx[small] ** 2 / 30240.0
    xs = x[~small]
    c[~small] = (1.0 - 0.5 * xs / np.tan(0.5 * xs)) / (xs * xs)
    rv = np.cross(r, v)
    return (v + 0.5 * rv + c[:, None] * np.cross(r, rv)).reshape(np.shape(vel))


def rk4_rkmk(
    model: Any, m: mujoco.MjModel, rot_dofs: np.ndarray, t: float, q: np.ndarray, y: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of an ODE model (``rhs(t, q, y, stage) -> (v, y-dot)``) with MuJoCo 4's RKMK positions.

    ``rot_dofs`` (k, 3): the rotational dofs of the ball and free joints. Stage positions are
    ``mj_integratePos(q0, sum_j a_ij V_j, h)`` with V_j the stage velocities corrected by
    :func:`dexp_inv` of the stage's rotation vector h sum_j a_ij V_j (hinge, slide and the free joint's
    translation are unchanged); y advances by the classical tableau.
    """
    V: list[np.ndarray] = []
    K: list[np.ndarray] = []
    v0, k0 = model.rhs(t, q, y, 0)
    V.append(np.array(v0, dtype=float))
    K.append(np.asarray(k0, dtype=float))
    qs = np.empty_like(q)
    for i, row in enumerate(rk4.A, start=1):
        u = rk4.combine(row, V)
        ys = y + h * rk4.combine(row, K)
        qs[:] = q
        mujoco.mj_integratePos(m, qs, u, h)
        vi, ki = model.rhs(t + rk4.C[i] * h, qs.copy(), ys, i)
        Vi = np.array(vi, dtype=float)
        if rot_dofs.size:
            Vi[rot_dofs] = dexp_inv(h * u[rot_dofs], Vi[rot_dofs])  # rkCorrectVel
        V.append(Vi)
        K.append(np.asarray(ki, dtype=float))
    q1 = np.array(q, dtype=float)
    mujoco.mj_integratePos(m, q1, rk4.combine(rk4.B, V), h)
    return q1, y + h * rk4.combine(rk4.B, K)
