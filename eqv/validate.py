"""Argument validators the library shares: one argument order, ``(value, name, ...)``, and one message
style, ``"<name> must be <what was expected>, got <what was given>"`` (raised as
:class:`~eqv.errors.InputError`). ``controllers/`` keeps its own (it is a numpy-only leaf)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from eqv.errors import InputError, InputTypeError  # noqa: F401 (re-exported: V.InputTypeError)


def _refuse_complex(value: Any, name: str) -> None:
    if np.iscomplexobj(value):
        raise InputTypeError(f"{name} must be real numbers, got complex numbers")


def positive(value: Any, name: str) -> float:
    """A positive finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{name} must be a positive number, got {value!r}")
    return v


def nonnegative(value: Any, name: str) -> float:
    """A non-negative finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a non-negative number, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise InputError(f"{name} must be a non-negative number, got {value!r}")
    return v


def vector(value: Any, name: str, n: int) -> np.ndarray:
    """A finite float vector of ``n`` entries (a copy)."""
    _refuse_complex(value, name)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be {n} finite numbers, got {value!r}") from None
    if arr.shape != (n,):
        raise InputError(f"{name} must have {n} entries, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def per_element(value: Any, name: str, n: int, *, positive: bool = True, what: str = "element") -> np.ndarray:
    """A scalar (broadcast) or ``n`` finite entries, one per ``what``; positive unless ``positive=False``."""
    _refuse_complex(value, name)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"{name} must be a finite scalar or have {n} entries (one per {what}), got {value!r}"
        ) from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InputError(
            f"{name} must be a finite scalar or have {n} entries (one per {what}), got {np.asarray(value).tolist()}"
        )
    if positive and np.any(arr <= 0):
        raise InputError(f"{name} must be positive, got {arr.tolist()}")
    return arr


def spd3(value: Any, name: str) -> np.ndarray:
    """A positive scalar (times the identity), 3 diagonal entries or a symmetric positive-definite 3x3."""
    _refuse_complex(value, name)
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"{name} must be a positive scalar, 3 diagonal entries or a 3x3 matrix, got {value!r}"
        ) from None
    if a.ndim == 0:
        a = a * np.eye(3)
    elif a.shape == (3,):
        a = np.diag(a)
    if a.shape != (3, 3):
        raise InputError(f"{name} must be a positive scalar, 3 diagonal entries or a 3x3 matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite, got {a.tolist()}")
    if not np.allclose(a, a.T, rtol=1e-12, atol=1e-14):
        raise InputError(f"{name} must be symmetric, got {a.tolist()}")
    eig = np.linalg.eigvalsh(a)
    if eig.min() <= 0.0:
        raise InputError(f"{name} must be positive definite, got eigenvalues {eig.tolist()}")
    return a.copy()


#: Sizes up to which :func:`finite` sums a Python list (cheaper than ``np.isfinite(a).all()`` there).
_SMALL = 32


def real_array(value: Any, name: str) -> np.ndarray:
    """``value`` as a float64 array (no copy when it is one); integer and boolean arrays are cast.

    Complex input is refused (never silently reduced to its real part), as are strings and objects:
    :class:`InputTypeError` naming the argument."""
    if type(value) is np.ndarray and value.dtype.char == "d":
        return value
    try:
        arr = np.asarray(value)
    except Exception:
        raise InputTypeError(f"{name} must be an array of real numbers, got {type(value).__name__}") from None
    if arr.dtype.kind not in "biuf":
        what = "complex numbers" if arr.dtype.kind == "c" else f"dtype {arr.dtype}"
        raise InputTypeError(f"{name} must be real numbers (float or int), got {what}")
    return arr.astype(np.float64, copy=False)


def _small_finite_float(value: Any) -> bool:
    """The checks' fast path: a float64 ndarray of at most ``_SMALL`` entries whose Python sum is finite
    (which it is only when every entry is, barring an overflow of the sum, left to the exact test)."""
    return (
        type(value) is np.ndarray
        and value.dtype.char == "d"
        and value.size <= _SMALL
        and math.isfinite(sum(value.reshape(-1).tolist()))
    )


def finite(arr: np.ndarray) -> bool:
    """True iff every entry of the float array ``arr`` is finite (cheap for small arrays: a Python sum is
    finite only when every term is; an overflowing sum of finite terms falls through to the exact test)."""
    if arr.size <= _SMALL and math.isfinite(sum(arr.reshape(-1).tolist())):
        return True
    return bool(np.isfinite(arr).all())


def state(value: Any, name: str, n: int) -> np.ndarray:
    """A finite real vector of shape ``(n,)`` (float64, not copied when it is one already).

    The fast path (a float64 array of the right shape whose Python sum is finite) costs a few tenths of
    a microsecond: the check of every public query taking a state."""
    if type(value) is np.ndarray and value.shape == (n,) and _small_finite_float(value):
        return value
    arr = real_array(value, name)
    if arr.shape != (n,):
        raise InputError(f"{name} must have shape ({n},) for this model, got {arr.shape}")
    if not finite(arr):
        raise InputError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def finite_array(value: Any, name: str, shape: tuple[int, ...] | None = None, *, last: int | None = None) -> np.ndarray:
    """A finite real array (float64), of exactly ``shape`` or with last dimension ``last`` when given."""
    if (
        type(value) is np.ndarray
        and (shape is None or value.shape == shape)
        and (last is None or value.shape[-1:] == (last,))
        and _small_finite_float(value)
    ):
        return value
    arr = real_array(value, name)
    if shape is not None and arr.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {arr.shape}")
    if last is not None and arr.shape[-1:] != (last,):
        raise InputError(f"{name} must have last dimension {last}, got shape {arr.shape}")
    if not finite(arr):
        raise InputError(f"{name} must be finite (no nan or inf entries)")
    return arr
