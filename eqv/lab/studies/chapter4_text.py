"""The statements of sections 4.3.1 and 4.3.2, each quoted and measured on the runs that show it.

A :class:`Statement` is one sentence (or clause) of the text about the simulations of Chapter IV, the
section and figure it refers to, the criterion that turns it into a yes / no on our runs, and the runs
it needs. :func:`evaluate` measures it on a :class:`Runs` bundle. The Chapter IV studies declare their
claims from these statements (:mod:`eqv.lab.studies.chapter4`), and ``vscmg-pyramid-score`` scores every
reading of the missing Fig 4.3 against all of them (:mod:`eqv.lab.studies.pyramid_score`).

Criteria shared by the statements (chosen before the runs, the same for every reading):

* "about T s": within 30 % of T (:data:`ABOUT`);
* "delta is zero": ``delta / (J_s Omega0)^6 < delta_tol`` (the studies' ``delta_tol``, 1e-3);
* "very close" to the preferred gimbal angles: every gimbal within 5 deg (:data:`CLOSE_DEG`);
* "small" gimbal rates: below a tenth of the 2 rad/s the text quotes for state-of-the-art CMGs;
* "of the same order" of magnitude: within a factor 10 (:data:`SAME_ORDER`); "very comparable": within
  a factor 2 (:data:`COMPARABLE`);
* wheel speeds "essentially constant", "close", "minimal": within 5 % of Omega0 (:data:`WHEEL_TOL`);
* "equal" torques: the difference at most 1 % of the largest required torque (a line width of
  Fig 4.5(iii)).

Units: delta is dimensional, (N m s)^6 (4.70) with h_bar = 1; O is (N m s)^2 (4.73); torques N m,
energies J, angles deg, wheel speeds rad/s.
"""

from __future__ import annotations

import numpy as np

from eqv.lab.studies import chapter4_text_431, chapter4_text_432
from eqv.lab.studies.chapter4_common import (
    ABOUT,
    ALMOST_ZERO,
    CLOSE_DEG,
    CMG_RATE_CAPABILITY,
    COMPARABLE,
    EQUAL_TORQUE,
    MOMENTUM_NONZERO,
    MOMENTUM_ZERO,
    NEAR_ANGLE_DEG,
    SAME_ORDER,
    SMALL_RATE_SHARE,
    WHEEL_TOL,
    Outcome,
    Runs,
    Statement,
    lyapunov_balance,
    rounded_intervals,
)
from eqv.vscmg import gimbal_frames

__all__ = [
    "ABOUT",
    "ALMOST_ZERO",
    "BY_KEY",
    "CLOSE_DEG",
    "CMG_RATE_CAPABILITY",
    "COMPARABLE",
    "EQUAL_TORQUE",
    "MOMENTUM_NONZERO",
    "MOMENTUM_ZERO",
    "NEAR_ANGLE_DEG",
    "SAME_ORDER",
    "SMALL_RATE_SHARE",
    "STATEMENTS",
    "WHEEL_TOL",
    "Outcome",
    "Runs",
    "Statement",
    "evaluate",
    "lyapunov_balance",
    "rounded_intervals",
    "statement",
]


def _h(x: np.ndarray) -> float:
    return float(np.linalg.norm(x))


# ----------------------------------------------------------------------------- geometric statements
def _delta_zero_at_gamma0(R: Runs) -> Outcome:
    gs, gt, _ = gimbal_frames(R.params, R.gamma0["vel"])
    D1 = gt.T * (R.params.J_s * R.Omega0)
    d = float(np.linalg.det(D1 @ D1.T)) / R.h_bar**2
    return abs(d) < 1e-12 * R.delta_scale, f"delta(gamma0) = {d:.2e} (N m s)^6, (J_s Omega0)^6 = {R.delta_scale:.3g}"


