"""Stereographic attitude coordinates (Schaub 1998, Chapter II).

Conventions (see ``docs/reference.md``)
----------------------------------
* Euler parameters (quaternions) are scalar first, ``beta = (cos Phi/2, e sin Phi/2)``.
* ``C = [BN]`` maps inertial components into body components,
  ``C = (b0^2 - bv.bv) I + 2 bv bv^T - 2 b0 [bv~]``; for small angles ``C ~ I - Phi [e~]``.
* ``[v~]`` is the cross-product matrix, ``[v~] w = v x w``.
* ``omega`` is the body angular velocity ``omega_B/N`` in body components.
* MRP ``sigma = bv / (1 + b0)``, shadow ``sigma^S = -sigma / |sigma|^2``.
* scipy's ``Rotation`` is scalar last (x, y, z, w) and ``as_matrix()`` returns the active
  rotation ``[NB] = C^T``; with ``Rotation.from_matrix(C.T)`` scipy's quaternion and MRP are
  exactly the (reordered) ``beta`` and ``sigma`` of this module.

Every function is vectorised over leading axes: vectors ``(..., 3)``, quaternions ``(..., 4)``,
matrices ``(..., 3, 3)`` (``(..., n, n)`` for the extended Cayley transform).

Input checking
--------------
* Every bad argument raises :class:`~eqv.errors.InputError` (a ``ValueError``) naming the argument
  and what was expected. Non-numeric or complex input (never reduced to its real part) raises
  :class:`~eqv.validate.InputTypeError`, an ``InputError`` that is also a ``TypeError``; integer
  arrays are cast to float. A wrong trailing shape or a non-finite entry raises ``InputError``.
* Finite input of any size gives the finite, correct value, or ``InputError`` when that value does
  not exist in float64: huge MRPs and stereographic parameters are evaluated from the scaled vector
  (the shadow set (2.36) for MRPs beyond the unit sphere, which is the same attitude), so the DCM,
  quaternion and penalties of ``sigma = (1e200, 0, 0)`` are exact; quantities that grow without bound
  (``B(sigma) ~ sigma^2``, ``G = sigma^T sigma``, rates of huge inputs) raise ``InputError`` when they
  overflow, never ``inf``/``nan``.
* Quaternion inputs must have unit norm to within ``1e-6``; they are renormalised.
  DCM inputs must be proper orthogonal to within ``1e-6`` (``|C^T C - I|_max`` and ``det > 0``).

Singularities
-------------
A coordinate map that is evaluated exactly on its singular set (a zero denominator, e.g.
``beta_0 = a`` of (2.6), ``e_i sin(Phi/2) = a`` of (2.14), ``sigma = 0`` for the shadow map)
raises :class:`SingularityError` (a ``ValueError``) for the whole batch; it never returns
``inf``/``nan``.  Points merely *near* a singularity return large, finite values.

Projection-point convention of the stereographic parameters
------------------------------------------------------------
Following (2.4)-(2.6), ``a`` is the ``beta_0`` coordinate of the projection point and the
mapping hyperplane is ``beta_0 = a + 1``: ``xi = bv / (beta_0 - a)``.  Hence ``a = 0`` gives the
classical Rodrigues parameters (2.15), ``a = -1`` the MRPs (2.27) and ``a = +1`` the shadow
MRPs (2.36).  For ``-1 < a < 1`` every ``xi`` has two pre-images on the unit sphere (the two
intersections of the projection line); the inverse (2.7) as printed returns the one with
``beta_0 >= a`` (``lower=False``), ``lower=True`` returns the other one (``beta_0 <= a``).
For ``a = +1`` only ``lower=True`` is meaningful (the upper root is the projection point).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt
import scipy.linalg
from scipy.spatial.transform import Rotation

from controllers.mrp import cross3
from eqv.errors import InputError, SingularityError
from eqv.validate import InputTypeError

__all__ = [
    "SingularityError",
    "skew",
    "quat_conjugate",
    "quat_multiply",
    "quat_rate",
    "dcm_from_quat",
    "quat_from_dcm",
    "principal_angle",
    "attitude_error_angle",
    "mrp_from_quat",
    "quat_from_mrp",
    "mrp_shadow",
    "mrp_switch",
    "dcm_from_mrp",
    "mrp_from_dcm",
    "mrp_B",
    "mrp_rate",
    "omega_from_mrp_rate",
    "mrp_shadow_rate",
    "crp_from_quat",
    "quat_from_crp",
    "dcm_from_crp",
    "crp_from_dcm",
    "sp_from_quat",
    "quat_from_sp",
    "sp_shadow",
    "asp_from_quat",
    "quat_from_asp",
    "asp_shadow",
    "asp_rate",
    "eta_B",
    "eta_rate",
    "dcm_from_eta",
    "mrp_matrix_from_dcm",
    "dcm_from_mrp_matrix",
    "penalty_g",
    "penalty_G",
]

#: Tolerance on ``| |q| - 1 |`` accepted for quaternion inputs (they are then renormalised).
QUAT_NORM_TOL = 1e-6
#: Tolerance on ``max|C^T C - I|`` accepted for DCM / proper orthogonal inputs.
ORTHO_TOL = 1e-6
#: Relative tolerance on ``max|S + S^T|`` accepted for skew-symmetric inputs.
SKEW_TOL = 1e-9

PenaltyKind = Literal["dcm", "quat", "crp", "mrp", "mrp_shadow", "angle"]


# ----------------------------------------------------------------------------------------
# input checking
# ----------------------------------------------------------------------------------------
def _as_real(x: npt.ArrayLike, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x)
    except Exception as exc:  # pragma: no cover - exotic objects
        raise InputTypeError(f"{name} must be a real numeric array") from exc
    if arr.dtype.kind not in "biuf":
        raise InputTypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def _check_finite(arr: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains non-finite values (nan or inf)")


def _check_vec(x: npt.ArrayLike, name: str, n: int) -> np.ndarray:
    arr = _as_real(x, name)
    if arr.ndim < 1 or arr.shape[-1] != n:
        raise InputError(f"{name} must have shape (..., {n}), got {arr.shape}")
    _check_finite(arr, name)
    return arr


def _check_quat(q: npt.ArrayLike, name: str = "q") -> np.ndarray:
    arr = _check_vec(q, name, 4)
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(np.abs(norm - 1.0) > QUAT_NORM_TOL):
        raise InputError(f"{name} must be a unit quaternion of shape (..., 4) (| |q| - 1 | <= {QUAT_NORM_TOL})")
    return arr / norm


def _check_square(x: npt.ArrayLike, name: str, n: int | None = None) -> np.ndarray:
    arr = _as_real(x, name)
    want = f"(..., {n}, {n})" if n is not None else "(..., n, n)"
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2] or (n is not None and arr.shape[-1] != n):
        raise InputError(f"{name} must have shape {want}, got {arr.shape}")
    if arr.shape[-1] == 0:
        raise InputError(f"{name} must have shape {want} with n >= 1, got {arr.shape}")
    _check_finite(arr, name)
    return arr


def _check_proper_orthogonal(x: npt.ArrayLike, name: str, n: int | None = None) -> np.ndarray:
    arr = _check_square(x, name, n)
    m = arr.shape[-1]
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: inf or nan, refused below
        err = np.swapaxes(arr, -1, -2) @ arr - np.eye(m)
        # "not <=": a nan (inf - inf of huge entries) must not pass
        if arr.size and not np.max(np.abs(err)) <= ORTHO_TOL:
            raise InputError(f"{name} must be orthogonal (max|C^T C - I| <= {ORTHO_TOL})")
        if arr.size and not np.all(np.linalg.det(arr) > 0.0):
            raise InputError(f"{name} must be proper orthogonal (det = +1)")
    return arr


def _check_a(a: float, name: str = "a") -> float:
    if isinstance(a, (bool, np.bool_)) or np.ndim(a) != 0:
        raise InputTypeError(f"{name} must be a real scalar, got {a!r}")
    arr = _as_real(a, name)
    val = float(arr)
    if not np.isfinite(val):
        raise InputError(f"{name} must be finite")
    if not -1.0 <= val <= 1.0:
        raise InputError(f"{name} (projection point) must lie in [-1, 1], got {val}")
    return val


def _check_axis(axis: int) -> int:
    if isinstance(axis, (bool, np.bool_)) or not isinstance(axis, (int, np.integer)):
        raise InputTypeError(f"axis must be an int in 0..3, got {axis!r}")
    if not 0 <= int(axis) <= 3:
        raise InputError(f"axis must be in 0..3, got {axis}")
    return int(axis)


def _divide(num: np.ndarray, den: np.ndarray, condition: str) -> np.ndarray:
    """``num / den``; raise :class:`SingularityError` if the result is not finite."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out = num / den
    if not np.all(np.isfinite(out)):
        raise SingularityError(f"singular attitude coordinates: {condition}")
    return out


