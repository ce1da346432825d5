"""eqv-rigid-body: Rigid Body Stabilization, Table 3.5 / Fig 3.11 (3.6.3.2) on MuJoCo.

A tumbling rigid body with a fully populated inertia: momentum feedback (3.107), the EQV law of the rigid body,
against rate feedback (3.76), at the table's gains and with the rate gain matched by the equal-effort rule
(3.6.3). Table 3.5's inertia is lost in the OCR: the runs use our choice (:data:`RIGID_BODY_INERTIA`), and the
claims that hang on it are measured over a constrained physical search (:mod:`eqv.lab.inertia_search`), as is
the end of 3.6.3.2 (near-diagonal inertia: both laws almost identical). Verifications hold MuJoCo to Euler's
equations (3.73) integrated by scipy and to the search's batched integration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from eqv.lab.eqv_feedback import (
    LN10,
    RIGID_BODY_PANELS,
    RigidBodyParams,
    about,
    decay_summary,
    eqv_exactness,
    exact_check,
    jsonable,
    matched_run,
    rigid_body_system,
    run_rigid,
    study_runs,
)
from eqv.lab.format import fmt
from eqv.lab.inertia_search import (
    NEAR_DIAGONAL_COUPLING,
    NEAR_DIAGONAL_T_FACTOR,
    SEARCH_RATE_GAINS,
    coupling_sweep,
    near_diagonal_search,
    near_diagonal_summary,
    nearest_diagonal,
    none_if_nan,
    range_text,
    rigid_search,
    search_summary,
    searched_claim,
)
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, later_window, param, register
from eqv.metrics import first_crossing, onset_of_linear_decay
from eqv.reference import euler_rate_feedback
from eqv.sim import Trajectory
from eqv.tuning import match_gain
from viz.figures import FigureSpec


@dataclass(frozen=True)
class Params(RigidBodyParams):
    """eqv-rigid-body's parameters: Table 3.5 with our inertia, the coupling sweep and the searches (ours)."""

    coupling_sweep: list = param(
        [0.0, 0.5, 1.0], "scalings of the inertia's off-diagonal terms for the residual-T sensitivity"
    )
    search_samples: int = param(2000, "number of random physical inertias of the search for Table 3.5's lost inertia")
    near_diagonal_samples: int = param(
        200, "number of random diagonal physical inertias of the near-diagonal claim (3.6.3.2, end)"
    )
    search_moments: list = param([0.5, 20.0], "kg m^2: range of the principal moments of the search's inertias")
    search_seed: int = param(0, "seed of the search's random inertias")


#: Limit on max |ln T - ln T0 + 2 P t| for the rigid body at dt = 0.1 (measured: see results).
RIGID_EXP_TOL = 1e-4


