"""The gain-matching rule of dissertation 3.6.3: tune one law's gain so that its maximum control effort
over a run equals a target (another law's maximum for the same initial conditions)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from eqv.errors import InputError, InputTypeError

__all__ = ["GainMatch", "match_gain", "match_gains"]


@dataclass(frozen=True)
class GainMatch:
    """Result of :func:`match_gain`.

    Attributes
    ----------
    gain : float
        The gain whose peak effort equals ``target`` (to ``rtol``).
    peak : float
        The peak effort at ``gain`` (evaluated, not interpolated).
    target : float
        The requested peak effort.
    evaluations : int
        Calls of the peak-effort function (each typically one closed-loop run).
    bracket : tuple of float
        The bracket the root was found in.
    """

    gain: float
    peak: float
    target: float
    evaluations: int
    bracket: tuple[float, float]


def match_gain(
    peak_effort: Callable[[float], float],
    target: float,
    *,
    bracket: tuple[float, float] = (0.1, 10.0),
    rtol: float = 1e-10,
    max_expand: int = 40,
) -> GainMatch:
    """The gain-matching rule of 3.6.3: solve ``peak_effort(gain) = target`` for ``gain``.

    The dissertation tunes one law's gain "such that the maximum absolute control effort
    encountered is equal" to the other law's, for the given initial conditions. ``peak_effort`` runs
    the law with a gain and returns its maximum |Q| over the run; the root is found with scipy's
    ``brentq`` after widening ``bracket`` geometrically (factor 2, at most ``max_expand`` times)
    until it straddles the target.

    Parameters
    ----------
    peak_effort : callable ``gain -> float``
        Maximum control effort of the law run with ``gain`` (> 0).
    target : float
        The effort to match (> 0).
    bracket : (float, float)
        Initial gains ``0 < lo < hi``.
    rtol : float
        Relative tolerance on the gain.
    max_expand : int
        Bracket widenings allowed.

    Raises
    ------
    ValueError
        Bad target or bracket, a non-finite effort, or no gain found in the widened bracket.
    """
    from scipy.optimize import brentq

    if not callable(peak_effort):
        raise InputTypeError(f"peak_effort must be a callable gain -> peak effort, got {type(peak_effort).__name__}")
    target = float(target)
    if not (math.isfinite(target) and target > 0):
        raise InputError(f"target must be a positive finite effort, got {target!r}")
    lo, hi = (float(b) for b in bracket)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise InputError(f"bracket must be two gains 0 < lo < hi, got {bracket!r}")
    calls = 0
    cache: dict[float, float] = {}

    def f(g: float) -> float:
        nonlocal calls
        if g not in cache:
            calls += 1
            p = float(peak_effort(g))
            if not math.isfinite(p):
                raise InputError(f"peak_effort({g!r}) returned a non-finite value {p!r}")
            cache[g] = p
        return cache[g] - target

    flo, fhi = f(lo), f(hi)
    for _ in range(max_expand):
        if flo <= 0 <= fhi or fhi <= 0 <= flo:
            break
        if flo > 0 and fhi > 0:  # both too strong: lower the low end (for an increasing effort)
            hi, fhi = lo, flo
            lo /= 2.0
            flo = f(lo)
        else:
            lo, flo = hi, fhi
            hi *= 2.0
            fhi = f(hi)
    else:
        raise InputError(
            f"no gain in [{lo:.6g}, {hi:.6g}] reaches the target effort {target:.6g} "
            f"(efforts {flo + target:.6g} .. {fhi + target:.6g})"
        )
    if flo == 0:
        g = lo
    elif fhi == 0:
        g = hi
    else:
        g = float(brentq(f, lo, hi, rtol=rtol, xtol=rtol * lo))
    return GainMatch(gain=g, peak=f(g) + target, target=target, evaluations=calls, bracket=(lo, hi))


def match_gains(
    peak_efforts: Callable[[np.ndarray], np.ndarray],
    targets: np.ndarray,
    *,
    bracket: tuple[float, float] = (0.1, 10.0),
    rtol: float = 1e-10,
) -> np.ndarray:
    """The matching rule of :func:`match_gain` for n runs at once: one gain per run, by bisection in log gain.

    Parameters
    ----------
    peak_efforts : callable ``gains (n,) -> peaks (n,)``
        Maximum control effort of each run with its own gain (typically one batched integration).
    targets : array_like, (n,)
        The efforts to match (> 0).
    bracket : (float, float)
        Gains ``0 < lo < hi`` that straddle every target (the efforts must rise with the gain across it).
    rtol : float
        Relative tolerance on the gains.

    Returns
    -------
    ndarray, (n,)
        Gains whose peak efforts equal the targets.

    Raises
    ------
    InputError
        Bad targets or bracket, non-finite efforts, or a target outside the efforts at the bracket's ends.
    """
    goal = np.asarray(targets, dtype=float)
    if goal.ndim != 1 or not (np.all(np.isfinite(goal)) and np.all(goal > 0)):
        raise InputError(f"targets must be a 1-D array of positive finite efforts, got {targets!r}")
    lo, hi = (float(b) for b in bracket)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise InputError(f"bracket must be two gains 0 < lo < hi, got {bracket!r}")

    def excess(g: np.ndarray) -> np.ndarray:
        p = np.asarray(peak_efforts(g), dtype=float)
        if p.shape != goal.shape or not np.all(np.isfinite(p)):
            raise InputError(f"peak_efforts must return {goal.shape} finite efforts, got {p!r}")
        return p - goal

    a, b = np.full(goal.shape, math.log(lo)), np.full(goal.shape, math.log(hi))
    fa, fb = excess(np.exp(a)), excess(np.exp(b))
    bad = ~((fa <= 0) & (fb >= 0))
    if bad.any():
        raise InputError(
            f"the bracket [{lo:.6g}, {hi:.6g}] does not straddle the targets of runs {np.nonzero(bad)[0].tolist()} "
            "(efforts must rise from below to above each target)"
        )
    for _ in range(int(math.ceil(math.log2((b[0] - a[0]) / rtol))) + 1):
        mid = 0.5 * (a + b)
        below = excess(np.exp(mid)) <= 0
        a, b = np.where(below, mid, a), np.where(below, b, mid)
    return np.exp(0.5 * (a + b))
