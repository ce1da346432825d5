"""eqv-three-link-large: Large Initial Rotation Stabilization, Table 3.3 / Fig 3.9 (3.6.3.1) on MuJoCo.

The spring-free three-link chain with large initial rates, EQV feedback (3.87) against classical theta-dot
feedback (3.89), both at the table's gains and with either gain matched to the other law's peak effort (the
equal-effort rule of 3.6.3), under both readings of the table's x-dot(t0) signs. The shared runs and
measurements are :mod:`eqv.lab.eqv_feedback`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from eqv.lab.eqv_feedback import (
    EXACT_CLAIM,
    EXP_TOL,
    LN10,
    Table33Params,
    about,
    chain_half_step,
    chain_law_metrics,
    chain_peak_effort,
    eqv_exactness,
    exact_outcome,
    jsonable,
    matched_run,
    run_chain,
    run_chains,
    study_runs,
    three_link_system,
)
from eqv.lab.format import fmt
from eqv.lab.studies.registry import (
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim_over,
    failed_run,
    later_window,
    param,
    register,
)
from eqv.metrics import first_crossing, onset_of_linear_decay
from eqv.sim import Trajectory
from eqv.system import System
from eqv.tuning import match_gain
from viz.figures import FigureSpec, Panel, of_runs


@dataclass(frozen=True)
class Params(Table33Params):
    """eqv-three-link-large's parameters: Table 3.3's chain and gains under both readings of its x-dot(t0)."""

    thetadot0_alt_deg: list = param(
        [93.0, 110.0, 73.0],
        "deg/s: the other reading of the initial link rates (Table 3.3's signs: dashes, not minus signs)",
        dissertation="[93 - 110 - 73]",
    )


#: Table 3.3 prints x-dot(t0) as "[93 - 110 - 73]" deg/s, and the OCR renders minus signs and dashes alike.
#: The text admits two readings: both dashes are minus signs ([93, -110, -73], ``thetadot0_deg``, the run
#: the figure draws) or both are separators ([93, 110, 73], ``thetadot0_alt_deg``). A mixed reading would
#: need a separator in one gap and none in the other (the table's x(t0), "[-90 30 0]", has none): not admitted.
LARGE_READINGS = ("thetadot0_deg", "thetadot0_alt_deg")


def _reading_label(xdot0: Any) -> str:
    return "xdot0 = [" + ", ".join(f"{float(x):g}" for x in xdot0) + "] deg/s"


def _large_reading_runs(params: dict[str, Any], ctx: Context) -> list[tuple[str, System, Trajectory, Trajectory]]:
    """Both laws at the table's gains under each reading of x-dot(t0) (:data:`LARGE_READINGS`), each law's
    readings in one batch; the first reading's runs go to the sinks. Returns (label, system, EQV run,
    theta-dot run) per distinct reading."""
    readings = {_reading_label(params[k]): params[k] for k in LARGE_READINGS}  # equal readings run once
    systems = [three_link_system({**params, "thetadot0_deg": r}) for r in readings.values()]
    states = [s.initial_state() for s in systems]
    q0, v0 = np.array([q for q, _ in states]), np.array([v for _, v in states])
    eqv = run_chains(systems[0], "eqv", float(params["P_eta"]), q0, v0, params, ctx, "eqv")
    xd = run_chains(systems[0], "xdot", float(params["P_xdot"]), q0, v0, params, ctx, "xdot")
    for tr in (*eqv, *xd):
        if not tr.complete:
            raise failed_run(tr)
    return list(zip(readings, systems, eqv, xd))


def _match_both(
    sys_: System, me: dict[str, Any], mx: dict[str, Any], params: dict[str, Any]
) -> tuple[dict[str, Any], Trajectory, Trajectory]:
    """The matching rule of 3.6.3 both ways for one reading: P^eta matched to the theta-dot law's peak |Q|,
    P^xdot matched to the EQV law's; their metrics and the two matched runs."""
    late = float(params["late_from"])
    m_eta = match_gain(chain_peak_effort(sys_, "eqv", params), mx["max_effort"], bracket=(0.2, 0.6))
    m_x = match_gain(chain_peak_effort(sys_, "xdot", params), me["max_effort"], bracket=(1.0, 3.0))
    eqv_m = run_chain(sys_, "eqv", m_eta.gain, params, None, "eqv_matched")
    xd_m = run_chain(sys_, "xdot", m_x.gain, params, None, "xdot_matched")
    mem, mxm = chain_law_metrics(eqv_m, late), chain_law_metrics(xd_m, late)
    out = {
        f"match_{name}": {"gain": m.gain, "target": m.target, "peak": m.peak, "evaluations": m.evaluations}
        for name, m in (("P_eta_for_xdot_peak", m_eta), ("P_xdot_for_eqv_peak", m_x))
    }
    out.update(
        eqv_matched=mem,
        xdot_matched=mxm,
        final_rate_ratio_matched_eqv_over_xdot=mem["decades_per_s_final"] / mx["decades_per_s_final"],
        final_rate_ratio_eqv_over_matched_xdot=me["decades_per_s_final"] / mxm["decades_per_s_final"],
        residual_T_ratio_matched_xdot_over_eqv=mxm["T_final"] / me["T_final"],
    )
    return out, eqv_m, xd_m


