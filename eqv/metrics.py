"""Measurements on recorded signals that the studies share: decay fits, extrema, crossings, intervals.

numpy only; every function takes sampled arrays (leading axis = time) and returns plain floats,
arrays or lists, so the same measurement applies to a MuJoCo run, an ODE model or a reference.
"""

from __future__ import annotations

import math

import numpy as np

from eqv.errors import InputError

LN10 = math.log(10.0)


def shadow_switch_count(sigma: np.ndarray) -> int:
    # a shadow switch flips sigma from |sigma| = 1 to the antipodal point: a jump of about 2
    return int(np.sum(np.linalg.norm(np.diff(sigma, axis=0), axis=1) > 1.0))


def extrema(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local extrema of a sampled signal, refined by a parabola through the three samples (none for < 3 samples)."""
    if len(t) < 3:
        return np.zeros(0), np.zeros(0)
    i = (
        np.where(
            (np.abs(x[1:-1]) >= np.abs(x[:-2]))
            & (np.abs(x[1:-1]) > np.abs(x[2:]))
            & (np.sign(x[1:-1]) == np.sign(x[:-2]))
            & (np.sign(x[1:-1]) == np.sign(x[2:]))
        )[0]
        + 1
    )
    y0, y1, y2 = x[i - 1], x[i], x[i + 1]
    h = t[1] - t[0]
    den = y0 - 2 * y1 + y2
    off = np.where(den != 0, 0.5 * (y0 - y2) / np.where(den != 0, den, 1), 0.0)
    return t[i] + off * h, y1 - 0.25 * (y0 - y2) * off


def zero_crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    i = np.where(np.sign(x[:-1]) * np.sign(x[1:]) < 0)[0]
    return t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])


def measure_decay(
    t: np.ndarray, sigma: np.ndarray, omega: np.ndarray, *, start: float, floor: float = 1e-9
) -> dict[str, list[float]]:
    """Measured decay times T_i and damped frequencies w_d,i of the closed loop, per axis.

    Method: in the near-linear regime (t >= ``start``, after the last time |sigma| > 0.2), each
    sigma_i is a damped sinusoid A exp(-t/T) cos(w_d t + phi). T_i is minus the inverse slope of a
    least-squares line through ln|sigma_i| at its extrema; w_d,i = pi / (mean spacing of the zero
    crossings of sigma_i). Extrema below ``floor`` (integration noise) are ignored. For comparison
    with the dissertation's Fig 2.5(iv), ``T_eps`` is the same fit on ln eps_i, eps_i = sqrt(sigma_i^2 +
    omega_i^2) (2.84), through its local maxima.
    """
    out: dict[str, list[float]] = {"T": [], "omega_d": [], "T_eps": [], "n_extrema": []}
    keep = t >= start
    tt = t[keep]
    for i in range(3):
        x = sigma[keep, i]
        te, ye = extrema(tt, x)
        ok = np.abs(ye) > floor
        te, ye = te[ok], ye[ok]
        slope = np.polyfit(te, np.log(np.abs(ye)), 1)[0] if len(te) >= 2 else np.nan
        zc = zero_crossings(tt, x)
        zc = zc[zc <= (te[-1] if len(te) else tt[-1])]
        wd = math.pi / np.mean(np.diff(zc)) if len(zc) >= 2 else np.nan
        eps = np.sqrt(sigma[keep, i] ** 2 + omega[keep, i] ** 2)  # (2.84)
        pk = np.where((eps[1:-1] > eps[:-2]) & (eps[1:-1] >= eps[2:]) & (eps[1:-1] > floor))[0] + 1
        slope_eps = np.polyfit(tt[pk], np.log(eps[pk]), 1)[0] if len(pk) >= 2 else np.nan
        out["T"].append(float(-1 / slope))
        out["omega_d"].append(float(wd))
        out["T_eps"].append(float(-1 / slope_eps))
        out["n_extrema"].append(int(len(te)))
    return out


def log_rate(t: np.ndarray, T: np.ndarray, t0: float = 0.0, t1: float | None = None) -> float:
    """Least-squares decay rate -d ln T / dt (1/s) over t0 <= t <= t1."""
    t1 = float(t[-1]) if t1 is None else t1
    sel = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    if sel.sum() < 2:
        raise InputError(f"need at least two samples in [{t0}, {t1}]")
    slope = np.polyfit(t[sel], np.log(T[sel]), 1)[0]
    return float(-slope)


def exponential_error(t: np.ndarray, T: np.ndarray, rate: float) -> float:
    """max_t |ln T(t) - (ln T(0) - rate t)|: deviation from T0 exp(-rate t) (relative, for small values)."""
    return float(np.max(np.abs(np.log(T) - (math.log(T[0]) - rate * t))))


def onset_of_linear_decay(
    t: np.ndarray, y: np.ndarray, final_rate: float, *, window: float = 1.0, tol: float = 0.1
) -> float:
    """First time after which the local log-decay rate of y (over ``window`` s) stays within ``tol``
    (relative) of ``final_rate``: where the curve becomes a straight line on a log scale."""
    dt = float(t[1] - t[0])
    k = max(1, int(round(window / dt)))
    ly = np.log(y)
    local = -(ly[k:] - ly[:-k]) / (t[k:] - t[:-k])
    bad = np.abs(local - final_rate) > tol * final_rate
    if not bad.any():
        return float(t[0])
    last = int(np.nonzero(bad)[0][-1])
    return float(t[min(last + 1, len(t) - 1)])


def first_crossing(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> float | None:
    """First time after which a < b holds for the rest of the run (None if never)."""
    above = a >= b
    if not above.any():
        return float(t[0])
    last = int(np.nonzero(above)[0][-1])
    return None if last == len(t) - 1 else float(t[last + 1])


def intervals(t: np.ndarray, mask: np.ndarray) -> list[list[float]]:
    """[start, end] time intervals where ``mask`` holds (consecutive recorded rows)."""
    out: list[list[float]] = []
    start = None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if (not m or i == len(mask) - 1) and start is not None:
            end = i if m else i - 1
            out.append([float(t[start]), float(t[end])])
            start = None
    return out


def settle_time(t: np.ndarray, x: np.ndarray, tol: float) -> float | None:
    """First time after which ``x`` stays below ``tol`` (None if it never does)."""
    above = np.flatnonzero(x >= tol)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1])


def energy_used(t: np.ndarray, work_rate: np.ndarray) -> float:
    """Integral of the work rate (4.96) (trapezoid on the recorded grid)."""
    return float(np.sum(0.5 * (work_rate[1:] + work_rate[:-1]) * np.diff(t)))


def energy_error_stats(t: np.ndarray, E: np.ndarray) -> dict[str, float]:
    dE = E - E[0]
    slope = float(np.polyfit(t, dE, 1)[0])
    return {
        "max_abs": float(np.abs(dE).max()),
        "final": float(dE[-1]),
        "drift_per_s": slope,
        "integral": float(np.trapezoid(np.abs(dE), t)),
    }


def roughness(t: np.ndarray, x: np.ndarray) -> float:
    """max |dx/dt| / rms(x), over all components (finite differences of the recorded signal)."""
    d = np.diff(x, axis=0) / np.diff(t)[:, None]
    return float(np.abs(d).max() / np.sqrt(np.mean(x**2)))


def local_minima(x: np.ndarray) -> np.ndarray:
    return np.flatnonzero((x[1:-1] < x[:-2]) & (x[1:-1] <= x[2:])) + 1


def rate_identity_errors(t: np.ndarray, F: np.ndarray, Fdot: np.ndarray) -> tuple[float, float]:
    """How well a recorded quantity F follows its recorded rate: max |F(t) - F(0) - int_0^t Fdot dt| / |F(0)|
    with the integral by Simpson's rule on every sample, and the same on every other sample.

    The difference is the quadrature's error when the second number is several times the first (Simpson's
    rule: 16x for a smooth rate, 4x or more across a kink of it), and not a failure of the identity.
    """
    from scipy.integrate import cumulative_simpson

    def err(k: int) -> float:
        integral = cumulative_simpson(Fdot[::k], x=t[::k], initial=0.0)
        return float(np.max(np.abs(F[::k] - F[0] - integral)) / abs(F[0]))

    return err(1), err(2)


#: Below this an identity's error is rounding, too small for the convergence test of :func:`identity_holds`.
IDENTITY_FLOOR = 1e-10


def identity_holds(errors: tuple[float, float], tol: float, *, convergence: float = 4.0) -> bool:
    """Verdict on :func:`rate_identity_errors`: the error on every sample is within ``tol`` and is the
    quadrature's (``convergence`` times smaller than on every other sample), or at the rounding floor."""
    fine, coarse = errors
    return bool(fine <= IDENTITY_FLOOR or (fine <= tol and coarse >= convergence * fine))