def _rigid_measure(
    params: dict[str, Any], ctx: Context
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Trajectory], list[dict[str, Any]]]:
    """The MuJoCo runs of Table 3.5 / Fig 3.11 for the chosen inertia: (metrics, reference, the runs ``eqv``,
    ``rate``, ``rate_matched``, the coupling sweep)."""
    sys_ = rigid_body_system(params)
    Pe, Px, late = float(params["P_eta"]), float(params["P_x"]), float(params["late_from"])
    I = np.asarray(params["inertia"], float)
    q0, v0 = sys_.initial_state()
    I_mj = sys_.mass_matrix(q0)[3:6, 3:6]
    eqv = run_rigid(sys_, "eqv", Pe, params, ctx, "eqv")
    rate = run_rigid(sys_, "rate", Px, params, ctx, "rate")

    def peak(kind: str) -> Callable[[float], float]:
        return lambda g: float(run_rigid(sys_, kind, g, params, None, "match")["effort"].max())

    m_x = match_gain(peak("rate"), float(eqv["effort"].max()), bracket=(1.0, 3.0))
    rate_m = run_rigid(sys_, "rate", m_x.gain, params, None, "rate_matched")
    t = eqv.t
    exact = eqv_exactness(eqv, Pe, lambda: run_rigid(sys_, "eqv", Pe, {**params, "dt": params["dt"] / 2}, None, "half"))
    se, sr, srm = (decay_summary(t, tr["T"], late) for tr in (eqv, rate, rate_m))
    ref_w = euler_rate_feedback(I, np.radians(params["omega0_deg"]), Px, t)
    mj_vs_euler = float(np.abs(rate["omega"] - ref_w).max() / np.abs(ref_w).max())
    w_cross = first_crossing(t, eqv["omega_norm"], rate["omega_norm"])
    onset = onset_of_linear_decay(t, rate["T"], sr["decades_per_s_final"] * LN10)
    ev = np.linalg.eigvalsh(I)
    endgame = 2 * Px / ev[-1]  # linearised (3.73) with u = -P omega: slowest omega mode P / lam_max(I)
    endgame_measured = sr["decades_per_s_final"] * LN10
    sweep = coupling_sweep(params)
    metrics = {
        "inertia": I.tolist(),
        "inertia_eigenvalues": ev.tolist(),
        "inertia_mujoco_max_abs_diff": float(np.abs(I_mj - I).max()),
        "eqv_exponential": exact,
        "eqv": se,
        "rate": sr,
        "rate_matched": srm,
        "max_rel_diff_3_87_vs_3_107": float(eqv["dev_87_107"].max()),
        "max_effort_eqv": float(eqv["effort"].max()),
        "max_effort_rate": float(rate["effort"].max()),
        "effort_t0_eqv": float(eqv["effort"][0]),
        "effort_t0_rate": float(rate["effort"][0]),
        "match_P_x_for_eqv_peak": {
            "gain": m_x.gain,
            "target": m_x.target,
            "peak": m_x.peak,
            "evaluations": m_x.evaluations,
        },
        "residual_T_ratio_rate_over_eqv": sr["T_final"] / se["T_final"],
        "residual_T_ratio_matched_rate_over_eqv": srm["T_final"] / se["T_final"],
        "rate_T_linear_onset_s": onset,
        "t_eqv_omega_below_rate": w_cross,
        "rate_mujoco_vs_euler_scipy_max_rel": mj_vs_euler,
        "rate_endgame_T_rate_predicted_2Px_over_lam_max": endgame,
        "rate_endgame_T_rate_measured": endgame_measured,
        "coupling_sweep": sweep,
    }
    reference = {
        "P_eta": Pe,
        "P_x": Px,
        "inertia": "lost in OCR (digits 5 7 4 3 4 5)",
        "residual_T_ratio_rate_over_eqv": "> 100",
        "rate_T_linear_onset_s": 2.0,
        "t_eqv_omega_below_rate": 6.0,
        "equal_max_effort_at_t0": True,
    }
    return metrics, reference, {"eqv": eqv, "rate": rate, "rate_matched": rate_m}, sweep


_WHY_INERTIA = (
    "Table 3.5's inertia is lost in the OCR; [[7,3,1],[3,4,-2],[1,-2,7]] is our choice, and over physical "
    "inertias (principal moments in the searched range, triangle inequality) the outcome goes both ways"
)