def _large_measure(
    sys_: System, eqv: Trajectory, xd: Trajectory, params: dict[str, Any]
) -> tuple[dict[str, Any], Trajectory, Trajectory]:
    """Every measured statement of Table 3.3 / Fig 3.9 for one reading of x-dot(t0): the laws' metrics, the
    EQV run's exactness (with its step-halving rerun), both matchings, the effort crossing and the
    log-linear onsets; and the two matched runs."""
    Pe, late = float(params["P_eta"]), float(params["late_from"])
    me, mx = chain_law_metrics(eqv, late), chain_law_metrics(xd, late)
    matched, eqv_m, xd_m = _match_both(sys_, me, mx, params)
    t = eqv.t
    cross = first_crossing(t, eqv["effort"], xd["effort"])
    onset_Q_eqv = onset_of_linear_decay(t, eqv["effort"], Pe)
    metrics = {
        "eqv": me,
        "xdot": mx,
        "eqv_exponential": eqv_exactness(eqv, Pe, chain_half_step(sys_, Pe, params)),
        **matched,
        "final_rate_ratio_eqv_over_xdot": me["decades_per_s_final"] / mx["decades_per_s_final"],
        "t_eqv_effort_below_xdot": cross,
        "ke_fraction_removed_at_crossing": None
        if cross is None
        else 1.0 - float(np.interp(cross, t, eqv["T"])) / float(eqv["T"][0]),
        "xdot_T_linear_onset_s": onset_of_linear_decay(t, xd["T"], mx["decades_per_s_final"] * LN10),
        "xdot_effort_linear_onset_s": onset_of_linear_decay(t, xd["effort"], mx["decades_per_s_final"] * LN10 / 2),
        "eqv_effort_linear_onset_s": onset_Q_eqv,
        "ke_fraction_removed_at_eqv_effort_linear_onset": 1.0
        - float(np.interp(onset_Q_eqv, t, eqv["T"])) / float(eqv["T"][0]),
    }
    return metrics, eqv_m, xd_m


def _large_outcomes(m: dict[str, Any], dt: float) -> dict[str, tuple[bool | None, str]]:
    """Each claim of :data:`LARGE_CLAIMS` measured under one reading: (holds, detail)."""
    me, mx = m["eqv"], m["xdot"]
    ratio = m["final_rate_ratio_eqv_over_xdot"]
    r_eta, r_x = m["final_rate_ratio_matched_eqv_over_xdot"], m["final_rate_ratio_eqv_over_matched_xdot"]
    oe, ox = m["eqv_effort_linear_onset_s"], m["xdot_effort_linear_onset_s"]
    names = [c[0] for c in LARGE_CLAIMS]
    values = [
        exact_outcome(m["eqv_exponential"], dt, EXP_TOL),
        (abs(me["s_per_decade_final"] / 1.5 - 1) < 0.15, f"{me['s_per_decade_final']:.3f} s per decade of T"),
        (abs(mx["s_per_decade_final"] / 5 - 1) < 0.3, f"{mx['s_per_decade_final']:.3f} s per decade of T"),
        (ratio > 2, f"final decay-rate ratio {ratio:.3f}"),
        (
            abs(me["max_effort"] / 3.5 - 1) < 0.15 and abs(mx["max_effort"] / 3.5 - 1) < 0.15,
            f"max |Q| EQV {me['max_effort']:.3f} (t = {me['t_max_effort']:.2f} s), xdot {mx['max_effort']:.3f} "
            f"N m (t = {mx['t_max_effort']:.2f} s)",
        ),
        (
            r_eta > 1 and r_x > 1,
            f"P_eta matched {m['match_P_eta_for_xdot_peak']['gain']:.4f}: ratio {r_eta:.3f}; "
            f"P_xdot matched {m['match_P_xdot_for_eqv_peak']['gain']:.4f}: ratio {r_x:.3f}",
        ),
        (about(oe, 1.0), f"EQV |Q| log-linear from t = {fmt(oe)} s"),
        (about(ox, 6.0), f"xdot |Q| log-linear from t = {fmt(ox)} s"),
    ]
    return dict(zip(names, values))


