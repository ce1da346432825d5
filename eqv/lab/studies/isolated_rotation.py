"""eqv-three-link-isolated: Isolated Initial Rotation Stabilization, Table 3.4 / Fig 3.10 (3.6.3.1) on MuJoCo.

Only link 3 of the spring-free three-link chain moves initially: EQV feedback (3.87) against theta-dot feedback
(3.89) at the table's gains, the EQV law's link-wise decoupling (links 1-2 stay near rest, Q_1 near zero) and
the table's equal maximum effort. The shared runs and measurements are :mod:`eqv.lab.eqv_feedback`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv.lab.eqv_feedback import (
    EXP_TOL,
    ChainParams,
    chain_half_step,
    chain_law_metrics,
    chain_peak_effort,
    eqv_exactness,
    exact_check,
    jsonable,
    run_chain,
    study_runs,
    three_link_system,
)
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, later_window, param, register
from eqv.metrics import first_crossing
from eqv.sim import Trajectory
from eqv.system import System
from eqv.tuning import match_gain
from viz.figures import FigureSpec, Panel, of_runs


@dataclass(frozen=True)
class Params(ChainParams):
    """eqv-three-link-isolated's parameters: Table 3.4 (Table 3.3's chain, only link 3 moving)."""

    thetadot0_deg: list = param([0.0, 0.0, 10.0], "deg/s: initial link rates x-dot(t0)", dissertation=[0.0, 0.0, 10.0])
    P_eta: float = param(0.72, "1/s: EQV feedback gain P^eta of (3.87)", dissertation=0.72)


def _table_gain_runs(
    params: dict[str, Any], ctx: Context
) -> tuple[System, Trajectory, Trajectory, dict[str, Any], dict[str, Any], dict[str, float]]:
    """The three-link studies' runs at the table's gains: (system, EQV run, theta-dot run, their metrics,
    the EQV run's exactness against T0 exp(-2 P^eta t) with its step-halving rerun)."""
    sys_ = three_link_system(params)
    Pe, Px, late = float(params["P_eta"]), float(params["P_xdot"]), float(params["late_from"])
    eqv = run_chain(sys_, "eqv", Pe, params, ctx, "eqv")
    xd = run_chain(sys_, "xdot", Px, params, ctx, "xdot")
    me, mx = chain_law_metrics(eqv, late), chain_law_metrics(xd, late)
    return sys_, eqv, xd, me, mx, eqv_exactness(eqv, Pe, chain_half_step(sys_, Pe, params))


def _decoupling(tr: Trajectory) -> dict[str, float]:
    """Peak rates and torques of links 1 and 2 relative to link 3's over a run."""
    w, Q = np.abs(tr["thetadot"]).max(axis=0), np.abs(tr["Q"]).max(axis=0)
    return {
        "peak_thetadot1_over_3": float(w[0] / w[2]),
        "peak_thetadot2_over_3": float(w[1] / w[2]),
        "peak_Q1_over_Q3": float(Q[0] / Q[2]),
        "peak_Q2_over_Q3": float(Q[1] / Q[2]),
    }


def _isolated_measure(params: dict[str, Any], ctx: Context) -> tuple[dict[str, Any], Trajectory, Trajectory]:
    """Table 3.4's runs at the table's gains and their metrics: decoupling, the effort crossing, the EQV
    gain matched to the theta-dot law's peak effort; and the two runs."""
    sys_, eqv, xd, me, mx, exact = _table_gain_runs(params, ctx)
    m_eta = match_gain(chain_peak_effort(sys_, "eqv", params), mx["max_effort"], bracket=(0.5, 1.0))
    t = eqv.t
    cross = first_crossing(t, eqv["effort"], xd["effort"])
    frac = None if cross is None else 1.0 - float(np.interp(cross, t, eqv["T"])) / float(eqv["T"][0])
    # Q_2 / Q_3 of the EQV law decay at one rate (Fig 3.10(iii)): the ratio's spread over the run
    q23 = eqv["Q"][:, 1] / eqv["Q"][:, 2]
    metrics = {
        "eqv": me,
        "xdot": mx,
        "eqv_exponential": exact,
        "eqv_decoupling": _decoupling(eqv),
        "xdot_decoupling": _decoupling(xd),
        "match_P_eta_for_xdot_peak": {
            "gain": m_eta.gain,
            "target": m_eta.target,
            "peak": m_eta.peak,
            "evaluations": m_eta.evaluations,
        },
        "peak_effort_ratio_eqv_over_xdot": me["max_effort"] / mx["max_effort"],
        "eqv_Q2_over_Q3_range": [float(q23.min()), float(q23.max())],
        "t_eqv_effort_below_xdot": cross,
        "ke_fraction_removed_at_crossing": frac,
        "final_rate_ratio_eqv_over_xdot": me["decades_per_s_final"] / mx["decades_per_s_final"],
    }
    return metrics, eqv, xd


def _isolated_checks(m: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """(3.98) and the claims of Table 3.4 / Fig 3.10 on the measured metrics."""
    de, dx, me, mx = m["eqv_decoupling"], m["xdot_decoupling"], m["eqv"], m["xdot"]
    ratio_ok = max(de["peak_thetadot1_over_3"], de["peak_thetadot2_over_3"]) < 0.05
    return [
        exact_check(m["eqv_exponential"], params["dt"], EXP_TOL),
        claim(
            "EQV keeps links 1-2 near rest (peak |thetadot_1,2| < 5% of link 3's)",
            ratio_ok,
            f"EQV {de['peak_thetadot1_over_3']:.4f}, {de['peak_thetadot2_over_3']:.4f}; "
            f"xdot {dx['peak_thetadot1_over_3']:.4f}, {dx['peak_thetadot2_over_3']:.4f}",
            ref="3.6.3.1, Table 3.4, Fig 3.10",
        ),
        claim(
            "xdot law sets all links moving (peak |thetadot_1,2| > 5% of link 3's)",
            min(dx["peak_thetadot1_over_3"], dx["peak_thetadot2_over_3"]) > 0.05,
            f"xdot {dx['peak_thetadot1_over_3']:.4f}, {dx['peak_thetadot2_over_3']:.4f}",
            ref="3.6.3.1, Fig 3.10",
        ),
        claim(
            "EQV Q_1 near zero (peak |Q_1| < 5% of peak |Q_3|), xdot Q_1 active",
            de["peak_Q1_over_Q3"] < 0.05 and dx["peak_Q1_over_Q3"] > 10 * de["peak_Q1_over_Q3"],
            f"EQV {de['peak_Q1_over_Q3']:.4f}, xdot {dx['peak_Q1_over_Q3']:.4f}",
            ref="3.6.3.1, Fig 3.10",
        ),
        claim(
            "table gains give equal maximum effort (within 5%)",
            abs(m["peak_effort_ratio_eqv_over_xdot"] - 1) < 0.05,
            f"EQV {me['max_effort']:.5f} N m, xdot {mx['max_effort']:.5f} N m; matched P_eta = "
            f"{m['match_P_eta_for_xdot_peak']['gain']:.4f}",
            ref="3.6.3.1, Table 3.4",
        ),
    ]


def _isolated_rows(m: dict[str, Any], Pe: float) -> list[Row]:
    de, dx, me, mx, exact = m["eqv_decoupling"], m["xdot_decoupling"], m["eqv"], m["xdot"], m["eqv_exponential"]
    return [
        Row("EQV fitted T decay rate (1/s)", exact["fitted_rate"], 2 * Pe, "(3.98)"),
        Row("EQV max |ln T - (ln T0 - 2Pt)|", exact["max_ln_deviation"], 0.0, "RK4 integration error"),
        Row("EQV peak |thetadot_1| / |thetadot_3|", de["peak_thetadot1_over_3"], "~0", ""),
        Row("EQV peak |thetadot_2| / |thetadot_3|", de["peak_thetadot2_over_3"], "~0", ""),
        Row("xdot peak |thetadot_1| / |thetadot_3|", dx["peak_thetadot1_over_3"], "all links move", ""),
        Row("xdot peak |thetadot_2| / |thetadot_3|", dx["peak_thetadot2_over_3"], "all links move", ""),
        Row("EQV peak |Q_1| / |Q_3|", de["peak_Q1_over_Q3"], "~0", ""),
        Row("xdot peak |Q_1| / |Q_3|", dx["peak_Q1_over_Q3"], "active", ""),
        Row("max |Q| EQV / xdot (N m)", f"{me['max_effort']:.4f} / {mx['max_effort']:.4f}", "equal", ""),
        Row("P_eta matched to xdot peak", m["match_P_eta_for_xdot_peak"]["gain"], Pe, ""),
        Row(
            "KE fraction removed when EQV |Q| < xdot |Q|",
            m["ke_fraction_removed_at_crossing"],
            0.9,
            f"t = {m['t_eqv_effort_below_xdot']}",
        ),
        Row(
            "EQV s per decade / xdot s per decade",
            f"{me['s_per_decade_final']:.3f} / {mx['s_per_decade_final']:.3f}",
            None,
            "",
        ),
    ]


def run_isolated(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.4 / Fig 3.10: only link 3 moves; the EQV law's link-wise decoupling."""
    metrics, eqv, xd = _isolated_measure(params, ctx)
    Pe, Px = float(params["P_eta"]), float(params["P_xdot"])
    reference = {
        "P_eta": Pe,
        "P_xdot": Px,
        "equal_max_effort": True,
        "eqv_links_1_2_near_rest": True,
        "eqv_Q1_near_zero": True,
        "ke_fraction_removed_at_crossing": 0.9,
    }
    checks = _isolated_checks(metrics, params)
    rows = _isolated_rows(metrics, Pe)
    return StudyResult(jsonable(metrics), reference, checks, study_runs({"eqv": eqv, "xdot": xd}), rows)


FIGURES_EQV_THREE_LINK_ISOLATED: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.10",
        "Isolated Initial Rotation Stabilization",
        (
            Panel("joint rates xdot", of_runs("thetadot", "eqv", "xdot"), "xdot (deg/s)", "deg", symbol="xdot"),
            Panel("control magnitude |Q|", of_runs("effort", "eqv", "xdot"), "log10 |Q| (N m)", "log10"),
            Panel("control components Q_i", of_runs("Q", "eqv", "xdot"), "Q_i (N m)"),
        ),
    ),
)

register(
    Study(
        name="eqv-three-link-isolated",
        cost=4.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 2.0, "late_from": 1.0},
        ref="3.6.3.1, Table 3.4, Fig 3.10",
        summary="three-link, only link 3 moving: EQV feedback decouples the links",
        params=Params(),
        run=run_isolated,
        figures=FIGURES_EQV_THREE_LINK_ISOLATED,
        requires=later_window("late_from"),
    )
)
