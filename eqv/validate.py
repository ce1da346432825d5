"""Argument validators the library shares: one argument order, ``(value, name, ...)``, and one message
style, ``"<name> must be <what was expected>, got <what was given>"`` (raised as
:class:`~eqv.errors.InputError`). ``controllers/`` keeps its own (it is a numpy-only leaf)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from eqv.errors import InputError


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
