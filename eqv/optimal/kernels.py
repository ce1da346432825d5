"""Complex-safe kernels of :mod:`eqv.optimal`, vectorised over leading axes.

The complex-step derivatives of the solver need every function on its path to accept complex
arrays; :mod:`eqv.attitude` validates real input, so these small private copies (tested equal to
:mod:`eqv.attitude`) are used on the solver's path instead. :func:`_cs_jacobian` is the
complex-step Jacobian itself.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

_CS_H = 1e-30  # complex-step size


def _dot(a: NDArray, b: NDArray) -> NDArray:
    return np.sum(a * b, axis=-1)


def _cross(a: NDArray, b: NDArray) -> NDArray:
    return np.stack(
        (
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ),
        axis=-1,
    )


def _matvec(m: Array, v: NDArray) -> NDArray:
    """``m @ v`` for v of shape (..., 3)."""
    return v @ m.T


def _shadow(sigma: NDArray) -> NDArray:
    return -sigma / _dot(sigma, sigma)[..., None]  # (2.36)


def _B_times(sigma: NDArray, v: NDArray) -> NDArray:
    """``[B(sigma)] v``, ``[B] = (1 - s^2) I + 2 [sigma~] + 2 sigma sigma^T`` (2.41 without the 1/4)."""
    s2 = _dot(sigma, sigma)[..., None]
    return (1.0 - s2) * v + 2.0 * _cross(sigma, v) + 2.0 * sigma * _dot(sigma, v)[..., None]  # (2.41)


def _BT_times(sigma: NDArray, v: NDArray) -> NDArray:
    """``[B(sigma)]^T v``."""
    s2 = _dot(sigma, sigma)[..., None]
    return (1.0 - s2) * v - 2.0 * _cross(sigma, v) + 2.0 * sigma * _dot(sigma, v)[..., None]


def _penalty(sigma: NDArray, kind: str) -> NDArray:
    s2 = _dot(sigma, sigma)
    return 4.0 * s2 / (1.0 + s2) ** 2 if kind == "g" else s2  # (2.92) / (2.94)


def _penalty_gradient(sigma: NDArray, kind: str) -> NDArray:
    """d(2.92)/dsigma = 8 sigma (1 - s^2)/(1 + s^2)^3, d(2.94)/dsigma = 2 sigma."""
    if kind == "g":
        s2 = _dot(sigma, sigma)[..., None]
        return 8.0 * sigma * (1.0 - s2) / (1.0 + s2) ** 3
    return 2.0 * sigma


def _quat_from_mrp(sigma: NDArray) -> NDArray:
    """Euler parameters (2.28), complex-safe copy of :func:`eqv.attitude.quat_from_mrp`."""
    s2 = _dot(sigma, sigma)[..., None]
    return np.concatenate(((1.0 - s2) / (1.0 + s2), 2.0 * sigma / (1.0 + s2)), axis=-1)


def _cs_jacobian(fun: Callable[[NDArray], NDArray], z: Array) -> Array:
    """Jacobian of ``fun`` at the 1-D point ``z`` by complex-step differentiation."""
    zc = z[None, :] + 1j * _CS_H * np.eye(z.size)
    out = np.asarray(fun(zc))
    return (out.imag / _CS_H)[None, :] if out.ndim == 1 else (out.imag / _CS_H).T
