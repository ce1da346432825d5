"""The one RK4: MuJoCo 4's tableau (``mj_RungeKutta``) and its numpy step.

Every fixed-step integration of the project takes its coefficients from here: the ODE models
(:func:`eqv.sim.rk4_step`, :func:`eqv.manifold.rk4_rkmk`), the direct method of :mod:`eqv.optimal`,
and the compiled stages of MuJoCo plants (:mod:`eqv.lie`, whose numba kernels read :data:`B` as
compile-time constants). The combination is MuJoCo's: ``x1 = x0 + h (k1 b1 + k2 b2 + k3 b3 + k4 b4)``,
so an ODE model stepped here and MuJoCo's own RK4 round alike. The independent references of
:mod:`eqv.reference` integrate with scipy and do not use this module.
"""

from __future__ import annotations

from typing import Callable, Sequence, TypeVar

import numpy as np

#: Stage coefficients a_ij (row i: stage i + 1 from stages 0..i), weights b_i and nodes c_i of
#: classical RK4, as ``mj_RungeKutta`` holds them.
A: tuple[tuple[float, ...], ...] = ((0.5,), (0.0, 0.5), (0.0, 0.0, 1.0))
B: tuple[float, float, float, float] = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)
C: tuple[float, float, float, float] = (0.0, 0.5, 0.5, 1.0)
#: The non-zero a_ij of the classical tableau, a_{i+1, i} (i = 0, 1, 2): the sub-diagonal of :data:`A`,
#: for compiled stages that index it.
A_SUB: tuple[float, float, float] = (A[0][0], A[1][1], A[2][2])

X = TypeVar("X", np.ndarray, complex, float)


def combine(weights: Sequence[float], vectors: Sequence[X]) -> X:
    """``sum_j vectors[j] * weights[j]`` in order (the rounding of MuJoCo's combination)."""
    out = vectors[0] * weights[0]
    for a, x in zip(weights[1:], vectors[1:]):
        out = out + x * a
    return out


def step(f: Callable[[int, X], X], z: X, h: float) -> X:
    """One classical RK4 step of z' = f: ``f(i, z_i)`` is the rate at stage i (0..3, node ``C[i]``), whose
    state is ``z_i = z + (a_i h) k_{i-1}``; returns ``z + h (k1 b1 + ... + k4 b4)``."""
    k1 = f(0, z)
    k2 = f(1, z + (A_SUB[0] * h) * k1)
    k3 = f(2, z + (A_SUB[1] * h) * k2)
    k4 = f(3, z + (A_SUB[2] * h) * k3)
    return z + combine(B, (k1, k2, k3, k4)) * h