_WHY_EFFORT = (
    "neither reading of Table 3.3's x-dot(t0) gives the table's gains equal efforts near 3.5 N m: with the minus "
    "signs the EQV law's |Q| is 6.92 N m at t0 and the xdot law's peak 5.47; with dashes 3.73 at t0 and 2.82"
)


#: Table 3.3 / Fig 3.9's claims: (statement, where, expected status over the readings, why). The tolerances are
#: those fixed before the sign readings were run; 'about' is within 30 %.
LARGE_CLAIMS: tuple[tuple[str, str, str, str], ...] = (
    (EXACT_CLAIM, "(3.86), (3.98), Figs 3.9-3.11", "reproduced", ""),
    ("EQV: one decade of T per ~1.5 s (within 15%)", "3.6.3.1, Fig 3.9", "reproduced", ""),
    ("xdot: one decade of T per ~5 s at the end (within 30%)", "3.6.3.1, Fig 3.9", "reproduced", ""),
    ("EQV final decay ~3x faster than xdot (ratio > 2)", "3.6.3.1, Fig 3.9", "reproduced", ""),
    ("both laws reach a maximum control effort of about 3.5 N m", "3.6.3.1, Table 3.3", "not reproduced", _WHY_EFFORT),
    (
        "for a given maximum control effort the EQV law has the larger final decay rate (both matchings)",
        "3.6.3.1, Fig 3.9",
        "reproduced",
        "",
    ),
    (
        "the EQV law's |Q| decays log-linearly after only about 1 s",
        "3.6.3.1, Fig 3.9(i)",
        "not reproduced",
        "the onset (local log rate of |Q| within 10 % of P^eta) is 1.35 s with the minus signs and 0.42 s with "
        "dashes: both outside 'about 1 s'",
    ),
    (
        "the xdot law's |Q| decays log-linearly only after about 6 s",
        "3.6.3.1, Fig 3.9(i)",
        "not evaluable",
        "it hangs on the lost signs of x-dot(t0): the onset is 9.84 s with the minus signs, 6.24 s with dashes",
    ),
)


def _per_reading_row(
    quantity: str,
    per: dict[str, dict[str, Any]],
    get: Callable[[dict[str, Any]], Any],
    dissertation: Any,
    note: str = "",
) -> Row:
    """One side-by-side row holding a quantity under every reading, ``a / b`` in the readings' order."""
    return Row(quantity, " / ".join(fmt(get(m)) for m in per.values()), dissertation, note)


def _large_rows(per: dict[str, dict[str, Any]], Pe: float, late: float) -> list[Row]:
    labels = " / ".join(per)
    g: dict[str, tuple[Callable[[dict[str, Any]], Any], Any, str]] = {
        "EQV fitted T decay rate (1/s)": (lambda m: m["eqv_exponential"]["fitted_rate"], 2 * Pe, "(3.98): 2 P^eta"),
        "EQV max |ln T - (ln T0 - 2Pt)|": (lambda m: m["eqv_exponential"]["max_ln_deviation"], 0.0, "RK4 error"),
        "EQV s per decade of T": (lambda m: m["eqv"]["s_per_decade_final"], 1.5, "ln10/(2*0.7) = 1.645"),
        "xdot s per decade of T (final)": (lambda m: m["xdot"]["s_per_decade_final"], 5.0, f"fit over t >= {late} s"),
        "xdot T linear (log) after (s)": (lambda m: m["xdot_T_linear_onset_s"], "a few", "local rate within 10%"),
        "xdot |Q| linear (log) after (s)": (lambda m: m["xdot_effort_linear_onset_s"], 6.0, ""),
        "EQV |Q| linear (log) after (s)": (lambda m: m["eqv_effort_linear_onset_s"], 1.0, "local rate vs P^eta"),
        "EQV |Q(t0)| (N m)": (lambda m: m["eqv"]["effort_t0"], None, "table gains"),
        "EQV max |Q| (N m)": (lambda m: m["eqv"]["max_effort"], 3.5, ""),
        "xdot max |Q| (N m)": (lambda m: m["xdot"]["max_effort"], 3.5, ""),
        "t of xdot max |Q| (s)": (lambda m: m["xdot"]["t_max_effort"], None, ""),
        "KE fraction removed when EQV |Q| < xdot |Q| for good": (
            lambda m: m["ke_fraction_removed_at_crossing"],
            0.9,
            "",
        ),
        "t of that crossing (s)": (lambda m: m["t_eqv_effort_below_xdot"], None, ""),
        "KE fraction removed when EQV |Q| turns log-linear": (
            lambda m: m["ke_fraction_removed_at_eqv_effort_linear_onset"],
            0.9,
            "",
        ),
        "P_eta matched to xdot peak": (lambda m: m["match_P_eta_for_xdot_peak"]["gain"], Pe, ""),
        "P_xdot matched to EQV peak": (lambda m: m["match_P_xdot_for_eqv_peak"]["gain"], 1.0, ""),
        "final decay ratio EQV/xdot (table gains)": (lambda m: m["final_rate_ratio_eqv_over_xdot"], 3.0, ""),
        "final decay ratio, P_eta matched": (lambda m: m["final_rate_ratio_matched_eqv_over_xdot"], None, ""),
        "final decay ratio, P_xdot matched": (lambda m: m["final_rate_ratio_eqv_over_matched_xdot"], None, ""),
    }
    rows = [Row("x-dot(t0) readings (deg/s)", labels.replace("xdot0 = ", ""), "[93 - 110 - 73]", "minus or dash")]
    return rows + [_per_reading_row(q, per, f, d, n) for q, (f, d, n) in g.items()]


