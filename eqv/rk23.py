"""The variable-step RK3/4 of the dissertation's constrained runs: the Bogacki-Shampine 3(2) pair with
``scipy.integrate.RK23``'s step control and dense output, compiled.

``scipy.integrate.RK23`` (the pair the dissertation's "variable step RK3/4" stands for, 3.5) costs ~30 us of
Python per right-hand side around a compiled right-hand side of about the same cost. The pieces here do its
arithmetic in the order scipy does (its BLAS products are numba's ``np.dot`` on the same shapes and layouts,
the same OpenBLAS kernels on the development machine), so a compiled driver built from them
(``solve_rk23`` of the constrained models in :mod:`eqv.constraints`) takes scipy's steps: ``tests/test_constraints.py``
checks its rows and step counts against ``scipy.integrate.RK23`` on the same model. :func:`initial_step`
is scipy's ``select_initial_step`` (Hairer, Norsett and Wanner, II.4), for the first step.

The step control (``_step_impl`` of scipy's ``RungeKutta``): the error estimate
``h sum_i E_i k_i`` in the RMS norm scaled by ``atol + rtol max(|y|, |y_new|)``; a step is accepted when
that norm is below 1; the next step is scaled by ``min(10, 0.9 norm^(-1/3))`` (at most 1 right after a
rejection), a rejected one by ``max(0.2, 0.9 norm^(-1/3))``.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

#: The tableau of scipy's RK23 (Bogacki and Shampine 1989): nodes, stage coefficients, the 3rd order
#: weights, the error weights (3rd minus 2nd order, with the FSAL stage) and the dense-output matrix.
C = np.array([0.0, 1.0 / 2.0, 3.0 / 4.0])
A = np.array([[0.0, 0.0, 0.0], [1.0 / 2.0, 0.0, 0.0], [0.0, 3.0 / 4.0, 0.0]])
B = np.array([2.0 / 9.0, 1.0 / 3.0, 4.0 / 9.0])
E = np.array([5.0 / 72.0, -1.0 / 12.0, -1.0 / 9.0, 1.0 / 8.0])
P = np.array([[1.0, -4.0 / 3.0, 5.0 / 9.0], [0.0, 1.0, -2.0 / 3.0], [0.0, 4.0 / 3.0, -8.0 / 9.0], [0.0, -1.0, 1.0]])
SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
ERROR_EXPONENT = -1.0 / 3.0  # -1 / (error estimator order 2 + 1)


def _rms_py(x: np.ndarray) -> float:
    """scipy's ``norm``: ``np.linalg.norm(x) / sqrt(x.size)`` (the 2-norm as ``sqrt(x . x)``, numpy's)."""
    return math.sqrt(np.dot(x, x)) / x.shape[0] ** 0.5


def _combine_py(K: np.ndarray, y: np.ndarray, h: float, K3: np.ndarray, y_new: np.ndarray) -> None:
    """y_new = y + h (K^T B) over the first three stages (``rk_step``'s ``np.dot(K[:-1].T, B)``); ``K3`` is
    (3, n) scratch, so the product takes numpy's layout (the transposed C-ordered stages)."""
    for s in range(3):
        for i in range(y.shape[0]):
            K3[s, i] = K[s, i]
    d = np.dot(K3.T, B)
    for i in range(y.shape[0]):
        y_new[i] = y[i] + h * d[i]


def _error_norm_py(K: np.ndarray, h: float, y: np.ndarray, y_new: np.ndarray, rtol: float, atol: float) -> float:
    """The RMS norm of the error estimate ``(K^T E) h`` scaled by ``atol + max(|y|, |y_new|) rtol``."""
    err = np.dot(K.T, E) * h
    for i in range(y.shape[0]):
        err[i] = err[i] / (atol + max(abs(y[i]), abs(y_new[i])) * rtol)
    return rms(err)


def _dense_py(K: np.ndarray, y_old: np.ndarray, t_old: float, h: float, t: float, out: np.ndarray) -> None:
    """scipy's ``RkDenseOutput`` at t within the step [t_old, t_old + h]: ``Q = K^T P``,
    ``y = h Q [x, x^2, x^3] + y_old`` with x = (t - t_old) / h."""
    Q = np.dot(K.T, P)
    x = (t - t_old) / h
    p = np.empty(3)
    p[0] = x
    p[1] = p[0] * x
    p[2] = p[1] * x
    d = np.dot(Q, p)
    for i in range(y_old.shape[0]):
        out[i] = h * d[i] + y_old[i]


def _factor_py(error_norm: float, rejected: bool) -> float:
    """The step's scale after an accepted step (``error_norm < 1``) or a rejected one."""
    if error_norm < 1.0:
        factor = MAX_FACTOR if error_norm == 0.0 else min(MAX_FACTOR, SAFETY * error_norm**ERROR_EXPONENT)
        return min(1.0, factor) if rejected else factor
    return max(MIN_FACTOR, SAFETY * error_norm**ERROR_EXPONENT)


rms: Any
combine: Any
error_norm: Any
dense: Any
factor: Any
try:
    import numba as _numba

    _jit = _numba.njit(cache=True, nogil=True)
    rms = _jit(_rms_py)
    combine, error_norm, dense, factor = (_jit(f) for f in (_combine_py, _error_norm_py, _dense_py, _factor_py))
except ImportError:  # pragma: no cover
    rms, combine, error_norm, dense, factor = _rms_py, _combine_py, _error_norm_py, _dense_py, _factor_py


def initial_step(
    fun: Callable[[float, np.ndarray], np.ndarray],
    t0: float,
    y0: np.ndarray,
    f0: np.ndarray,
    t_bound: float,
    max_step: float,
    rtol: float,
    atol: float,
) -> float:
    """scipy's ``select_initial_step`` for RK23 (error estimator order 2), forward in time: |h| of the first
    step from two right-hand sides (``f0`` at t0 and one more)."""
    interval = abs(t_bound - t0)
    if y0.size == 0:
        return math.inf
    if interval == 0.0:
        return 0.0
    scale = atol + np.abs(y0) * rtol
    d0, d1 = rms(y0 / scale), rms(f0 / scale)
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, interval)
    f1 = fun(t0 + h0, y0 + h0 * f0)
    d2 = rms((f1 - f0) / scale) / h0
    h1 = max(1e-6, h0 * 1e-3) if d1 <= 1e-15 and d2 <= 1e-15 else (0.01 / max(d1, d2)) ** (1.0 / 3.0)
    return min(100 * h0, h1, interval, max_step)