def _finite_result(out: np.ndarray, what: str) -> np.ndarray:
    """``out``, or :class:`InputError` if finite input made it overflow (the value does not exist in float64)."""
    if not np.all(np.isfinite(out)):
        raise InputError(f"{what} overflows float64 for this input (no finite value exists)")
    return out


def _scale(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(u, t)`` with ``v = u / t``, ``t = 1 / max(1, max|v_i|)`` (shape (..., 1)): ``u`` has entries in
    [-1, 1], so ``u.u`` and ``t^2`` cannot overflow. For ``max|v_i| <= 1``, ``t = 1`` and ``u = v``
    exactly."""
    k = np.maximum(1.0, np.max(np.abs(v), axis=-1, keepdims=True)) if v.size else np.ones(v.shape[:-1] + (1,))
    return v / k, 1.0 / k


def _mrp_shadow_scaled(s: np.ndarray) -> np.ndarray:
    """``-sigma / sigma^2`` (2.36) from the vector scaled by its largest entry (no overflow or loss of
    precision in ``sigma^2`` for huge or tiny sigma); ``inf``/``nan`` where ``sigma = 0`` or the shadow
    set overflows."""
    m = np.max(np.abs(s), axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u = s / m
        return -u / (m * _dot(u, u)[..., None])


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", u, v)


def _matvec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", m, v)


def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _outer(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., :, None] * v[..., None, :]


# ----------------------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------------------
def skew(v: npt.ArrayLike) -> np.ndarray:
    """Cross-product (tilde) matrix ``[v~]`` with ``[v~] w = v x w``.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    return _skew(_check_vec(v, "v", 3))


def quat_conjugate(q: npt.ArrayLike) -> np.ndarray:
    """Conjugate (inverse for unit quaternions) ``(b0, -bv)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    q = _check_vec(q, "q", 4)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_multiply(q1: npt.ArrayLike, q2: npt.ArrayLike) -> np.ndarray:
    """Compose Euler parameters in DCM order: ``C(q1 (x) q2) = C(q1) @ C(q2)``.

    This is Schaub's successive-rotation rule ``beta(FN) = [G(beta(FB))] beta(BN)`` and equals
    the Hamilton product ``q2 * q1``.  It is bilinear and does not require unit norm (so pure
    quaternions ``(0, omega)`` may be used).

    Parameters
    ----------
    q1, q2 : array_like, shape (..., 4)
        Scalar-first quaternions; leading axes broadcast.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    a = _check_vec(q1, "q1", 4)
    b = _check_vec(q2, "q2", 4)
    a0, av = a[..., :1], a[..., 1:]
    b0, bv = b[..., :1], b[..., 1:]
    # Hamilton product b * a: scalar b0 a0 - bv.av, vector b0 av + a0 bv + bv x av
    with np.errstate(over="ignore", invalid="ignore"):
        s = b0 * a0 - _dot(bv, av)[..., None]
        v = b0 * av + a0 * bv + cross3(bv, av)
    return _finite_result(np.concatenate([s, v], axis=-1), "the product q1 (x) q2")


def quat_rate(q: npt.ArrayLike, omega: npt.ArrayLike) -> np.ndarray:
    """Euler parameter kinematics ``beta_dot = 1/2 [B(beta)] (0, omega)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Unit quaternion.
    omega : array_like, shape (..., 3)
        Body angular velocity [rad/s].

    Returns
    -------
    ndarray, shape (..., 4)
    """
    q = _check_quat(q, "q")
    w = _check_vec(omega, "omega", 3)
    b0, bv = q[..., :1], q[..., 1:]
    # (2.11): beta_dot = 1/2 [[-bv^T], [b0 I + [bv~]]] omega
    with np.errstate(over="ignore", invalid="ignore"):
        s = -0.5 * _dot(bv, w)[..., None]
        v = 0.5 * (b0 * w + cross3(bv, w))
    return _finite_result(np.concatenate([s, v], axis=-1), "beta_dot for this omega")


def dcm_from_quat(q: npt.ArrayLike) -> np.ndarray:
    """Direction cosine matrix ``[BN]`` from Euler parameters.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Unit quaternion, scalar first.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    q = _check_quat(q, "q")
    b0, bv = q[..., 0], q[..., 1:]
    eye = np.eye(3)
    # C = (b0^2 - bv.bv) I + 2 bv bv^T - 2 b0 [bv~]
    return (b0**2 - _dot(bv, bv))[..., None, None] * eye + 2.0 * _outer(bv, bv) - 2.0 * b0[..., None, None] * _skew(bv)


def quat_from_dcm(C: npt.ArrayLike) -> np.ndarray:
    """Euler parameters (``beta_0 >= 0``) from a DCM ``[BN]``.

    Uses ``scipy.spatial.transform.Rotation.from_matrix(C^T)`` (scipy's matrix is ``[NB]``).

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)
        Proper orthogonal matrix.

    Returns
    -------
    ndarray, shape (..., 4)
        Scalar-first unit quaternion with non-negative scalar part.
    """
    C = _check_proper_orthogonal(C, "C", 3)
    lead = C.shape[:-2]
    flat = C.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(lead + (4,))
    xyzw = Rotation.from_matrix(np.swapaxes(flat, -1, -2)).as_quat()
    q = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1)
    q = np.where(q[:, :1] < 0.0, -q, q)
    return q.reshape(lead + (4,))


def principal_angle(q: npt.ArrayLike) -> np.ndarray:
    """Principal rotation angle ``Phi`` in ``[0, pi]`` of the attitude ``q``.

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (...)
        ``2 atan2(|bv|, |b0|)`` [rad] (well conditioned for all angles).
    """
    q = _check_quat(q, "q")
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def attitude_error_angle(q1: npt.ArrayLike, q2: npt.ArrayLike) -> np.ndarray:
    """Principal angle in ``[0, pi]`` of the rotation between attitudes ``q1`` and ``q2``.

    Parameters
    ----------
    q1, q2 : array_like, shape (..., 4)
        Unit quaternions; leading axes broadcast.

    Returns
    -------
    ndarray, shape (...)
        Principal angle of ``C(q1) C(q2)^T`` [rad].
    """
    a = _check_quat(q1, "q1")
    b = _check_quat(q2, "q2")
    return principal_angle(quat_multiply(a, quat_conjugate(b)))


# ----------------------------------------------------------------------------------------
# modified Rodrigues parameters
# ----------------------------------------------------------------------------------------
def mrp_from_quat(q: npt.ArrayLike, *, short: bool = True) -> np.ndarray:
    """MRPs ``sigma = bv / (1 + b0)`` from Euler parameters.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Unit quaternion.
    short : bool, default True
        If True the sign of ``q`` is chosen with ``b0 >= 0`` so the short set ``|sigma| <= 1``
        (``Phi <= 180 deg``, (2.37)) is returned.  If False ``q`` is used as given; then
        ``q = (-1, 0, 0, 0)`` (``Phi = 360 deg``) raises :class:`SingularityError`.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    q = _check_quat(q, "q")
    if short:
        q = np.where(q[..., :1] < 0.0, -q, q)
    # (2.27): sigma_i = beta_i / (1 + beta_0)
    return _divide(q[..., 1:], 1.0 + q[..., :1], "beta_0 = -1 (Phi = 360 deg), (2.27)")


def quat_from_mrp(sigma: npt.ArrayLike) -> np.ndarray:
    """Euler parameters from MRPs (2.28); ``b0 < 0`` for the long set ``|sigma| > 1``.

    Parameters
    ----------
    sigma : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    s = _check_vec(sigma, "sigma", 3)
    with np.errstate(over="ignore"):
        s2 = _dot(s, s)[..., None]
    huge = s2 > 1e300  # s^2 overflows (inf) for |sigma| >= ~1.3e154
    if np.any(huge):
        # the same attitude from the shadow set sigma^S = -sigma/s^2 (2.36), scaled so nothing overflows:
        # sigma = m u, sigma^S = -u / (m |u|^2); beta(sigma) = -beta(sigma^S)
        m = np.max(np.abs(s), axis=-1, keepdims=True)
        u = s / np.where(huge, m, 1.0)
        with np.errstate(over="ignore"):  # m u.u of |sigma| ~ 1e308: inf, a shadow set of 0 (to 1e-308)
            sS = np.where(huge, -u / (np.where(huge, m, 1.0) * _dot(u, u)[..., None]), 0.0)
        shadow = quat_from_mrp(sS)
        s = np.where(huge, 0.0, s)
        s2 = np.where(huge, 0.0, s2)
        out = np.concatenate([(1.0 - s2) / (1.0 + s2), 2.0 * s / (1.0 + s2)], axis=-1)  # (2.28)
        return np.where(huge, -shadow, out)
    # (2.28): beta_0 = (1 - s^2)/(1 + s^2), beta_i = 2 sigma_i/(1 + s^2)
    return np.concatenate([(1.0 - s2) / (1.0 + s2), 2.0 * s / (1.0 + s2)], axis=-1)


def mrp_shadow(sigma: npt.ArrayLike) -> np.ndarray:
    """Shadow MRPs ``sigma^S = -sigma / sigma^2`` (2.36).

    Parameters
    ----------
    sigma : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If any ``sigma == 0`` (the shadow of the zero rotation is at infinity).
    """
    s = _check_vec(sigma, "sigma", 3)
    # (2.36): sigma^S = -sigma / sigma^2, with sigma scaled by its largest entry (huge and tiny sigma)
    out = _mrp_shadow_scaled(s)
    if not np.all(np.isfinite(out)):
        raise SingularityError("sigma = 0 (or numerically 0) has no finite shadow set, (2.36)")
    return out


def mrp_switch(sigma: npt.ArrayLike) -> np.ndarray:
    """Return the short MRP set: the shadow set where ``|sigma| > 1``, else ``sigma``.

    Parameters
    ----------
    sigma : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
        With ``|sigma| <= 1``.
    """
    s = _check_vec(sigma, "sigma", 3)
    with np.errstate(over="ignore"):
        long = _dot(s, s)[..., None] > 1.0  # (an overflowing sigma^2 is inf: long)
    # (2.36) applied only where sigma^2 > 1 (never divides by zero), scaled (no overflow for huge sigma)
    return np.where(long, _mrp_shadow_scaled(np.where(long, s, 1.0)), s)


def dcm_from_mrp(sigma: npt.ArrayLike) -> np.ndarray:
    """DCM ``[BN]`` from MRPs (2.35), valid for the original and the shadow set.

    Parameters
    ----------
    sigma : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    s = _check_vec(sigma, "sigma", 3)
    with np.errstate(over="ignore"):
        long = _dot(s, s)[..., None] > 1.0
    # (2.35) holds for the original and the shadow set: where |sigma| > 1 it is evaluated at the shadow
    # set sigma^S = -sigma / sigma^2 (2.36), |sigma^S| < 1, so no product overflows for huge sigma
    s = np.where(long, _mrp_shadow_scaled(np.where(long, s, 1.0)), s)
    s2 = _dot(s, s)[..., None, None]
    st = _skew(s)
    # (2.35): C = I + (8 [s~]^2 - 4 (1 - s^2) [s~]) / (1 + s^2)^2
    return np.eye(3) + (8.0 * st @ st - 4.0 * (1.0 - s2) * st) / (1.0 + s2) ** 2


def mrp_from_dcm(C: npt.ArrayLike) -> np.ndarray:
    """Short-set MRPs (``|sigma| <= 1``) from a DCM ``[BN]``.

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    return mrp_from_quat(quat_from_dcm(C), short=True)


def mrp_B(sigma: npt.ArrayLike) -> np.ndarray:
    """The MRP kinematics matrix ``B = (1 - s^2) I + 2 [s~] + 2 s s^T`` of (2.41).

    ``sigma_dot = 1/4 B omega``.  Its inverse is ``B^-1 = B^T / (1 + s^2)^2`` ((2.43)/(2.46)
    with the factor 1/4 taken out of ``B``).

    Parameters
    ----------
    sigma : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    s = _check_vec(sigma, "sigma", 3)
    with np.errstate(over="ignore", invalid="ignore"):
        s2 = _dot(s, s)[..., None, None]
        # (2.41)
        B = (1.0 - s2) * np.eye(3) + 2.0 * _skew(s) + 2.0 * _outer(s, s)
    return _finite_result(B, "B(sigma) ~ sigma^2 (use the short set, mrp_switch)")


def mrp_rate(sigma: npt.ArrayLike, omega: npt.ArrayLike) -> np.ndarray:
    """MRP rates ``sigma_dot = 1/4 B(sigma) omega`` (2.41).

    Parameters
    ----------
    sigma : array_like, shape (..., 3)
    omega : array_like, shape (..., 3)
        Body angular velocity [rad/s]; leading axes broadcast with ``sigma``.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    B = mrp_B(sigma)
    w = _check_vec(omega, "omega", 3)
    # (2.41)
    with np.errstate(over="ignore", invalid="ignore"):
        out = 0.25 * _matvec(B, w)
    return _finite_result(out, "sigma_dot = B(sigma) omega / 4")


def omega_from_mrp_rate(sigma: npt.ArrayLike, sigma_dot: npt.ArrayLike) -> np.ndarray:
    """Body angular velocity from MRP rates (2.47)/(2.48).

    ``omega = 4 / (1 + s^2)^2 B(sigma)^T sigma_dot``.

    Parameters
    ----------
    sigma : array_like, shape (..., 3)
    sigma_dot : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    s = _check_vec(sigma, "sigma", 3)
    sd = _check_vec(sigma_dot, "sigma_dot", 3)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        long = _dot(s, s)[..., None] > 1.0
        if np.any(long):
            # (2.48) holds for the shadow set too: where |sigma| > 1 use sigma^S = -sigma/s^2 (2.36) and its
            # rate d/dt(-sigma/s^2) = (-sigma_dot + 2 u (u . sigma_dot) / u.u) / (m^2 u.u), sigma = m u (scaled)
            m = np.where(long, np.max(np.abs(s), axis=-1, keepdims=True), 1.0)
            u = s / m
            uu = _dot(u, u)[..., None]
            sd_shadow = (-sd + 2.0 * u * _dot(u, sd)[..., None] / uu) / m / (m * uu)
            s = np.where(long, -u / (m * uu), s)
            sd = np.where(long, sd_shadow, sd)
        B = mrp_B(s)
        s2 = _dot(s, s)[..., None]
        # (2.48): omega = 4/(1+s^2)^2 [(1-s^2) I - 2[s~] + 2 s s^T] sigma_dot
        out = 4.0 / (1.0 + s2) ** 2 * _matvec(np.swapaxes(B, -1, -2), sd)
    return _finite_result(out, "omega from sigma_dot")


def mrp_shadow_rate(sigma: npt.ArrayLike, omega: npt.ArrayLike) -> np.ndarray:
    """Rate of the shadow set from the original set (2.42).

    ``sigma^S_dot = -sigma_dot / s^2 + (1 + s^2) / (2 s^4) sigma sigma^T omega``.

    Parameters
    ----------
    sigma : array_like, shape (..., 3)
        The original set (not the shadow one).
    omega : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If any ``sigma == 0``.
    """
    s = _check_vec(sigma, "sigma", 3)
    w = _check_vec(omega, "omega", 3)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        long = _dot(s, s)[..., None] > 1.0
        # |sigma| > 1: the shadow set obeys the same kinematics (2.41), sigma^S_dot = B(sigma^S) omega / 4,
        # with |sigma^S| < 1 (no overflow for huge sigma)
        sS = _mrp_shadow_scaled(np.where(long, s, 1.0))
        sS2 = _dot(sS, sS)[..., None, None]
        BS = (1.0 - sS2) * np.eye(3) + 2.0 * _skew(sS) + 2.0 * _outer(sS, sS)
        out_long = 0.25 * _matvec(BS, w)
        # |sigma| <= 1: (2.42) with sigma = m u scaled by its largest entry (no underflow of s^4 for tiny
        # sigma): sigma^S_dot = (-sigma_dot + (1 + s^2) u (u . omega) / (2 u.u)) / (m^2 u.u)
        short = np.where(long, 0.0, s)
        sd = 0.25 * _matvec(mrp_B(short), w)
        m = np.max(np.abs(short), axis=-1, keepdims=True)
        u = short / m
        uu = _dot(u, u)[..., None]
        s2 = _dot(short, short)[..., None]
        out_short = (-sd + 0.5 * (1.0 + s2) * u * _dot(u, w)[..., None] / uu) / m / (m * uu)
    if not np.all(np.isfinite(np.where(long, 0.0, out_short))) and not np.all(np.isfinite(_mrp_shadow_scaled(s))):
        raise SingularityError("sigma = 0 has no finite shadow set, (2.42)")
    return _finite_result(np.where(long, out_long, out_short), "the shadow MRP rate")


# ----------------------------------------------------------------------------------------
# classical Rodrigues parameters
# ----------------------------------------------------------------------------------------
def crp_from_quat(q: npt.ArrayLike) -> np.ndarray:
    """Classical Rodrigues parameters ``q_crp = bv / b0`` (2.15).

    Parameters
    ----------
    q : array_like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If any ``beta_0 == 0`` (``Phi = 180 deg``).
    """
    b = _check_quat(q, "q")
    # (2.15)
    return _divide(b[..., 1:], b[..., :1], "beta_0 = 0 (Phi = 180 deg), (2.15)")


def quat_from_crp(crp: npt.ArrayLike) -> np.ndarray:
    """Euler parameters (``b0 > 0``) from CRPs: ``(1, q) / sqrt(1 + q.q)`` ((2.7), a = 0).

    Parameters
    ----------
    crp : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    g = _check_vec(crp, "crp", 3)
    u, t = _scale(g)  # g = u / t: no overflow of q.q for huge CRPs
    r = 1.0 / np.sqrt(t * t + _dot(u, u)[..., None])
    # (2.7) with a = 0: b0 = 1/sqrt(1 + q.q), bv = q b0 (numerator and denominator divided by max(1, |q|_inf))
    return np.concatenate([t * r, u * r], axis=-1)


def dcm_from_crp(crp: npt.ArrayLike) -> np.ndarray:
    """DCM ``[BN]`` from CRPs (2.22), equal to the Cayley transform (2.23).

    Parameters
    ----------
    crp : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    g = _check_vec(crp, "crp", 3)
    u, t = _scale(g)  # g = u / t: numerator and denominator divided by max(1, |q|_inf)^2 (huge CRPs)
    t2 = (t * t)[..., None]
    u2 = _dot(u, u)[..., None, None]
    # (2.22): C = ((1 - q^2) I + 2 q q^T - 2 [q~]) / (1 + q^2)
    return ((t2 - u2) * np.eye(3) + 2.0 * _outer(u, u) - 2.0 * t[..., None] * _skew(u)) / (t2 + u2)


def crp_from_dcm(C: npt.ArrayLike) -> np.ndarray:
    """CRPs from a DCM by the inverse Cayley transform (2.24).

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If ``I + C`` is singular (``Phi = 180 deg``).
    """
    C = _check_proper_orthogonal(C, "C", 3)
    eye = np.eye(3)
    # (2.24): [q~] = (I + C)^-1 (I - C)   (the factors commute)
    try:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            qt = np.linalg.solve(eye + C, np.broadcast_to(eye, C.shape) - C)
    except np.linalg.LinAlgError as exc:
        raise SingularityError("I + C is singular (Phi = 180 deg), (2.24)") from exc
    if not np.all(np.isfinite(qt)):
        raise SingularityError("I + C is singular (Phi = 180 deg), (2.24)")
    qt = 0.5 * (qt - np.swapaxes(qt, -1, -2))
    return np.stack([qt[..., 2, 1], qt[..., 0, 2], qt[..., 1, 0]], axis=-1)


# ----------------------------------------------------------------------------------------
# general (symmetric and asymmetric) stereographic parameters
# ----------------------------------------------------------------------------------------
def _sp_forward(q: np.ndarray, axis: int, a: float, eq: str) -> np.ndarray:
    rest = [j for j in range(4) if j != axis]
    return _divide(q[..., rest], q[..., axis : axis + 1] - a, eq)


def _sp_inverse(xi: np.ndarray, axis: int, a: float, lower: bool) -> np.ndarray:
    # xi = u / t scaled by max(1, |xi|_inf), numerators and denominators divided by its square (huge xi)
    xi, t = _scale(xi)
    x2 = _dot(xi, xi)[..., None]
    t2 = t * t
    r = np.hypot(t, np.sqrt(x2 * (1.0 - a * a)))  # sqrt(t^2 + x2 (1 - a^2)), exact for a subnormal t^2
    sgn = -1.0 if lower else 1.0
    # (2.7): beta_k = (a xi^2 +- r)/(1 + xi^2), beta_rest = xi (-a +- r)/(1 + xi^2)
    bk = (a * x2 + sgn * r * t) / (t2 + x2)
    rest = xi * (sgn * r - a * t) / (t2 + x2)
    return np.concatenate([rest[..., :axis], bk, rest[..., axis:]], axis=-1)


def _sp_shadow(xi: np.ndarray, a: float, lower: bool, eq: str) -> np.ndarray:
    sgn = -1.0 if lower else 1.0
    if abs(a) == 1.0 and sgn * a < 0:  # MRPs (a = -1) or shadow MRPs (a = +1, lower): (2.9) is -xi / xi^2
        out = _mrp_shadow_scaled(xi)  # (2.36), scaled: no underflow of xi^2 for tiny xi
        if not np.all(np.isfinite(out)):
            raise SingularityError(f"singular attitude coordinates: {eq}")
        return out
    xi, t = _scale(xi)  # as in _sp_inverse
    x2 = _dot(xi, xi)[..., None]
    r = np.hypot(t, np.sqrt(x2 * (1.0 - a * a)))
    # (2.9): xi^S = xi (-a + r) / (a + 2 a xi^2 + r)   [upper root; r -> -r for the lower root]
    # r and |a| nearly cancel for small xi in sgn r - a (sgn a > 0) or in a + sgn r (sgn a < 0); there
    # sgn (r - |a|) = sgn (1 - a^2)(1 + xi^2) / (r + |a|) (r^2 = 1 + xi^2 (1 - a^2)), exact for a = +-1
    stable = sgn * (1.0 - a * a) * (t * t + x2) / (r + abs(a) * t)
    num = xi * (stable if sgn * a > 0 else sgn * r - a * t)
    den = (t * stable if sgn * a < 0 else a * t * t + sgn * r * t) + 2.0 * a * x2
    return _divide(num, den, eq)


def sp_from_quat(q: npt.ArrayLike, a: float) -> np.ndarray:
    """Symmetric stereographic parameters ``xi = bv / (b0 - a)`` (2.5).

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Unit quaternion (its sign matters unless ``a = 0``).
    a : float in [-1, 1]
        ``beta_0`` coordinate of the projection point, ``a = cos(Phi_s / 2)`` (2.4).
        ``a = 0``: CRP, ``a = -1``: MRP, ``a = +1``: shadow MRP.

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If any ``beta_0 == a`` (2.6).
    """
    b = _check_quat(q, "q")
    a = _check_a(a)
    # (2.5)
    return _sp_forward(b, 0, a, "beta_0 = a, (2.6)")


def quat_from_sp(xi: npt.ArrayLike, a: float, *, lower: bool = False) -> np.ndarray:
    """Euler parameters from symmetric stereographic parameters (2.7).

    Parameters
    ----------
    xi : array_like, shape (..., 3)
    a : float in [-1, 1]
        Projection point (see :func:`sp_from_quat`).
    lower : bool, default False
        False: the root of (2.7) as printed, the pre-image with ``beta_0 >= a``.
        True: the other intersection of the projection line with the sphere
        (``beta_0 <= a``); needed for ``a = +1`` and for quaternions with ``beta_0 < a``.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    x = _check_vec(xi, "xi", 3)
    a = _check_a(a)
    return _sp_inverse(x, 0, a, bool(lower))


def sp_shadow(xi: npt.ArrayLike, a: float, *, lower: bool = False) -> np.ndarray:
    """Shadow set of symmetric stereographic parameters (2.9).

    ``xi^S`` is the projection (2.8) of ``-beta``, where ``beta = quat_from_sp(xi, a,
    lower=lower)``; it describes the same attitude.

    Parameters
    ----------
    xi : array_like, shape (..., 3)
    a : float in [-1, 1]
    lower : bool, default False
        Which pre-image of ``xi`` is meant (see :func:`quat_from_sp`).

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If ``beta_0 == -a`` (the shadow set is singular there, (2.8)).
    """
    x = _check_vec(xi, "xi", 3)
    a = _check_a(a)
    return _sp_shadow(x, a, bool(lower), "beta_0 = -a: shadow set singular, (2.8)/(2.9)")


def asp_from_quat(q: npt.ArrayLike, axis: int, a: float) -> np.ndarray:
    """Asymmetric stereographic parameters: (2.5) with ``beta_0`` and ``beta_axis`` swapped.

    ``xi = (beta_j, j != axis, in increasing order) / (beta_axis - a)``; ``axis = 0`` gives
    the symmetric set, ``axis = 1, a = -1`` the ``eta`` vector of (2.137).

    Parameters
    ----------
    q : array_like, shape (..., 4)
    axis : int in 0..3
        Index of the eliminated Euler parameter.
    a : float in [-1, 1]
        ``beta_axis`` coordinate of the projection point; a rotation about body axis ``i`` is
        singular at ``sin(Phi_s1 / 2) = a`` (the print of (2.12) has ``cos``).

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If any ``beta_axis == a``, i.e. ``e_i sin(Phi/2) = a`` (2.14).
    """
    b = _check_quat(q, "q")
    k = _check_axis(axis)
    a = _check_a(a)
    cond = "beta_0 = a, (2.6)" if k == 0 else f"e_{k} sin(Phi/2) = a, (2.14)"
    return _sp_forward(b, k, a, cond)


def quat_from_asp(xi: npt.ArrayLike, axis: int, a: float, *, lower: bool = False) -> np.ndarray:
    """Euler parameters from asymmetric stereographic parameters ((2.7), axes swapped).

    Parameters
    ----------
    xi : array_like, shape (..., 3)
    axis : int in 0..3
    a : float in [-1, 1]
    lower : bool, default False
        False: pre-image with ``beta_axis >= a``; True: the one with ``beta_axis <= a``.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    x = _check_vec(xi, "xi", 3)
    k = _check_axis(axis)
    a = _check_a(a)
    return _sp_inverse(x, k, a, bool(lower))


def asp_shadow(xi: npt.ArrayLike, axis: int, a: float, *, lower: bool = False) -> np.ndarray:
    """Shadow set of asymmetric stereographic parameters ((2.9); (2.139) for ``a = -1``).

    Parameters
    ----------
    xi : array_like, shape (..., 3)
    axis : int in 0..3
        Eliminated Euler parameter (the formula does not depend on it).
    a : float in [-1, 1]
    lower : bool, default False
        Which pre-image of ``xi`` is meant (see :func:`quat_from_asp`).

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    SingularityError
        If ``beta_axis == -a``.
    """
    x = _check_vec(xi, "xi", 3)
    _check_axis(axis)
    a = _check_a(a)
    return _sp_shadow(x, a, bool(lower), "beta_axis = -a: shadow set singular, (2.9)")


def asp_rate(xi: npt.ArrayLike, omega: npt.ArrayLike, axis: int, a: float, *, lower: bool = False) -> np.ndarray:
    """Rates of any (symmetric or asymmetric) stereographic parameters, from (2.5) and (2.11).

    ``xi = beta_rest / (beta_axis - a)`` differentiated along the Euler parameter kinematics
    (2.11): ``xi_dot = (beta_rest_dot - xi beta_axis_dot) / (beta_axis - a)`` (the "very lengthy"
    general form of 2.1, evaluated through the quaternion rather than written out).

    Parameters
    ----------
    xi : array_like, shape (..., 3)
    omega : array_like, shape (..., 3)
        Body angular velocity [rad/s].
    axis : int in 0..3
        Eliminated Euler parameter (see :func:`asp_from_quat`).
    a : float in [-1, 1]
    lower : bool, default False
        Which pre-image of ``xi`` is meant (see :func:`quat_from_asp`).

    Returns
    -------
    ndarray, shape (..., 3)
    """
    x = _check_vec(xi, "xi", 3)
    w = _check_vec(omega, "omega", 3)
    k = _check_axis(axis)
    a = _check_a(a)
    b = _sp_inverse(x, k, a, bool(lower))
    bd = quat_rate(b, w)  # (2.11)
    rest = [j for j in range(4) if j != k]
    # d/dt of (2.5) with beta_0 and beta_axis swapped
    num = bd[..., rest] - x * bd[..., k : k + 1]
    return _divide(num, b[..., k : k + 1] - a, f"beta_{k} = a, (2.14)")


def eta_B(eta: npt.ArrayLike) -> np.ndarray:
    """The kinematics matrix of the asymmetric set eta (2.137): ``eta_dot = 1/4 B(eta) omega`` (2.140).

    Derived from (2.137) and (2.11); the printed (2.140) has garbled entries (``docs/reference.md``),
    rows 2 and 3 read ``2(eta_2 eta_3 + eta_1)``, ``(-1 + eta_1^2 - eta_2^2 + eta_3^2)`` and
    ``2(eta_1 - eta_2 eta_3)`` here.

    Parameters
    ----------
    eta : array_like, shape (..., 3)
        ``(beta_0, beta_2, beta_3) / (beta_1 + 1)``.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    e = _check_vec(eta, "eta", 3)
    e1, e2, e3 = e[..., 0], e[..., 1], e[..., 2]
    with np.errstate(over="ignore", invalid="ignore"):
        q1, q2, q3 = e1 * e1, e2 * e2, e3 * e3
        # (2.140), entries derived from (2.137) and (2.11)
        rows = [
            [-1.0 - q1 + q2 + q3, 2.0 * (e1 * e3 - e2), -2.0 * (e1 * e2 + e3)],
            [2.0 * (e3 - e1 * e2), 2.0 * (e2 * e3 + e1), -1.0 + q1 - q2 + q3],
            [-2.0 * (e1 * e3 + e2), 1.0 - q1 - q2 + q3, 2.0 * (e1 - e2 * e3)],
        ]
        B = np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)
    return _finite_result(B, "B(eta) ~ eta^2 (use the shadow set, asp_shadow)")


def eta_rate(eta: npt.ArrayLike, omega: npt.ArrayLike) -> np.ndarray:
    """Rates ``eta_dot = 1/4 B(eta) omega`` of the asymmetric set eta (2.140).

    Parameters
    ----------
    eta : array_like, shape (..., 3)
    omega : array_like, shape (..., 3)
        Body angular velocity [rad/s]; leading axes broadcast with ``eta``.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    B = eta_B(eta)
    w = _check_vec(omega, "omega", 3)
    with np.errstate(over="ignore", invalid="ignore"):
        out = 0.25 * _matvec(B, w)  # (2.140)
    return _finite_result(out, "eta_dot = B(eta) omega / 4")


def dcm_from_eta(eta: npt.ArrayLike) -> np.ndarray:
    """Direction cosine matrix ``[BN]`` of the asymmetric set eta (2.141), ``Sigma = 1 - eta^T eta``.

    Derived from (2.137) and the quaternion DCM; the printed (2.141) has ``4 eta_1 Sigma`` in entry
    (1, 2) (``4 eta_2 Sigma`` here) and ``+ Sigma^2`` on the diagonal entries (2, 2) and (3, 3)
    (``- Sigma^2`` here: at ``eta = 0``, a 180 deg rotation about b1, they are -1).

    Parameters
    ----------
    eta : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    e = _check_vec(eta, "eta", 3)
    e, t = _scale(e)  # eta / t with t = max(1, |eta|_inf): numerator and denominator scale as t^4
    e1, e2, e3 = e[..., 0], e[..., 1], e[..., 2]
    t1 = t[..., 0]
    t2 = t1 * t1
    S = t2 - _dot(e, e)  # Sigma t^2
    q1, q2, q3 = e1 * e1, e2 * e2, e3 * e3
    p12, p13, p23 = 8 * e1 * e2 * t2, 8 * e1 * e3 * t2, 8 * e2 * e3 * t2
    s1, s2, s3 = 4 * e1 * S * t1, 4 * e2 * S * t1, 4 * e3 * S * t1
    # (2.141) times t^4, entries derived from (2.137)
    rows = [
        [4 * (q1 - q2 - q3) * t2 + S * S, p13 + s2, -p12 + s3],
        [-p13 + s2, 4 * (q1 + q2 - q3) * t2 - S * S, p23 + s1],
        [p12 + s3, p23 - s1, 4 * (q1 - q2 + q3) * t2 - S * S],
    ]
    C = np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)
    D = (t2 + _dot(e, e))[..., None, None]
    return C / (D * D)


# ----------------------------------------------------------------------------------------
# higher-dimensional MRPs: extended Cayley transform
# ----------------------------------------------------------------------------------------
def _orthogonal_sqrt(C: np.ndarray) -> np.ndarray:
    """Principal square root ``W`` (proper orthogonal, ``W W = C``) of one proper orthogonal
    matrix, from its real Schur form: every rotation plane's angle ``theta in (-pi, pi]`` is
    halved ((2.50)-(2.52) with the real arithmetic of the Schur form)."""
    T, Z = scipy.linalg.schur(C, output="real")
    n = C.shape[0]
    Tw = np.zeros_like(T)
    neg: list[int] = []
    k = 0
    while k < n:
        if k + 1 < n and T[k + 1, k] != 0.0:
            c = 0.5 * (T[k, k] + T[k + 1, k + 1])
            s = 0.5 * (T[k + 1, k] - T[k, k + 1])
            half = 0.5 * np.arctan2(s, c)
            ch, sh = np.cos(half), np.sin(half)
            Tw[k, k], Tw[k, k + 1], Tw[k + 1, k], Tw[k + 1, k + 1] = ch, -sh, sh, ch
            k += 2
        else:
            if T[k, k] > 0.0:
                Tw[k, k] = 1.0
            else:
                neg.append(k)
            k += 1
    if len(neg) % 2:
        raise InputError("C must be proper orthogonal (odd number of -1 eigenvalues)")
    # eigenvalue -1 pairs (theta = pi): rotate by pi/2 in their plane (either sign is a root)
    for i, j in zip(neg[::2], neg[1::2]):
        Tw[i, j], Tw[j, i] = -1.0, 1.0
    return Z @ Tw @ Z.T


def mrp_matrix_from_dcm(C: npt.ArrayLike) -> np.ndarray:
    """Higher-dimensional MRP matrix ``[S]`` of a proper orthogonal matrix (2.50)-(2.54).

    ``W`` is the principal square root of ``C`` (all rotation angles halved, (2.50)-(2.52))
    and ``S = (I - W)(I + W)^-1`` (2.54).  ``S`` is skew-symmetric and is the short set (all
    eigenvalues ``+-i mu`` of ``S`` have ``|mu| <= 1``).  For ``n = 3`` and ``C = [BN]``,
    ``S = [sigma~]`` with ``sigma = mrp_from_dcm(C)`` (no sign change).

    Parameters
    ----------
    C : array_like, shape (..., n, n)
        Proper orthogonal matrices.

    Returns
    -------
    ndarray, shape (..., n, n)
        Skew-symmetric.
    """
    C = _check_proper_orthogonal(C, "C")
    n = C.shape[-1]
    flat = C.reshape(-1, n, n)
    eye = np.eye(n)
    out = np.empty_like(flat)
    for i, Ci in enumerate(flat):
        W = _orthogonal_sqrt(Ci)
        # (2.54): S = (I + W)^-1 (I - W); I + W is never singular (angles of W in [-pi/2, pi/2])
        S = np.linalg.solve(eye + W, eye - W)
        out[i] = 0.5 * (S - S.T)
    return out.reshape(C.shape)


def dcm_from_mrp_matrix(S: npt.ArrayLike) -> np.ndarray:
    """Proper orthogonal matrix from a higher-dimensional MRP matrix (2.55).

    ``C = (I - S)^2 (I + S)^-2 = W W`` with ``W = (I + S)^-1 (I - S)`` (2.53).

    Parameters
    ----------
    S : array_like, shape (..., n, n)
        Skew-symmetric (to a relative tolerance of ``SKEW_TOL``).

    Returns
    -------
    ndarray, shape (..., n, n)
    """
    S = _check_square(S, "S")
    scale = max(1.0, float(np.max(np.abs(S)))) if S.size else 1.0
    if S.size and np.max(np.abs(S + np.swapaxes(S, -1, -2))) > SKEW_TOL * scale:
        raise InputError("S must be skew-symmetric, shape (..., n, n)")
    n = S.shape[-1]
    eye = np.eye(n)
    # (2.53): W = (I + S)^-1 (I - S)  (I + S is invertible for every real skew S)
    W = np.linalg.solve(eye + S, np.broadcast_to(eye, S.shape) - S)
    # (2.55): C = W^2
    return _finite_result(W @ W, "C(S)")


# ----------------------------------------------------------------------------------------
# attitude penalty functions
# ----------------------------------------------------------------------------------------
def penalty_g(x: npt.ArrayLike, kind: PenaltyKind) -> np.ndarray:
    """Universal attitude penalty ``g = (3 - tr C) / 4 = 1 - beta_0^2 = sin^2(Phi/2)`` (2.91).

    Parameters
    ----------
    x : array_like
        The attitude in the parameter set named by ``kind``.
    kind : {'dcm', 'quat', 'crp', 'mrp', 'mrp_shadow', 'angle'}
        * ``'dcm'``  shape (..., 3, 3): ``(3 - tr C)/4`` (2.91).
        * ``'quat'`` shape (..., 4): ``1 - b0^2 = bv.bv`` (``tr C = 4 b0^2 - 1``).
        * ``'crp'``  shape (..., 3): ``q.q / (1 + q.q)`` (``b0^2 = 1/(1 + q.q)``).
        * ``'mrp'`` or ``'mrp_shadow'`` shape (..., 3): ``4 s^2 / (1 + s^2)^2`` (2.92); the
          expression is invariant under ``s -> -s/s^2`` so it serves both sets.
        * ``'angle'`` shape (...): principal angle ``Phi``, ``sin^2(Phi/2)`` (2.93).

    Returns
    -------
    ndarray, shape (...)
        In ``[0, 1]``.
    """
    if not isinstance(kind, str):
        raise InputTypeError(f"kind must be a str, got {type(kind).__name__}")
    if kind == "dcm":
        C = _check_proper_orthogonal(x, "x", 3)
        # (2.91)
        return 0.25 * (3.0 - np.trace(C, axis1=-2, axis2=-1))
    if kind == "quat":
        b = _check_quat(x, "x")
        # (2.91) with tr C = 4 b0^2 - 1:  g = 1 - b0^2 = bv.bv
        return _dot(b[..., 1:], b[..., 1:])
    if kind == "crp":
        u, t = _scale(_check_vec(x, "x", 3))  # q = u / t (huge CRPs)
        g2 = _dot(u, u)
        return g2 / ((t * t)[..., 0] + g2)
    if kind in ("mrp", "mrp_shadow"):
        u, t = _scale(_check_vec(x, "x", 3))  # sigma = u / t (huge MRPs)
        s2 = _dot(u, u)
        t2 = (t * t)[..., 0]
        # (2.92), numerator and denominator divided by max(1, |sigma|_inf)^4
        return 4.0 * t2 * s2 / (t2 + s2) ** 2
    if kind == "angle":
        phi = _as_real(x, "x")
        _check_finite(phi, "x")
        # (2.93)
        return np.sin(0.5 * phi) ** 2
    raise InputError(f"kind must be one of 'dcm', 'quat', 'crp', 'mrp', 'mrp_shadow', 'angle'; got {kind!r}")


def penalty_G(sigma: npt.ArrayLike) -> np.ndarray:
    """Simple MRP attitude penalty ``G = sigma^T sigma = tan^2(Phi/4)`` (2.94)/(2.95).

    Parameters
    ----------
    sigma : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (...)
    """
    s = _check_vec(sigma, "sigma", 3)
    # (2.94)
    with np.errstate(over="ignore"):
        G = _dot(s, s)
    return _finite_result(G, "G = sigma^T sigma (use the short set, mrp_switch)")
