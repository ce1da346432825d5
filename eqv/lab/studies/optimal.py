"""Study ``mrp-optimal``: MRP optimal control with the costate switching condition (2.3.5, Table 2.3).

The Table 2.3 problem is solved three ways - the combined set sigma/sigma^S with the costate jump
(2.121) at every switch, pure sigma and pure sigma^S - from one direct (Euler-parameter) first
stage, by multiple shooting (see :mod:`eqv.optimal`). Measured: the three optimal costs, the
largest attitude difference between them, the costate jump against (2.121) both inside the
switching solution and between the two independent pure solutions, H across the switch (2.125),
|Lambda_sigma| across it (Corollary 2.1), optimality by finite differences of J(u) in Euler
parameters, and the single-axis problem (2.126)-(2.136) against its analytic solution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv import attitude as att
from eqv import optimal as opt
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, param, register
from eqv.sim import Trajectory
from viz.figures import FigureSpec, Panel


@dataclass(frozen=True)
class Params:
    """mrp-optimal's parameters: Table 2.3's problem (2.96)-(2.98), and the solvers' and checks' settings (ours)."""

    inertia: list = param([0.5, 1.0, 0.7], "kg m^2: principal inertias [I]", dissertation=[0.5, 1.0, 0.7])
    K1: float = param(2.0, "final attitude weight K_1 of h(t_f) (2.97)", dissertation=2)
    K2: float = param(10.0, "final rate weight [K_2] of (2.97) (a scalar: times the identity)", dissertation=10)
    K3: float = param(1.0, "running attitude weight K_3 of (2.98)", dissertation=1)
    K4: float = param(5.0, "running rate weight [K_4] of (2.98) (a scalar: times the identity)", dissertation=5)
    R: float = param(20.0, "control weight [R] of (2.98) (a scalar: times the identity)", dissertation=20)
    sigma0: list = param([0.87, 0.0, 0.0], "initial MRP attitude sigma(t0) (2.31)", dissertation=[0.87, 0.0, 0.0])
    omega0_deg: list = param(
        [80.21, 51.57, 45.84], "deg/s: initial body angular velocity omega(t0)", dissertation=[80.21, 51.57, 45.84]
    )
    tf: float = param(10.0, "s: fixed final time of the optimal control problem", dissertation=10.0)
    penalty: str = param("g", "attitude penalty: g (2.92); G (2.94) makes the three formulations different problems")
    c: float = param(1.0, "MRP switching surface |sigma| = c of the costate switching (2.121)")
    nodes: int = param(20, "multiple-shooting intervals")
    direct_intervals: int = param(20, "piecewise-linear control intervals of the direct (L-BFGS) first guess")
    gradient_directions: int = param(3, "random directions of the dJ/du check")
    gradient_eps: float = param(1e-4, "finite-difference step of the dJ/du check")
    single_axis_phi_deg: list = param([100.0, 300.0], "deg: phi0, phif of the single-axis check (2.129), through 180")
    single_axis_c: list = param([1.0, 0.8, 1.5], "switching surfaces c of the single-axis check (2.130)-(2.136)")
    n_out: int = param(501, "recorded samples of the optimal trajectory")


TOL = {
    "J_rel": 1e-6,
    "attitude_rad": 1e-5,
    "H_jump": 1e-8,
    "costate_jump": 1e-8,
    "single_axis": 1e-8,
    "gradient_rel": 1e-5,
    "defect": 1e-8,
}

PAIRS = (("switching", "sigma"), ("switching", "shadow"), ("sigma", "shadow"))


def _problem(params: dict[str, Any]) -> opt.OptimalProblem:
    return opt.OptimalProblem(
        inertia=np.asarray(params["inertia"], dtype=float),
        K1=params["K1"],
        K2=params["K2"],
        K3=params["K3"],
        K4=params["K4"],
        R=params["R"],
        sigma0=params["sigma0"],
        omega0=np.deg2rad(np.asarray(params["omega0_deg"], dtype=float)),
        tf=params["tf"],
        penalty=params["penalty"],
        c=params["c"],
    )


def _solve_all(
    params: dict[str, Any],
) -> tuple[opt.OptimalProblem, Any, dict[str, opt.OptimalSolution], dict[str, float]]:
    """The direct first stage and the three formulations solved from it, with their run times."""
    problem = _problem(params)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    direct = opt.solve_direct(problem, intervals=int(params["direct_intervals"]))
    timing["direct"] = time.perf_counter() - t0
    sols: dict[str, opt.OptimalSolution] = {}
    for form in opt.FORMULATIONS:
        t0 = time.perf_counter()
        guess = (
            direct
            if problem.penalty == "g"
            else opt.solve_direct(problem, intervals=int(params["direct_intervals"]), formulation=form)
        )
        sols[form] = opt.solve(problem, form, guess=guess, nodes=int(params["nodes"]), n_out=int(params["n_out"]))
        timing[form] = time.perf_counter() - t0
    return problem, direct, sols, timing


def _measure(params: dict[str, Any], sols: dict[str, opt.OptimalSolution], timing: dict[str, float]) -> dict[str, Any]:
    """The quantities the metrics, checks and rows are made of."""
    sw = sols["switching"]
    J = {f: s.J for f, s in sols.items()}
    att_diff = {f"{a}-{b}": opt.attitude_difference(sols[a], sols[b]) for a, b in PAIRS}
    t0 = time.perf_counter()
    grad = opt.gradient_check(sw, n_directions=int(params["gradient_directions"]), eps=float(params["gradient_eps"]))
    timing["gradient_check"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    phi0, phif = np.deg2rad(np.asarray(params["single_axis_phi_deg"], dtype=float))
    single = {f"c={c:g}": opt.single_axis_errors(float(phi0), float(phif), float(c)) for c in params["single_axis_c"]}
    timing["single_axis"] = time.perf_counter() - t0
    return {
        "sw": sw,
        "J": J,
        "J_rel": max(abs(J[a] - J[b]) for a, b in PAIRS) / abs(J["switching"]),
        "att_diff": att_diff,
        "att_max": max(att_diff.values()),
        "jump_ind": opt.independent_costate_jump(sw, sols["sigma"], sols["shadow"]) if sw.switches else {},
        "jump_int": max((e.costate_jump_error for e in sw.switches), default=0.0),
        "H_jump": max((e.H_jump for e in sw.switches), default=0.0),
        "lam_norm_jump": max((e.lam_sigma_norm_jump for e in sw.switches), default=0.0),
        # principal angle, continuous through 180 deg: Phi = 4 atan|sigma| of the pure sigma solution (2.29)
        "Phi": 4.0 * np.arctan(np.linalg.norm(sols["sigma"].sigma, axis=1)),
        "t_180": opt.first_surface_crossing(sols["sigma"], 1.0),  # Phi = 180 deg (2.37)
        "grad": grad,
        "single": single,
        "single_max": max(v["max_error"] for v in single.values()),
    }


def _metrics(
    x: dict[str, Any],
    params: dict[str, Any],
    direct: Any,
    sols: dict[str, opt.OptimalSolution],
    timing: dict[str, float],
) -> dict[str, Any]:
    sw, J, Phi, grad = x["sw"], x["J"], x["Phi"], x["grad"]
    idx = np.linspace(0, sw.t.size - 1, 101).round().astype(int)
    return {
        "J": J,
        "J_max_rel_diff": x["J_rel"],
        "J_direct_first_stage": direct.J,
        "J_direct_rel_diff": abs(direct.J - J["switching"]) / J["switching"],
        "attitude_diff_rad": x["att_diff"],
        "attitude_max_diff_rad": x["att_max"],
        "switch_times": [e.t for e in sw.switches],
        "costate_jump_error_2121": x["jump_int"],
        "costate_jump_independent": x["jump_ind"],
        "lam_sigma_at_switch": [
            {
                "minus": e.z_minus[6:9].tolist(),
                "plus": e.z_plus[6:9].tolist(),
                "predicted_2121": opt.switch_costate(e.z_minus[0:3], e.z_minus[6:9]).tolist(),
            }
            for e in sw.switches
        ],
        "H_jump_2125": x["H_jump"],
        "H": {f: float(np.mean(s.H)) for f, s in sols.items()},
        "H_spread_along_trajectory": {f: float(np.ptp(s.H)) for f, s in sols.items()},
        "lam_sigma_norm_jump": x["lam_norm_jump"],
        "Phi_deg": {
            "initial": float(np.rad2deg(Phi[0])),
            "max": float(np.rad2deg(Phi.max())),
            "final": float(np.rad2deg(Phi[-1])),
            "t_180_s": x["t_180"],
        },
        "gradient_check": {
            "max_relative": grad.max_relative,
            "relative": list(grad.relative),
            "dJ_deps": list(grad.derivatives),
            "control_term_dJ_deps": list(grad.control_terms),
            "eps": float(params["gradient_eps"]),
        },
        "single_axis": x["single"],
        "single_axis_max_error": x["single_max"],
        "u": {"t": sw.t[idx].tolist(), "u": sw.u[idx].tolist()},
        "u_max_abs": np.max(np.abs(sw.u), axis=0).tolist(),
        "u_initial": sw.u[0].tolist(),
        "solver": {
            "method": "direct L-BFGS (Euler parameters, RK4) then multiple shooting with switch points (DOP853)",
            "residual": {f: s.residual for f, s in sols.items()},
            "reintegration_defect": {f: s.defect for f, s in sols.items()},
            "newton_iterations": {f: s.iterations for f, s in sols.items()},
            "shooting_intervals": {f: list(s.nodes) for f, s in sols.items()},
            "direct_iterations": direct.iterations,
        },
        "runtime_s": timing,
    }


#: What the text states (for comparison in results.json).
REFERENCE = {
    "formulations": "sigma/sigma^S, sigma and sigma^S converge to the same optimal trajectory",
    "Phi": "rotates through Phi = 180 deg",
    "costate_jump": "Lambda_sigma switches from the pure sigma to the pure sigma^S costate by (2.121)",
    "H": "continuous across the switch (Theorem 2.2, (2.125))",
    "lam_sigma_norm": "continuous on sigma^2 = 1 (Corollary 2.1)",
    "single_axis": "Lambda^S = sigma^2 Lambda (2.136)",
    "J": None,
}


def _checks(
    x: dict[str, Any], problem: opt.OptimalProblem, sols: dict[str, opt.OptimalSolution], params: dict[str, Any]
) -> list[Check]:
    sw, J, J_rel, att_max, Phi = x["sw"], x["J"], x["J_rel"], x["att_max"], x["Phi"]
    H_jump, jump_int, jump_ind, single_max, grad = x["H_jump"], x["jump_int"], x["jump_ind"], x["single_max"], x["grad"]
    lam_norm_jump = x["lam_norm_jump"]
    same_problem = problem.penalty == "g"
    note_G = "" if same_problem else " (penalty G: the formulations are different problems)"
    checks = [
        Check(
            "all three formulations converged (re-integration defect < 1e-8)",
            all(s.defect < TOL["defect"] for s in sols.values()),
            f"defects {', '.join(f'{f} {s.defect:.1e}' for f, s in sols.items())}",
        ),
        claim(
            "costs agree to 1e-6 relative" + note_G,
            J_rel < TOL["J_rel"],
            f"J = {', '.join(f'{f} {v:.12f}' for f, v in J.items())}; max rel diff {J_rel:.2e}",
            ref="2.3.5, Table 2.3",
        ),
        claim(
            "attitude histories agree to 1e-5 rad" + note_G,
            att_max < TOL["attitude_rad"],
            f"max rotation angle between formulations {att_max:.2e} rad",
            ref="2.3.5, Figs 2.9-2.10",
        ),
        claim(
            "the optimal maneuver rotates through Phi = 180 deg and switches",
            bool(Phi.max() > np.pi and sw.switches),
            f"Phi from {np.rad2deg(Phi[0]):.1f} to max {np.rad2deg(Phi.max()):.1f} deg; switches at "
            f"{[round(e.t, 4) for e in sw.switches]} s",
            ref="2.3.5, Fig 2.9",
        ),
        claim(
            "H continuous across each switch to 1e-8 (2.125)",
            bool(sw.switches) and H_jump < TOL["H_jump"],
            f"max |H+ - H-| = {H_jump:.2e}",
            ref="Theorem 2.2, (2.125)",
        ),
        claim(
            "costate jump equals (2.121) to 1e-8",
            bool(sw.switches)
            and jump_int < TOL["costate_jump"]
            and jump_ind.get("pure_pair_vs_2121", np.inf) < TOL["costate_jump"],
            f"switching solution {jump_int:.2e}; pure sigma^S vs (2.121) of pure sigma "
            f"{jump_ind.get('pure_pair_vs_2121', float('nan')):.2e}",
            ref="(2.121)",
        ),
        claim(
            "single-axis case matches (2.130)-(2.136) to 1e-8 for every c",
            single_max < TOL["single_axis"],
            f"max error {single_max:.2e} over c = {list(params['single_axis_c'])}",
            ref="(2.130)-(2.136)",
        ),
        Check(
            "dJ/du vanishes to 1e-5 relative (finite differences, Euler parameters)",
            grad.max_relative < TOL["gradient_rel"],
            f"relative directional derivatives {[f'{r:.1e}' for r in grad.relative]}",
        ),
    ]
    if problem.c == 1.0 and sw.switches:
        checks.append(
            claim(
                "|Lambda_sigma| continuous on sigma^2 = 1 (Corollary 2.1)",
                lam_norm_jump < TOL["costate_jump"],
                f"max ||Lambda+| - |Lambda-|| = {lam_norm_jump:.2e}",
                ref="Corollary 2.1",
            )
        )
    return checks


def _rows(x: dict[str, Any], problem: opt.OptimalProblem, direct: Any, timing: dict[str, float]) -> list[Row]:
    sw, J, att_max, Phi, jump_int, jump_ind = x["sw"], x["J"], x["att_max"], x["Phi"], x["jump_int"], x["jump_ind"]
    H_jump, lam_norm_jump, grad, single_max = x["H_jump"], x["lam_norm_jump"], x["grad"], x["single_max"]
    rows = [Row(f"J ({f})", v, "same for all three", "") for f, v in J.items()]
    rows += [
        Row("J direct first stage (20 PL intervals)", direct.J, None, "discretisation error of the direct stage"),
        Row("max attitude difference between formulations (rad)", att_max, "same trajectory"),
        Row(
            "Phi initial / max / final (deg)",
            [round(float(np.rad2deg(x)), 3) for x in (Phi[0], Phi.max(), Phi[-1])],
            "rotates through 180",
        ),
        Row("switch time(s) (s)", [e.t for e in sw.switches], None, f"|sigma| = {problem.c:g}"),
        Row("|Lambda+ - (2.121) Lambda-|", jump_int, "0 (2.121)"),
        Row(
            "pure sigma^S costate vs (2.121) of pure sigma at t1", jump_ind.get("pure_pair_vs_2121"), "0 (Fig 2.10 ii)"
        ),
        Row("|H+ - H-| at the switch", H_jump, "0 (2.125)"),
        Row("||Lambda+| - |Lambda-|| at the switch", lam_norm_jump, "0 (Corollary 2.1)"),
        Row("max relative dJ/d eps (gradient check)", grad.max_relative, "0 (optimality)"),
        Row("single-axis max error vs (2.130)-(2.136)", single_max, "0 (2.136)"),
        Row("runtime (s)", timing["total"], None),
    ]
    return rows


def _runs(x: dict[str, Any], sols: dict[str, opt.OptimalSolution]) -> dict[str, Trajectory]:
    """The switching solution's motion (the main run) and each formulation's attitude, costate and H."""
    sw = x["sw"]
    main = Trajectory.of(
        "optimal",
        sw.t,
        Phi=x["Phi"],
        Phi_short=att.principal_angle(att.quat_from_mrp(sw.sigma)),
        omega=sw.omega,
        omega_norm=np.linalg.norm(sw.omega, axis=1),
        u=sw.u,
        lambda_omega=sw.lam_omega,
    )
    runs = {f: Trajectory.of(f, s.t, sigma=s.sigma, costate=s.lam_sigma, H=s.H) for f, s in sols.items()}
    return {"optimal": main, **runs}


def run(params: dict[str, Any], ctx: Context) -> StudyResult:
    """mrp-optimal: the three formulations solved, compared and checked against (2.121)-(2.136)."""
    t_start = time.perf_counter()
    problem, direct, sols, timing = _solve_all(params)
    x = _measure(params, sols, timing)
    timing["total"] = time.perf_counter() - t_start
    metrics = _metrics(x, params, direct, sols, timing)
    return StudyResult(
        metrics,
        REFERENCE,
        _checks(x, problem, sols, params),
        _runs(x, sols),
        _rows(x, problem, direct, timing),
        main="optimal",
    )


# ----------------------------------------------------------------------------- figures
# The dissertation's figures this module's studies redraw: panels name the recorded signals
# (runs and signals as (run, signal) pairs; see viz.figures.Panel).
FIGURES_MRP_OPTIMAL: tuple[FigureSpec, ...] = (
    FigureSpec(
        "2.9",
        "Optimal Results for All Three Cases",
        (
            Panel(
                "principal angle Phi and |omega|",
                (("*", "Phi"),),
                "Phi (deg)",
                "deg",
                right=(("*", "omega"),),
                right_transform="norm",
                right_label="|omega| (rad/s)",
            ),
            Panel("optimal control torque u", (("*", "u"),), "u (N m)"),
        ),
    ),
    FigureSpec(
        "2.10",
        "Three-Dimensional Illustration of sigma and Lambda_sigma for All Three Cases",
        (
            Panel("MRP sigma", (("*", "sigma"),), kind="3d"),
            Panel("costate Lambda_sigma", (("*", "costate"),), kind="3d"),
        ),
    ),
)


STUDY = register(
    Study(
        name="mrp-optimal",
        quick={"nodes": 10},
        ref="2.3.5, Table 2.3, Figs 2.9-2.10",
        summary="MRP optimal control, costate switching (2.121): sigma/sigma^S, sigma and sigma^S agree",
        params=Params(),
        run=run,
        figures=FIGURES_MRP_OPTIMAL,
    )
)