def _momentum_zero_null1(R: Runs) -> Outcome:
    h0, hf = (_h(R.cluster_momentum(g)) for g in (R.gamma0["null1"], R.gamma_f["null1"]))
    ok = max(h0, hf) < MOMENTUM_ZERO * R.h_nom
    return (
        ok,
        f"|h| = {h0:.2e} N m s at (0, 0, 0, 0) deg, {hf:.2e} N m s at (45, 45, -45, -45) deg (J_s Omega0 = {R.h_nom:.3g})",
    )


def _momentum_nonzero_null2(R: Runs) -> Outcome:
    h0, hf = (_h(R.cluster_momentum(g)) for g in (R.gamma0["null2"], R.gamma_f["null2"]))
    ok = h0 > MOMENTUM_NONZERO * R.h_nom and hf < MOMENTUM_ZERO * R.h_nom
    return ok, f"|h| = {h0:.3g} N m s at (0, 0, 0, 2) deg, {hf:.2e} N m s at the preferred angles"


def _momentum_change_null5(R: Runs) -> Outcome:
    d = _h(R.cluster_momentum(R.gamma_f["null5"], R.Omega_f["null5"]) - R.cluster_momentum(R.gamma0["null5"]))
    return (
        d > 0.1 * R.h_nom,
        f"|h(gamma_f, Omega_f) - h(gamma0, Omega0)| = {d:.3g} N m s = {d / R.h_nom:.2f} J_s Omega0",
    )


_s = Statement
_G = "4.3.1"
_N = "4.3.2"
#: The geometric statements (no run): one of 4.3.1, three of 4.3.2.
GEOMETRIC: tuple[Statement, ...] = (
    _s(
        "delta-zero-at-gamma0",
        _G,
        "Fig 4.4(i)",
        "Having the third and fourth VSCMG gimbal angles be initially +90 and -90 degrees each makes the "
        "dimensional determinant delta zero at the beginning of the simulation",
        "delta(gamma0) < 1e-12 (J_s Omega0)^6",
        (),
        _delta_zero_at_gamma0,
    ),
    _s(
        "momentum-zero-null-1",
        _N,
        "Fig 4.7",
        "The initial and preferred gimbal angles are (0,0,0,0) degrees and (45,45,-45,-45) degrees respectively. "
        "Note that the internal CMG cluster momentum vector is zero for both configurations",
        "|h| < 1e-9 J_s Omega0 at both",
        (),
        _momentum_zero_null1,
    ),
    _s(
        "momentum-nonzero-null-2",
        _N,
        "Fig 4.8",
        "the initial CMG cluster momentum vector is non-zero, while the preferred gimbal angles would have a zero "
        "momentum vector",
        "|h(0,0,0,2)| > 1e-3 J_s Omega0, |h(gamma_f)| < 1e-9 J_s Omega0",
        (),
        _momentum_nonzero_null2,
    ),
    _s(
        "momentum-change-null-5",
        _N,
        "Fig 4.11",
        "actually achieving the preferred gamma_f and Omega_f would drastically change the internal momentum vector",
        "|h(gamma_f, Omega_f) - h(0,0,0,20)| > 0.1 J_s Omega0",
        (),
        _momentum_change_null5,
    ),
)
#: Every statement: the geometric ones, then those of 4.3.1 and of 4.3.2 on runs, in the text's order.
STATEMENTS: tuple[Statement, ...] = GEOMETRIC + chapter4_text_431.STATEMENTS + chapter4_text_432.STATEMENTS

BY_KEY = {s.key: s for s in STATEMENTS}


def statement(key: str) -> Statement:
    """The statement called ``key`` (KeyError for an unknown key: a programming error)."""
    return BY_KEY[key]


def evaluate(st: Statement, R: Runs) -> Outcome | None:
    """``(holds, detail)`` of a statement on ``R``, or None when a run it needs is not in ``R``."""
    if any(k not in R.runs for k in st.needs):
        return None
    holds, detail = st.measure(R)
    return bool(holds), detail
