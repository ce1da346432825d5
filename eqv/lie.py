"""Exponential-map helpers on SO(3) as MuJoCo 4's RK4 uses them, vectorised over leading axes.

MuJoCo 4 integrates ball and free joints with a Runge-Kutta-Munthe-Kaas (RKMK) correction: a stage
orientation is written q = q0 exp(r) with the rotation vector r = h * (weighted stage velocities),
and the rate of r is not the body angular velocity omega but ``dexp^-1_{-r}(omega)``
(:func:`deriv_expmap`, MuJoCo's ``mju_derivExpmap``). Positions move with MuJoCo's
``mju_quatIntegrate`` (:func:`quat_integrate`). Both are re-implemented here in numpy (MuJoCo's
C functions have no batched Python binding; ``mju_derivExpmap`` has none at all) so that
:mod:`eqv.sim` can run MuJoCo's RK4 by hand on many simulations at once.

Quaternions are scalar first, (..., 4); vectors (..., 3).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: MuJoCo's mjMINVAL: below it a norm counts as zero.
MINVAL = 1e-15

#: Minimax polynomial (in x^2) of the Bortz coefficient (1 - (x/2) cot(x/2)) / x^2 for x^2 < 1.75^2,
#: MuJoCo's double-precision coefficients (lowest order first).
_BORTZ = (
    0.083333333333333384,
    0.0013888888888859755,
    3.3068783094433201e-05,
    8.2671949071520734e-07,
    2.0876900642039142e-08,
    5.2828494303844588e-10,
    1.3455485951057888e-11,
    3.1615515500778219e-13,
    1.230313397310169e-14,
)
_BORTZ_SERIES_BELOW = 1.75**2


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def bortz_coefficient(xx: np.ndarray) -> np.ndarray:
    """c(x^2) = (1 - (x/2) cot(x/2)) / x^2 of the inverse exponential-map derivative (x = |r|).

    A polynomial in x^2 below x = 1.75 (no cancellation near 0), the closed form above.
    """
    xx = np.asarray(xx, dtype=float)
    res = np.full(xx.shape, _BORTZ[-1])
    for k in reversed(_BORTZ[:-1]):
        res = k + xx * res
    big = xx >= _BORTZ_SERIES_BELOW
    if np.any(big):
        x = np.sqrt(xx)
        with np.errstate(divide="ignore", invalid="ignore"):
            res = np.where(big, (1.0 - 0.5 * x / np.tan(0.5 * x)) / xx, res)
    return res


def deriv_expmap(rot: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """Rotation-vector rate dexp^-1_{-r}(omega) = omega + 1/2 r x omega + c(|r|^2) r x (r x omega).

    For q(t) = q0 exp(r(t)) with body angular velocity omega, ``r-dot = deriv_expmap(r, omega)``.
    The rotation vector is first reduced to an angle in (-pi, pi] (same rotation), as MuJoCo does.

    Parameters
    ----------
    rot : ndarray (..., 3)
        Rotation vector r.
    vel : ndarray (..., 3)
        Body angular velocity omega.

    Returns
    -------
    ndarray (..., 3)
    """
    r = np.array(rot, dtype=float)
    w = np.asarray(vel, dtype=float)
    xx = np.einsum("...i,...i->...", r, r)
    wrap = xx > np.pi**2
    if np.any(wrap):
        x = np.sqrt(xx)
        k = np.where(wrap, (x - 2 * np.pi * np.floor(x / (2 * np.pi) + 0.5)) / np.where(wrap, x, 1.0), 1.0)
        r = r * k[..., None]
        xx = np.einsum("...i,...i->...", r, r)
    c = bortz_coefficient(xx)
    rw = _cross(r, w)
    return w + 0.5 * rw + c[..., None] * _cross(r, rw)


def quat_integrate(quat: np.ndarray, vel: np.ndarray, scale: float | np.ndarray) -> np.ndarray:
    """MuJoCo's ``mju_quatIntegrate``: q exp(vel * scale / 2) with a body-frame rotation, q normalised first.

    Parameters
    ----------
    quat : ndarray (..., 4)
        Scalar-first quaternions.
    vel : ndarray (..., 3)
        Body angular velocities.
    scale : float or ndarray (...)
        Time step(s).

    Returns
    -------
    ndarray (..., 4)
    """
    q = np.asarray(quat, dtype=float)
    w = np.asarray(vel, dtype=float)
    norm_w = np.sqrt(w[..., 0] * w[..., 0] + w[..., 1] * w[..., 1] + w[..., 2] * w[..., 2])
    small = norm_w < MINVAL
    axis = w * (1.0 / np.where(small, 1.0, norm_w))[..., None]
    if np.any(small):
        axis = np.where(small[..., None], np.array([1.0, 0.0, 0.0]), axis)
    angle = np.asarray(scale) * norm_w
    half = angle * 0.5
    s = np.sin(half)
    qr0 = np.where(angle == 0, 1.0, np.cos(half))
    qr = axis * np.where(angle == 0, 0.0, s)[..., None]
    nq = np.sqrt(q[..., 0] * q[..., 0] + q[..., 1] * q[..., 1] + q[..., 2] * q[..., 2] + q[..., 3] * q[..., 3])
    fix = np.abs(nq - 1.0) > MINVAL
    if np.any(fix):
        q = np.where(fix[..., None], q * (1.0 / np.where(nq < MINVAL, 1.0, nq))[..., None], q)
    a0, a1, a2, a3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    b1, b2, b3 = qr[..., 0], qr[..., 1], qr[..., 2]
    return np.stack(
        [
            (a0 * qr0 - a1 * b1) + (-a2 * b2 - a3 * b3),
            (a0 * b1 + a1 * qr0) + (a2 * b3 - a3 * b2),
            (a0 * b2 - a1 * b3) + (a2 * qr0 + a3 * b1),
            (a0 * b3 + a1 * b2) + (-a2 * b1 + a3 * qr0),
        ],
        axis=-1,
    )


def quat_exp(rot: np.ndarray) -> np.ndarray:
    """exp(r): the unit quaternion of a rotation vector r (..., 3), scalar first."""
    r = np.asarray(rot, dtype=float)
    x = np.linalg.norm(r, axis=-1)
    half = 0.5 * x
    k = np.where(x > 0, np.sin(half) / np.where(x > 0, x, 1.0), 0.5)
    return np.concatenate([np.cos(half)[..., None], r * k[..., None]], axis=-1)


def quat_log(quat: np.ndarray) -> np.ndarray:
    """The rotation vector r (|r| <= pi) of a unit quaternion (..., 4): exp(r) = +-q."""
    q = np.asarray(quat, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    k = np.where(s > 0, angle / np.where(s > 0, s, 1.0), 2.0)
    return q[..., 1:] * k[..., None]


# ----------------------------------------------------------------------------- RK4 row kernels
# The stage arithmetic of MuJoCo 4's mj_RungeKutta on (k, nq) / (k, nv) rows, compiled with numba when
# available (one call per stage instead of a dozen numpy calls on tiny arrays). ``lin`` (2, m) holds
# the qpos / dof addresses of hinge, slide and free-joint translation coordinates; ``quat`` (2, p) the
# qpos address of each ball/free quaternion and the dof address of its angular rates.


def _correct_into(out: np.ndarray, r: int, va: int, v: np.ndarray, dv: np.ndarray, h: float) -> None:
    """``rkCorrectVel`` of row r: out[r, va:va+3] = deriv_expmap(h dv[r, va:va+3], v[r, va:va+3])."""
    r0, r1, r2 = h * dv[r, va], h * dv[r, va + 1], h * dv[r, va + 2]
    xx = r0 * r0 + r1 * r1 + r2 * r2
    if xx > np.pi * np.pi:
        x = np.sqrt(xx)
        k = (x - 2 * np.pi * np.floor(x / (2 * np.pi) + 0.5)) / x
        r0, r1, r2 = r0 * k, r1 * k, r2 * k
        xx = r0 * r0 + r1 * r1 + r2 * r2
    if xx < _BORTZ_SERIES_BELOW:
        c = 1.230313397310169e-14
        c = 3.1615515500778219e-13 + xx * c
        c = 1.3455485951057888e-11 + xx * c
        c = 5.2828494303844588e-10 + xx * c
        c = 2.0876900642039142e-08 + xx * c
        c = 8.2671949071520734e-07 + xx * c
        c = 3.3068783094433201e-05 + xx * c
        c = 0.0013888888888859755 + xx * c
        c = 0.083333333333333384 + xx * c
    else:
        x = np.sqrt(xx)
        c = (1.0 - 0.5 * x / np.tan(0.5 * x)) / xx
    w0, w1, w2 = v[r, va], v[r, va + 1], v[r, va + 2]
    c0, c1, c2 = r1 * w2 - r2 * w1, r2 * w0 - r0 * w2, r0 * w1 - r1 * w0  # r x w
    d0, d1, d2 = r1 * c2 - r2 * c1, r2 * c0 - r0 * c2, r0 * c1 - r1 * c0  # r x (r x w)
    out[r, va] = w0 + 0.5 * c0 + c * d0
    out[r, va + 1] = w1 + 0.5 * c1 + c * d1
    out[r, va + 2] = w2 + 0.5 * c2 + c * d2


_numba: Any
try:  # compiled row kernels (numba is a declared optional dependency, installed in the project venv)
    import numba as _numba

    _correct_into = _numba.njit(cache=True, inline="always")(_correct_into)
except ImportError:  # pragma: no cover - pure-Python fallback
    _numba = None


def _rk_correct(v: np.ndarray, dv: np.ndarray, h: float, quat_dofs: np.ndarray) -> np.ndarray:
    """``rkCorrectVel`` of one state (nv,): a copy of v with its ball/free angular rates corrected."""
    out = v.copy().reshape(1, -1)
    vv, dd = v.reshape(1, -1), dv.reshape(1, -1)
    for j in range(quat_dofs.shape[0]):
        _correct_into(out, 0, quat_dofs[j], vv, dd, h)
    return out.reshape(-1)


rk_correct: Any = _rk_correct if _numba is None else _numba.njit(cache=True, nogil=True)(_rk_correct)