def _rigid_claims(m: dict[str, Any], s: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """The claims of 3.6.3.2 that hang on the lost inertia, each for the chosen inertia and over the search."""
    n, fi = len(s["ratio"]) - 1, s["found_index"]
    lo, hi = params["search_moments"]
    space = f"{n} physical inertias (principal moments {lo:g}-{hi:g} kg m^2)"
    found = f"the {len(fi)} of them with both stated features (T ratio > 100, |omega| crossing 4.2-7.8 s)"
    on, mr, er = s["onset"], s["matched_ratio"], s["effort_t0_ratio"]
    ref11 = "3.6.3.2, Fig 3.11"
    rows = (
        (
            "residual T of rate feedback > 100x momentum feedback's (table gains)",
            (s["ratio"][0] > 100, f"ratio {s['ratio'][0]:.4g}"),
            s["ratio"][1:] > 100,
            f"{space}, ratio {range_text(s['ratio'][1:])}",
        ),
        (
            "|omega| under the momentum law is smaller only after about 6 s",
            (about(none_if_nan(s["cross"][0]), 6.0), f"crossing at t = {fmt(none_if_nan(s['cross'][0]))} s"),
            np.abs(s["cross"][1:] / 6.0 - 1) <= 0.3,
            f"{space}, crossing {range_text(s['cross'][1:])} s",
        ),
        (
            "equal maximum effort at t0 with the table's gains (within 1%)",
            (abs(er[0] - 1) < 0.01, f"|u_eqv(t0)| / |u_rate(t0)| = {er[0]:.4f}"),
            np.abs(er[1:] - 1) < 0.01,
            f"{found}, ratio {range_text(er[1:])}",
        ),
        (
            "the rate law's T becomes exponential only after about 2 s",
            (about(float(on[0]), 2.0), f"log-linear from t = {on[0]:.3g} s"),
            np.abs(on[1:] / 2.0 - 1) <= 0.3,
            f"{found}, onset {range_text(on[1:])} s",
        ),
        (
            "residual T ratio > 100 with the rate gain matched by the equal-effort rule",
            (
                mr[0] > 100,
                f"P_x matched {m['match_P_x_for_eqv_peak']['gain']:.4f}: ratio {m['residual_T_ratio_matched_rate_over_eqv']:.4g}",
            ),
            mr[1:][np.isfinite(mr[1:])] > 100,
            f"{found} and matched in P_x {SEARCH_RATE_GAINS} ({int(np.isfinite(mr[1:]).sum())}), "
            f"P_x matched {range_text(s['P_x_matched'][1:])}, ratio {range_text(mr[1:])}",
        ),
    )
    ref = {0: ref11, 1: ref11, 2: "3.6.3.2, Table 3.5", 3: ref11, 4: ref11}
    return [searched_claim(nm, ch, ov, d, ref=ref[i], why=_WHY_INERTIA) for i, (nm, ch, ov, d) in enumerate(rows)]


def _near_diagonal_checks(
    sweep: list[dict[str, Any]], nd: dict[str, np.ndarray], params: dict[str, Any]
) -> list[Check]:
    """The end of 3.6.3.2: with [I] near-diagonal "the eta and x-dot control laws perform almost identically".
    Measured on the coupling sweep's MuJoCo runs (the two laws' kinetic energies along the motion, gains matched)
    and over diagonal physical inertias (:func:`near_diagonal_search`)."""
    near, full = nearest_diagonal(sweep)
    f0, fb = near["max_T_factor_between_laws"], float(nd["factor"][0])
    over, spread = nd["factor"][1:], nd["moment_spread"][1:]
    met = over[np.isfinite(over)] <= NEAR_DIAGONAL_T_FACTOR
    lo, hi = params["search_moments"]
    eig = np.round(near["inertia_eigenvalues"], 3).tolist()
    chosen = (
        f0 <= NEAR_DIAGONAL_T_FACTOR if near["coupling"] <= NEAR_DIAGONAL_COUPLING else None,
        ("" if near["coupling"] <= NEAR_DIAGONAL_COUPLING else "not near-diagonal (no sweep entry <= x0.1), ")
        + f"diag(I) + {near['coupling']:g} (I - diag(I)) (moments {eig}), P_x matched {near['P_x_matched']:.4f}: the "
        f"two laws' T differ by up to x{f0:.3g} along the MuJoCo runs (x{full['max_T_factor_between_laws']:.3g} at "
        f"coupling x{full['coupling']:g})",
    )
    small = np.isfinite(over) & (spread <= 1.2)
    detail = (
        f"{over.size} diagonal physical inertias (moments {lo:g}-{hi:g} kg m^2, {int(np.isfinite(over).sum())} matched "
        f"in P_x {SEARCH_RATE_GAINS}), factor {range_text(over)}; with moment spread lambda_max / lambda_min <= 1.2: "
        f"{range_text(over[small])} ({int(small.sum())}); 'almost identically' read as T within x{NEAR_DIAGONAL_T_FACTOR:g}"
    )
    why = (
        "Table 3.5's inertia is lost and the text gives no near-diagonal one; for a diagonal [I] the laws still differ "
        "per axis (momentum: omega_i decays at P_eta; rate: at P_x / I_i), so the outcome hangs on the spread of the "
        "principal moments, not only on the coupling"
    )
    return [
        Check(
            "the near-diagonal search's batched Euler RK4 and matching give the MuJoCo sweep's T factor (to 1e-6)",
            bool(abs(fb / f0 - 1) < 1e-6),
            f"batched x{fb:.9g}, MuJoCo x{f0:.9g} (coupling x{near['coupling']:g})",
        ),
        searched_claim(
            "near-diagonal [I]: the eta (momentum) and x-dot (rate) laws perform almost identically",
            chosen,
            met,
            detail,
            ref="3.6.3.2, end",
            why=why,
        ),
    ]


def _rigid_verifications(m: dict[str, Any], s: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """The checks of our code in the rigid-body study: (3.98), MuJoCo against scipy and against the search's
    batched integration, the endgame rate, the batched matching against the MuJoCo one."""
    endgame, measured = m["rate_endgame_T_rate_predicted_2Px_over_lam_max"], m["rate_endgame_T_rate_measured"]
    g_mj, g_batch = m["match_P_x_for_eqv_peak"]["gain"], float(s["P_x_matched"][0])
    Pe = float(params["P_eta"])
    return [
        exact_check(m["eqv_exponential"], params["dt"], RIGID_EXP_TOL),
        Check(
            "rate law's endgame T decay rate is 2 P_x / lam_max(I) (linearised Euler equations, within 1%)",
            bool(abs(measured / endgame - 1) < 0.01),
            f"measured {measured:.5f} 1/s vs {endgame:.5f}; momentum feedback: 2 P_eta = {2 * Pe}. "
            f"The residual ratio at t_f is about exp(t_f (2 P_eta - 2 P_x / lam_max)) times the transient",
        ),
        Check(
            "MuJoCo's rate-feedback run matches Euler's equations (3.73) (scipy) to RK4 accuracy",
            m["rate_mujoco_vs_euler_scipy_max_rel"] < 1e-4,
            f"max relative omega difference {m['rate_mujoco_vs_euler_scipy_max_rel']:.2e} (RK4 dt = {params['dt']} s; "
            "limit 1e-4)",
        ),
        Check(
            "the search's batched Euler RK4 (eqv.inertia) is MuJoCo's run for the chosen inertia (omega to 1e-12 rad/s)",
            max(m["search_vs_mujoco_omega_max_abs"].values()) < 1e-12,
            ", ".join(f"{k}: {v:.1e}" for k, v in m["search_vs_mujoco_omega_max_abs"].items()),
        ),
        Check(
            "the search's batched matching (eqv.tuning.match_gains) gives MuJoCo's matched P_x (to 1e-8 relative)",
            abs(g_batch / g_mj - 1) < 1e-8,
            f"match_gains {g_batch:.12f}, match_gain on MuJoCo {g_mj:.12f}",
        ),
    ]


def _rigid_rows(m: dict[str, Any], s: dict[str, Any], sweep: list[dict[str, Any]], params: dict[str, Any]) -> list[Row]:
    Pe, I = float(params["P_eta"]), np.asarray(params["inertia"], float)
    fi = s["found_index"]
    ev_found = s["eigenvalues"][fi]
    return [
        Row("momentum fitted T decay rate (1/s)", m["eqv_exponential"]["fitted_rate"], 2 * Pe, "(3.108)"),
        Row("momentum max |ln T - (ln T0 - 2Pt)|", m["eqv_exponential"]["max_ln_deviation"], 0.0, "RK4 dt = 0.1"),
        Row("residual T ratio rate/momentum", m["residual_T_ratio_rate_over_eqv"], "> 100", "chosen inertia"),
        Row(
            "residual T ratio, P_x matched",
            m["residual_T_ratio_matched_rate_over_eqv"],
            "> 100",
            f"P_x = {m['match_P_x_for_eqv_peak']['gain']:.4f}",
        ),
        Row("rate-law T linear (log) after (s)", m["rate_T_linear_onset_s"], 2.0, "chosen inertia"),
        Row("|omega| momentum < rate after (s)", m["t_eqv_omega_below_rate"], 6.0, "chosen inertia"),
        Row(
            "max |u| momentum / rate (N m)",
            f"{m['max_effort_eqv']:.4f} / {m['max_effort_rate']:.4f}",
            "equal",
            "",
        ),
        Row("rate-law endgame T rate (1/s)", m["rate_endgame_T_rate_measured"], None, "2 P_x / lam_max"),
        *[
            Row(
                f"residual T ratio, coupling x{d['coupling']:g}",
                d["residual_T_ratio_rate_over_eqv"],
                "> 100 (x1)",
                f"P_x matched {d['P_x_matched']:.3f}, eig {np.round(d['inertia_eigenvalues'], 2).tolist()}",
            )
            for d in sweep
        ],
        *[
            Row(
                f"largest T factor between the laws, coupling x{d['coupling']:g}",
                d["max_T_factor_between_laws"],
                f"~1 (near-diagonal, x{NEAR_DIAGONAL_T_FACTOR:g})" if d is nearest_diagonal(sweep)[0] else None,
                "along the MuJoCo runs, P_x matched",
            )
            for d in sweep
        ],
        Row("inertia (kg m^2)", I.tolist(), "lost", f"eigenvalues {np.round(m['inertia_eigenvalues'], 3).tolist()}"),
        Row("physical inertias searched", len(s["ratio"]) - 1, None, f"moments {params['search_moments']} kg m^2"),
        Row("... with T ratio > 100", int(np.sum(s["ratio"][1:] > 100)), None, f"ratio {range_text(s['ratio'][1:])}"),
        Row("... with both stated features", len(fi), "exists", "T ratio > 100, |omega| crossing 4.2-7.8 s"),
        Row("their principal moments, smallest", range_text(ev_found[:, 0]), None, "kg m^2"),
        Row("their principal moments, largest", range_text(ev_found[:, 2]), None, "kg m^2"),
        Row("their |u_eqv(t0)| / |u_rate(t0)|", range_text(s["effort_t0_ratio"][1:]), 1.0, "table gains"),
        Row("their rate-law T log-linear after (s)", range_text(s["onset"][1:]), 2.0, ""),
        Row("their residual T ratio, P_x matched", range_text(s["matched_ratio"][1:]), "> 100", ""),
    ]


def run_rigid_body(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.5 / Fig 3.11: momentum feedback (3.107) vs rate feedback (3.76) for the chosen inertia (MuJoCo),
    and the claims that hang on the lost inertia over a constrained physical search (:func:`rigid_search`)."""
    metrics, reference, runs, sweep = _rigid_measure(params, ctx)
    s = rigid_search(params, np.asarray(params["inertia"], float))
    metrics["search_vs_mujoco_omega_max_abs"] = {
        "momentum": float(np.abs(s["omega_eqv"] - runs["eqv"]["omega"]).max()),
        "rate": float(np.abs(s["omega_rate"] - runs["rate"]["omega"]).max()),
    }
    metrics["search"] = search_summary(s, params)
    nd = near_diagonal_search(params, np.asarray(nearest_diagonal(sweep)[0]["inertia"], float))
    metrics["near_diagonal"] = near_diagonal_summary(nd)
    checks = (
        _rigid_verifications(metrics, s, params)
        + _rigid_claims(metrics, s, params)
        + _near_diagonal_checks(sweep, nd, params)
    )
    out = study_runs({"eqv": runs["eqv"], "rate": runs["rate"]})
    out["rate_matched"] = matched_run("rate_matched", runs["rate_matched"])
    return StudyResult(jsonable(metrics), reference, checks, out, _rigid_rows(metrics, s, sweep, params))


FIGURES_EQV_RIGID_BODY: tuple[FigureSpec, ...] = (FigureSpec("3.11", "Rigid Body Stabilization", RIGID_BODY_PANELS),)

register(
    Study(
        name="eqv-rigid-body",
        cost=4.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 5.0, "late_from": 3.0, "search_samples": 200, "near_diagonal_samples": 50},
        ref="3.6.3.2, Table 3.5, Fig 3.11",
        summary="tumbling rigid body, full inertia: momentum feedback (3.107) vs rate feedback (3.76)",
        params=Params(),
        run=run_rigid_body,
        figures=FIGURES_EQV_RIGID_BODY,
        requires=later_window("late_from"),
    )
)