def run_large(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.3 / Fig 3.9: large initial rotation, EQV (3.87) vs theta-dot feedback (3.89), under each reading
    of the table's x-dot(t0) signs (:data:`LARGE_READINGS`); the figure draws the first reading."""
    Pe, late = float(params["P_eta"]), float(params["late_from"])
    per: dict[str, dict[str, Any]] = {}
    matched: dict[str, tuple[Trajectory, Trajectory]] = {}
    runs = _large_reading_runs(params, ctx)
    for label, sys_, eqv, xd in runs:
        per[label], *pair = _large_measure(sys_, eqv, xd, params)
        matched[label] = (pair[0], pair[1])
    outcomes = {label: _large_outcomes(m, float(params["dt"])) for label, m in per.items()}
    dev = {label: m["eqv"]["max_rel_diff_3_87_vs_3_88"] for label, m in per.items()}
    checks = [
        Check(
            "(3.87) with eigenfactors equals (3.88) for scalar P^eta (every reading)",
            max(dev.values()) < 1e-10,
            "; ".join(f"{label}: max relative difference {d:.1e}" for label, d in dev.items()),
        )
    ]
    checks += [
        claim_over(name, {label: o[name] for label, o in outcomes.items()}, ref=ref, expected=exp, why=why)
        for name, ref, exp, why in LARGE_CLAIMS
    ]
    reference = {
        "thetadot0_deg_printed": "[93 - 110 - 73]",
        "eqv_s_per_decade": 1.5,
        "xdot_s_per_decade": 5.0,
        "max_effort_both": 3.5,
        "eqv_effort_linear_onset_s": 1.0,
        "xdot_effort_linear_onset_s": 6.0,
        "speedup": 3.0,
        "ke_fraction_removed_at_crossing": 0.9,
        "P_eta": Pe,
        "P_xdot": float(params["P_xdot"]),
    }
    first, _, eqv, xd = runs[0]
    eqv_m, xd_m = matched[first]
    out = study_runs({"eqv": eqv, "xdot": xd})
    out.update(eqv_matched=matched_run("eqv_matched", eqv_m), xdot_matched=matched_run("xdot_matched", xd_m))
    metrics = {"readings": list(per), "by_reading": per}
    return StudyResult(jsonable(metrics), reference, checks, out, _large_rows(per, Pe, late))


FIGURES_EQV_THREE_LINK_LARGE: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.9",
        "Large Initial Rotation Stabilization",
        (
            Panel("control magnitude |Q|", of_runs("effort", "eqv", "xdot"), "log10 |Q| (N m)", "log10"),
            Panel("kinetic energy T", of_runs("T", "eqv", "xdot"), "log10 T (J)", "log10"),
        ),
    ),
)

register(
    Study(
        name="eqv-three-link-large",
        cost=14.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 2.0, "late_from": 1.0},
        ref="3.6.3.1, Table 3.3, Fig 3.9",
        summary="three-link, large initial rates: EQV feedback (3.87) vs theta-dot feedback (3.89)",
        params=Params(),
        run=run_large,
        figures=FIGURES_EQV_THREE_LINK_LARGE,
        requires=later_window("late_from"),
    )
)
