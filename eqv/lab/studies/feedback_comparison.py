"""eqv-three-link-compare: EQV feedback (3.87) against theta-dot feedback (3.89) on the three-link chain of
Table 3.3 from one initial state, table gains, no matching: the comparison of Fig 3.9 (3.6.3.1) to sweep.

Its runs are batched (:attr:`Study.batch_over`: the runs of a sweep that differ only in their initial state
share one ``simulate_batch`` per law). The shared runs and measurements are :mod:`eqv.lab.eqv_feedback`'s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from eqv.lab.eqv_feedback import (
    EXP_TOL,
    Table33Params,
    chain_law_metrics,
    jsonable,
    run_chains,
    study_runs,
    three_link_system,
)
from eqv.lab.studies.large_rotation import FIGURES_EQV_THREE_LINK_LARGE
from eqv.lab.studies.registry import (
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim,
    failed_run,
    later_window,
    register,
    results_per_run,
    single_run,
)
from eqv.metrics import exponential_error
from eqv.sim import Trajectory


def _compare_result(eqv: Trajectory, xd: Trajectory, params: dict[str, Any]) -> StudyResult:
    """Metrics, checks and rows of one comparison run from its two trajectories."""
    Pe, late = float(params["P_eta"]), float(params["late_from"])
    me, mx = chain_law_metrics(eqv, late), chain_law_metrics(xd, late)
    exp_err = exponential_error(eqv.t, eqv["T"], 2 * Pe)
    ratio = me["decades_per_s_final"] / mx["decades_per_s_final"]
    metrics = {
        "eqv": me,
        "xdot": mx,
        "final_rate_ratio_eqv_over_xdot": ratio,
        "eqv_max_ln_deviation": exp_err,
        "eqv_faster": bool(ratio > 1),
    }
    checks = [
        Check(
            "EQV kinetic energy T0 exp(-2 P^eta t) (3.86) to 1e-6 at dt (RK4)",
            exp_err < EXP_TOL,
            f"max |ln T - ln T0 + 2 P t| = {exp_err:.2e}",
        ),
        claim(
            "EQV feedback decays T faster than theta-dot feedback at the end (table gains)",
            ratio > 1,
            f"final decades/s EQV {me['decades_per_s_final']:.3g}, theta-dot {mx['decades_per_s_final']:.3g}",
            ref="3.6.3.1, Fig 3.9",
        ),
    ]
    rows = [
        Row(
            "s per decade EQV / theta-dot",
            f"{me['s_per_decade_final']:.3g} / {mx['s_per_decade_final']:.3g}",
            "1.5 / 5",
        ),
        Row("max |Q| EQV / theta-dot (N m)", f"{me['max_effort']:.3g} / {mx['max_effort']:.3g}", "3.5 / 3.5"),
    ]
    return StudyResult(
        jsonable(metrics),
        {"eqv_s_per_decade": 1.5, "xdot_s_per_decade": 5.0},
        checks,
        study_runs({"eqv": eqv, "xdot": xd}),
        rows,
    )


def run_compare_batch(runs: list[dict[str, Any]], ctx: Context) -> list[StudyResult | Exception]:
    """EQV feedback (3.87) against theta-dot feedback (3.89), table gains, no matching, for runs that
    differ only in their initial state (:attr:`Study.batch_over`): each law's runs in one batch.

    Returns one result per run, or the exception that ended that run (a run that fails does not end
    the others)."""
    systems = [three_link_system(p) for p in runs]
    states = [s.initial_state() for s in systems]
    q0 = np.array([q for q, _ in states])
    v0 = np.array([v for _, v in states])
    p0 = runs[0]
    eqv = run_chains(systems[0], "eqv", float(p0["P_eta"]), q0, v0, p0, ctx, "eqv")
    xd = run_chains(systems[0], "xdot", float(p0["P_xdot"]), q0, v0, p0, ctx, "xdot")
    outcomes = [
        next((failed_run(tr) for tr in pair if not tr.complete), pair) for pair in zip(eqv, xd)
    ]  # a run's two trajectories, or the error of the first that failed
    return results_per_run(runs, outcomes, lambda p, pair: _compare_result(pair[0], pair[1], p))


run_compare = single_run(run_compare_batch)

register(
    Study(
        name="eqv-three-link-compare",
        quick={"t_final": 2.0, "late_from": 1.0},
        ref="3.6.3.1, Table 3.3, Fig 3.9 (for sweeps)",
        summary="EQV (3.87) vs theta-dot (3.89) feedback from one initial state, table gains: the comparison to sweep",
        params=Table33Params(),
        run=run_compare,
        run_batch=run_compare_batch,
        batch_over=("theta0_deg", "thetadot0_deg"),
        figures=FIGURES_EQV_THREE_LINK_LARGE,
        requires=later_window("late_from"),
    )
)
