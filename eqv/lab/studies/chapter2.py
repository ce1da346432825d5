"""Chapter II studies: MRP feedback of a tumbling rigid body (2.3.4.1, 2.3.4.2) on MuJoCo.

Both studies run the same loop: the free-floating ``rigid_body`` model in MuJoCo (RK4), the MRP
attitude sigma taken from MuJoCo's quaternion as the short set (|sigma| <= 1, so the shadow switch
happens at |sigma| = 1), and the law evaluated at every Runge-Kutta stage. Inside each study the
same closed loop is integrated independently (Euler's equations (2.59) with the MRP kinematics
(2.41), switching to the shadow set (2.36) at |sigma| = 1 by a terminal event, scipy ``solve_ivp``
with rtol 1e-10) and compared with MuJoCo's trajectory.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from controllers.mrp import (
    MRPRegulator,
    SaturatedMRP,
    linear_design,
    mrp_lyapunov,
    mrp_lyapunov_rate,
    mrp_regulator,
    mrp_saturated,
)
from eqv import attitude as att
from eqv.lab.studies.registry import (
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim,
    register,
    results_per_run,
    simulate_runs,
    single_run,
)
from eqv.laws import RigidBodyLoop
from eqv.metrics import measure_decay, shadow_switch_count
from eqv.reference import rigid_body_mrp
from eqv.system import System
from viz.figures import FigureSpec, Panel

Law = Callable[[np.ndarray, np.ndarray], np.ndarray]

TABLE_2_1: dict[str, Any] = {
    "inertia": [140.0, 100.0, 80.0],
    "sigma0": [0.6, -0.4, 0.2],
    "omega0": [0.7, 0.2, -0.15],
    "P": [18.67, 2.67, 10.67],
    "K": 7.11,
}


def _laws(params: dict[str, Any]) -> tuple[Any, Law]:
    """The study's law for the MuJoCo loop (with located kinks if it has any) and as a plain function."""
    K, P = float(params["K"]), np.asarray(params["P"], float)
    if "u_max" in params:
        u_max = float(params["u_max"])
        return SaturatedMRP(K=K, P=P, u_max=u_max), lambda s, w: mrp_saturated(s, w, K=K, P=P, u_max=u_max)
    return MRPRegulator(K=K, P=P), lambda s, w: mrp_regulator(s, w, K=K, P=P)


def _inertia(params: dict[str, Any]) -> np.ndarray:
    I = params["inertia"]
    return np.diag(np.asarray(I, float)) if np.ndim(I) == 1 else np.asarray(I, float)


Loop = tuple[dict[str, np.ndarray], dict[str, np.ndarray]]


def _run_loops(runs: list[dict[str, Any]], ctx: Context) -> list[Loop | Exception]:
    """The MuJoCo closed loops of runs that differ only in their initial state (``sigma0``, ``omega0``),
    in one batch, each with its independent integration: (recorded arrays, independent solution) per
    run, or the exception that ended that run."""
    p0 = runs[0]
    I = _inertia(p0)
    systems = [
        System("rigid_body", inertia=p["inertia"], sigma0=p["sigma0"], omega0=p["omega0"], timestep=p["dt"])
        for p in runs
    ]
    states = [s.initial_state() for s in systems]
    law, plain = _laws(p0)
    K = float(p0["K"])

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, data: Any) -> dict[str, Any]:
        s, w, u = att.mrp_from_quat(q[:, 3:7]), v[:, 3:6], tau[:, 3:6]
        return {
            "sigma": s,
            "omega": w,
            "u": u,
            "quat": q[:, 3:7],
            "V": mrp_lyapunov(s, w, K=K, inertia=I),
            "Vdot": mrp_lyapunov_rate(s, w, u, K=K),
            "Phi": att.principal_angle(q[:, 3:7]),
        }

    runs_out = simulate_runs(
        systems[0],
        RigidBodyLoop(systems[0], law),
        np.array([q for q, _ in states]),
        np.array([v for _, v in states]),
        p0,
        ctx,
        signals=signals,
        keys=("sigma", "omega", "u", "V", "Vdot", "Phi", "quat"),
    )
    out: list[Loop | Exception] = []
    for p, res in zip(runs, runs_out):
        if isinstance(res, Exception):
            out.append(res)
            continue
        arrays, traj = res
        sigma0, omega0 = np.asarray(p["sigma0"], float), np.asarray(p["omega0"], float)
        out.append((arrays, rigid_body_mrp(I, plain, sigma0, omega0, traj.t)))
    return out


def _batched(result: Callable[[dict[str, Any], Loop], StudyResult]) -> Callable[..., list[StudyResult | Exception]]:
    """A study's batched run from its result function: the loops of the runs together, then each run's result."""

    def run_batch(runs: list[dict[str, Any]], ctx: Context) -> list[StudyResult | Exception]:
        return results_per_run(runs, _run_loops(runs, ctx), result)

    return run_batch


def _compare(arrays: dict[str, np.ndarray], ind: dict[str, np.ndarray]) -> dict[str, float]:
    q_ind = att.quat_from_mrp(ind["sigma"])
    ang = att.attitude_error_angle(arrays["quat"], q_ind)
    return {
        "max_attitude_difference_rad": float(np.max(ang)),
        "max_omega_difference": float(np.max(np.linalg.norm(arrays["omega"] - ind["omega"], axis=1))),
    }


def _unmeasured(values: Any) -> str:
    if np.all(np.isfinite(values)):
        return ""
    return " (not evaluable: the run ends before the near-linear regime has two extrema on every axis; raise t_final)"


def _pct(a: float, b: float) -> float:
    return 100.0 * (a - b) / b


def tumble_result(params: dict[str, Any], loop: Loop) -> StudyResult:
    """mrp-tumble: decay times and damped frequencies of (2.71) vs the linear design (Table 2.2)."""
    arrays, ind = loop
    t, sigma, omega = arrays["t"], arrays["sigma"], arrays["omega"]
    lin = linear_design(np.asarray(params["inertia"], float), K=float(params["K"]), P=np.asarray(params["P"], float))
    big = np.where(np.linalg.norm(sigma, axis=1) > 0.2)[0]
    start = float(t[big[-1]]) if len(big) else 0.0
    meas = measure_decay(t, sigma, omega, start=start)
    cmp = _compare(arrays, ind)
    n_sw = shadow_switch_count(sigma)
    ref: dict[str, Any] = {
        "T_measured": [14.71, 76.92, 14.71],
        "T_predicted": [15.00, 75.00, 15.00],
        "omega_d_measured": [0.0938, 0.1326, 0.1343],
        "omega_d_predicted": [0.0909, 0.1326, 0.1333],
        "tumbles_through_180deg": True,
    }
    dev_T = [_pct(a, b) for a, b in zip(meas["T"], lin.T)]
    dev_w = [_pct(a, b) for a, b in zip(meas["omega_d"], lin.omega_d)]
    metrics = {
        "T_measured": meas["T"],
        "T_predicted": lin.T.tolist(),
        "T_percent_difference": dev_T,
        "T_eps_fit": meas["T_eps"],
        "omega_d_measured": meas["omega_d"],
        "omega_d_predicted": lin.omega_d.tolist(),
        "omega_d_percent_difference": dev_w,
        "omega_n_predicted": lin.omega_n.tolist(),
        "zeta_predicted": lin.zeta.tolist(),
        "fit_window_start_s": start,
        "extrema_used": meas["n_extrema"],
        "shadow_switches": n_sw,
        "independent_switch_times_s": ind["switch_times"].tolist(),
        "max_principal_angle_deg": float(np.degrees(arrays["Phi"].max())),
        "max_abs_u": float(np.abs(arrays["u"]).max()),
        **cmp,
    }
    checks = [
        claim(
            "decay times within 4 % of the linear prediction",
            None if not np.all(np.isfinite(dev_T)) else bool(np.all(np.abs(dev_T) <= 4.0)),
            f"percent differences {np.round(dev_T, 2).tolist()}" + _unmeasured(dev_T),
            ref="2.3.4.1, Table 2.2",
        ),
        claim(
            "damped frequencies within 4 % of the linear prediction",
            None if not np.all(np.isfinite(dev_w)) else bool(np.all(np.abs(dev_w) <= 4.0)),
            f"percent differences {np.round(dev_w, 2).tolist()}" + _unmeasured(dev_w),
            ref="2.3.4.1, Table 2.2",
        ),
        claim(
            "tumbles through 180 deg and switches to the shadow set",
            n_sw >= 1,
            f"{n_sw} switch(es); max principal angle {metrics['max_principal_angle_deg']:.2f} deg",
            ref="2.3.4.1, Fig 2.5",
        ),
        Check(
            "MuJoCo agrees with the independent integration to 1e-6",
            cmp["max_attitude_difference_rad"] <= 1e-6 and cmp["max_omega_difference"] <= 1e-6,
            f"attitude {cmp['max_attitude_difference_rad']:.2e} rad, omega {cmp['max_omega_difference']:.2e} rad/s",
        ),
    ]
    rows = []
    for i in range(3):
        rows.append(Row(f"T_{i + 1} measured (s)", meas["T"][i], ref["T_measured"][i], f"prediction {lin.T[i]:.3f}"))
    for i in range(3):
        rows.append(
            Row(
                f"w_d{i + 1} measured (rad/s)",
                meas["omega_d"][i],
                ref["omega_d_measured"][i],
                f"prediction {lin.omega_d[i]:.4f}",
            )
        )
    rows += [
        Row("shadow switches", n_sw, ">= 1 (tumble through 180 deg)"),
        Row("max |MuJoCo - independent| attitude (rad)", cmp["max_attitude_difference_rad"], None),
        Row("max |MuJoCo - independent| omega (rad/s)", cmp["max_omega_difference"], None),
    ]
    traj = {k: v for k, v in arrays.items()}
    traj["eps"] = np.sqrt(sigma**2 + omega**2)
    traj["ind_sigma"], traj["ind_omega"] = ind["sigma"], ind["omega"]
    return StudyResult(metrics, ref, checks, traj, rows)


def _toward_180(t: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Per sample: the body rotates toward the upside-down orientation (Phi -> 180 deg), i.e. the norm of the
    short-set MRP (tan(Phi/4)) increases, by a central difference of the recorded sigma; False at a sample next to
    a shadow switch (where the difference straddles the jump of |sigma| from 1 to 1)."""
    n = np.linalg.norm(sigma, axis=1)
    out = np.zeros(len(t), dtype=bool)
    d = (n[2:] - n[:-2]) / (t[2:] - t[:-2])
    jump = np.abs(sigma[2:] - sigma[:-2]).max(axis=1) > 0.5  # a switch sends sigma to -sigma
    out[1:-1] = (d > 0) & ~jump
    return out


def saturated_result(params: dict[str, Any], loop: Loop) -> StudyResult:
    """mrp-saturated: the saturated law (2.88) with u_max = 1 N m per axis (Fig 2.6)."""
    arrays, ind = loop
    t, sigma, omega, u, Vdot = (arrays[k] for k in ("t", "sigma", "omega", "u", "Vdot"))
    u_max = float(params["u_max"])
    dt_rec = float(t[1] - t[0])
    sat_axes = np.abs(u) >= u_max * (1 - 1e-12)
    sat = np.any(sat_axes, axis=1)
    first_100 = t <= 100.0
    t_sat_end = float(t[np.where(sat)[0][-1]]) if sat.any() else 0.0
    err = np.linalg.norm(sigma, axis=1) + np.linalg.norm(omega, axis=1)
    above = np.where(err >= 1e-3)[0]
    t_rest = float(t[above[-1] + 1]) if len(above) and above[-1] + 1 < len(t) else float("nan")
    pos = Vdot > 0
    t_vdot_pos = float(np.sum(pos[:-1]) * dt_rec)
    n_tumbles = shadow_switch_count(sigma)  # each tumble passes 180 deg once
    sat_fraction_100 = float(np.mean(sat[first_100]))
    all_fraction_100 = float(np.mean(np.all(sat_axes, axis=1)[first_100]))
    axis_fraction_100 = [float(f) for f in np.mean(sat_axes[first_100], axis=0)]
    toward = _toward_180(t, sigma)
    vdot_toward = float(np.mean(toward[pos])) if pos.any() else float("nan")
    cmp = _compare(arrays, ind)
    metrics = {
        "tumbles": n_tumbles,
        "time_control_leaves_saturation_s": t_sat_end,
        "fraction_saturated_first_100s": sat_fraction_100,
        "fraction_all_three_saturated_first_100s": all_fraction_100,
        "fraction_each_axis_saturated_first_100s": axis_fraction_100,
        "fraction_Vdot_positive_time_rotating_toward_180deg": vdot_toward,
        "time_with_Vdot_positive_s": t_vdot_pos,
        "time_error_below_1e-3_s": t_rest,
        "final_sigma_norm": float(np.linalg.norm(sigma[-1])),
        "final_omega_norm": float(np.linalg.norm(omega[-1])),
        "max_abs_u": float(np.abs(u).max()),
        "independent_switch_times_s": ind["switch_times"].tolist(),
        **cmp,
    }
    ref = {
        "tumbles": "about five",
        "saturated": "controls mostly saturated for the first ~100 s",
        "Vdot_positive": "intervals with Vdot > 0 while rotating toward 180 deg",
        "fraction_Vdot_positive_time_rotating_toward_180deg": "all (Vdot > 0 while rotating toward 180 deg)",
        "comes_to_rest": True,
    }
    tol_ind = float(params["independent_tolerance"])
    checks = [
        Check(
            "|u_i| <= u_max throughout",
            bool(np.abs(u).max() <= u_max * (1 + 1e-12)),
            f"max |u_i| = {np.abs(u).max():.12g} N m",
        ),
        claim(
            "comes to rest: |sigma| + |omega| < 1e-3 within the run",
            bool(np.isfinite(t_rest)),
            f"below 1e-3 from t = {t_rest:.1f} s; final {err[-1]:.2e}",
            ref="2.3.4.2, Fig 2.6",
        ),
        claim(
            "tumbles several times before rest (dissertation: about five)",
            3 <= n_tumbles <= 7,
            f"{n_tumbles} tumbles through 180 deg (shadow switches)",
            ref="2.3.4.2, Fig 2.6",
        ),
        claim(
            "Vdot > 0 while rotating toward 180 deg",
            t_vdot_pos > 0 and vdot_toward > 0.9,
            f"total {t_vdot_pos:.1f} s with Vdot > 0, of which {100 * vdot_toward:.1f} % with |sigma| increasing "
            "(a central difference of the recorded short-set MRP, away from shadow switches: Phi growing toward "
            "180 deg); needs > 90 %",
            ref="2.3.4.2, Fig 2.6(iv)",
        ),
        Check(
            f"MuJoCo agrees with the independent integration to {tol_ind:g}",
            cmp["max_attitude_difference_rad"] <= tol_ind and cmp["max_omega_difference"] <= tol_ind,
            f"attitude {cmp['max_attitude_difference_rad']:.2e} rad, omega {cmp['max_omega_difference']:.2e} rad/s",
        ),
        claim(
            "controls mostly saturated for the first ~100 s",
            all_fraction_100 > 0.5,
            f"all three controls saturated for {100 * all_fraction_100:.0f} % of the first 100 s (at least one: "
            f"{100 * sat_fraction_100:.0f} %; each axis: "
            + ", ".join(f"{100 * f:.0f} %" for f in axis_fraction_100)
            + f"); the last saturated sample at {t_sat_end} s",
            ref="2.3.4.2, Fig 2.6(iii)",
        ),
    ]
    rows = [
        Row("tumbles before rest", n_tumbles, "about five"),
        Row("control leaves saturation (s)", t_sat_end, "~100"),
        Row("fraction of first 100 s all three saturated", all_fraction_100, "mostly"),
        Row("fraction of first 100 s at least one saturated", sat_fraction_100, None),
        Row("fraction of Vdot > 0 time rotating toward 180 deg", vdot_toward, "all (while rotating toward 180 deg)"),
        Row("time with Vdot > 0 (s)", t_vdot_pos, "> 0 (intervals)"),
        Row("|sigma| + |omega| < 1e-3 from (s)", t_rest, None),
        Row("max |MuJoCo - independent| attitude (rad)", cmp["max_attitude_difference_rad"], None),
    ]
    traj = dict(arrays)
    traj["ind_sigma"], traj["ind_omega"] = ind["sigma"], ind["omega"]
    return StudyResult(metrics, ref, checks, traj, rows)


# ----------------------------------------------------------------------------- figures
# The dissertation's figures this module's studies redraw: panels name the recorded signals
# (a run's signals are ``<run>_<name>`` in the study's trajectory; see viz.figures.Panel).
FIGURES_MRP_TUMBLE: tuple[FigureSpec, ...] = (
    FigureSpec(
        "2.5",
        "MRP Feedback Control Law Simulation Without Control Constraints",
        (
            Panel("MRP attitude sigma", ("sigma", "ind_sigma"), "sigma"),
            Panel("body angular velocity omega", ("omega", "ind_omega"), "omega (rad/s)"),
            Panel("control torque u", ("u",), "u (N m)"),
            Panel("state error ln eps_i (2.84)", ("eps",), "ln eps_i", "ln"),
        ),
    ),
)
run_tumble_batch = _batched(tumble_result)
run_tumble = single_run(run_tumble_batch)
run_saturated_batch = _batched(saturated_result)
run_saturated = single_run(run_saturated_batch)

FIGURES_MRP_SATURATED: tuple[FigureSpec, ...] = (
    FigureSpec(
        "2.6",
        "Saturated MRP Feedback Control Law Simulation",
        (
            Panel("MRP attitude sigma", ("sigma",), "sigma"),
            Panel("body angular velocity omega", ("omega",), "omega (rad/s)"),
            Panel("control torque u (saturated)", ("u",), "u (N m)"),
            Panel("sigma, first 120 s; grey: Vdot > 0", ("sigma",), "sigma", xmax=120.0, shade="Vdot"),
        ),
    ),
)


register(
    Study(
        name="mrp-tumble",
        quick={"t_final": 40.0},
        ref="2.3.4.1, Table 2.1, Fig 2.5, Table 2.2",
        summary="MRP regulator (2.71) stops a tumbling body; decay times/frequencies vs the linear design",
        params={**TABLE_2_1, "dt": 0.01, "t_final": 300.0, "record_every": 10},
        run=run_tumble,
        run_batch=run_tumble_batch,
        batch_over=("sigma0", "omega0"),
        figures=FIGURES_MRP_TUMBLE,
    )
)

register(
    Study(
        name="mrp-saturated",
        cost=5.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 40.0},
        ref="2.3.4.2, Fig 2.6",
        summary="saturated MRP law (2.88), u_max = 1 N m: tumbles, saturation, Vdot > 0 intervals",
        params={
            **TABLE_2_1,
            "u_max": 1.0,
            "dt": 0.01,
            "t_final": 800.0,
            "record_every": 10,
            "independent_tolerance": 1e-6,
        },
        run=run_saturated,
        run_batch=run_saturated_batch,
        batch_over=("sigma0", "omega0"),
        figures=FIGURES_MRP_SATURATED,
    )
)
