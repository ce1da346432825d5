"""mrp-saturated: Saturated MRP Feedback Control Law Simulation (2.3.4.2, Fig 2.6) on MuJoCo.

Table 2.1's tumbling body under the saturated law (2.88) with u_max = 1 N m per axis: it tumbles several times
before it comes to rest, the controls are mostly saturated for the first ~100 s, and V-dot > 0 while the body
rotates toward 180 deg. The loop and its independent integration are :mod:`eqv.lab.mrp_feedback`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv.lab.mrp_feedback import Loop, Table21Params, batched, compare_independent
from eqv.lab.studies.registry import Check, Row, Study, StudyResult, claim, param, register, single_run
from eqv.metrics import shadow_switch_count
from eqv.sim import Trajectory
from viz.figures import FigureSpec, Panel


@dataclass(frozen=True)
class Params(Table21Params):
    """mrp-saturated's parameters: Table 2.1, the saturation of Fig 2.6, and the RK4 step and run (ours)."""

    u_max: float = param(1.0, "N m: control saturation per axis of (2.88)", dissertation=1.0)
    dt: float = param(0.01, "s: fixed RK4 step")
    t_final: float = param(800.0, "s: simulated time")
    record_every: int = param(10, "steps between recorded states")
    independent_tolerance: float = param(
        1e-6, "rad, rad/s: agreement asked of MuJoCo against the independent integration"
    )


def toward_180(t: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Per sample: the body rotates toward the upside-down orientation (Phi -> 180 deg), i.e. the norm of the
    short-set MRP (tan(Phi/4)) increases, by a central difference of the recorded sigma; False at a sample next to
    a shadow switch (where the difference straddles the jump of |sigma| from 1 to 1)."""
    n = np.linalg.norm(sigma, axis=1)
    out = np.zeros(len(t), dtype=bool)
    d = (n[2:] - n[:-2]) / (t[2:] - t[:-2])
    jump = np.abs(sigma[2:] - sigma[:-2]).max(axis=1) > 0.5  # a switch sends sigma to -sigma
    out[1:-1] = (d > 0) & ~jump
    return out


def _saturated_metrics(params: dict[str, Any], loop: Loop) -> tuple[dict[str, Any], float]:
    """Tumbles, saturation over the first 100 s, the time with V-dot > 0 and where the body turns then, rest;
    and the final |sigma| + |omega|."""
    arrays, ind = loop
    t, sigma, omega, u, Vdot = (arrays[k] for k in ("t", "sigma", "omega", "u", "Vdot"))
    sat_axes = np.abs(u) >= float(params["u_max"]) * (1 - 1e-12)
    sat = np.any(sat_axes, axis=1)
    first_100 = t <= 100.0
    err = np.linalg.norm(sigma, axis=1) + np.linalg.norm(omega, axis=1)
    above = np.where(err >= 1e-3)[0]
    pos = Vdot > 0
    toward = toward_180(t, sigma)
    metrics = {
        "tumbles": shadow_switch_count(sigma),  # each tumble passes 180 deg once
        "time_control_leaves_saturation_s": float(t[np.where(sat)[0][-1]]) if sat.any() else 0.0,
        "fraction_saturated_first_100s": float(np.mean(sat[first_100])),
        "fraction_all_three_saturated_first_100s": float(np.mean(np.all(sat_axes, axis=1)[first_100])),
        "fraction_each_axis_saturated_first_100s": [float(f) for f in np.mean(sat_axes[first_100], axis=0)],
        "fraction_Vdot_positive_time_rotating_toward_180deg": float(np.mean(toward[pos]))
        if pos.any()
        else float("nan"),
        "time_with_Vdot_positive_s": float(np.sum(pos[:-1]) * float(t[1] - t[0])),
        "time_error_below_1e-3_s": float(t[above[-1] + 1]) if len(above) and above[-1] + 1 < len(t) else float("nan"),
        "final_sigma_norm": float(np.linalg.norm(sigma[-1])),
        "final_omega_norm": float(np.linalg.norm(omega[-1])),
        "max_abs_u": float(np.abs(u).max()),
        "independent_switch_times_s": ind["switch_times"].tolist(),
        **compare_independent(arrays, ind),
    }
    return metrics, float(err[-1])


def _saturated_checks(m: dict[str, Any], final_error: float, params: dict[str, Any]) -> list[Check]:
    u_max, tol_ind = float(params["u_max"]), float(params["independent_tolerance"])
    t_rest, n_tumbles, t_vdot_pos = m["time_error_below_1e-3_s"], m["tumbles"], m["time_with_Vdot_positive_s"]
    vdot_toward, all_100 = (
        m["fraction_Vdot_positive_time_rotating_toward_180deg"],
        m["fraction_all_three_saturated_first_100s"],
    )
    return [
        Check(
            "|u_i| <= u_max throughout",
            bool(m["max_abs_u"] <= u_max * (1 + 1e-12)),
            f"max |u_i| = {m['max_abs_u']:.12g} N m",
        ),
        claim(
            "comes to rest: |sigma| + |omega| < 1e-3 within the run",
            bool(np.isfinite(t_rest)),
            f"below 1e-3 from t = {t_rest:.1f} s; final {final_error:.2e}",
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
            m["max_attitude_difference_rad"] <= tol_ind and m["max_omega_difference"] <= tol_ind,
            f"attitude {m['max_attitude_difference_rad']:.2e} rad, omega {m['max_omega_difference']:.2e} rad/s",
        ),
        claim(
            "controls mostly saturated for the first ~100 s",
            all_100 > 0.5,
            f"all three controls saturated for {100 * all_100:.0f} % of the first 100 s (at least one: "
            f"{100 * m['fraction_saturated_first_100s']:.0f} %; each axis: "
            + ", ".join(f"{100 * f:.0f} %" for f in m["fraction_each_axis_saturated_first_100s"])
            + f"); the last saturated sample at {m['time_control_leaves_saturation_s']} s",
            ref="2.3.4.2, Fig 2.6(iii)",
        ),
    ]


def _saturated_rows(m: dict[str, Any]) -> list[Row]:
    return [
        Row("tumbles before rest", m["tumbles"], "about five"),
        Row("control leaves saturation (s)", m["time_control_leaves_saturation_s"], "~100"),
        Row("fraction of first 100 s all three saturated", m["fraction_all_three_saturated_first_100s"], "mostly"),
        Row("fraction of first 100 s at least one saturated", m["fraction_saturated_first_100s"], None),
        Row(
            "fraction of Vdot > 0 time rotating toward 180 deg",
            m["fraction_Vdot_positive_time_rotating_toward_180deg"],
            "all (while rotating toward 180 deg)",
        ),
        Row("time with Vdot > 0 (s)", m["time_with_Vdot_positive_s"], "> 0 (intervals)"),
        Row("|sigma| + |omega| < 1e-3 from (s)", m["time_error_below_1e-3_s"], None),
        Row("max |MuJoCo - independent| attitude (rad)", m["max_attitude_difference_rad"], None),
    ]


#: 2.3.4.2's statements about Fig 2.6.
SATURATED_REFERENCE: dict[str, Any] = {
    "tumbles": "about five",
    "saturated": "controls mostly saturated for the first ~100 s",
    "Vdot_positive": "intervals with Vdot > 0 while rotating toward 180 deg",
    "fraction_Vdot_positive_time_rotating_toward_180deg": "all (Vdot > 0 while rotating toward 180 deg)",
    "comes_to_rest": True,
}


def saturated_result(params: dict[str, Any], loop: Loop) -> StudyResult:
    """mrp-saturated: the saturated law (2.88) with u_max = 1 N m per axis (Fig 2.6)."""
    arrays, ind = loop
    metrics, final_error = _saturated_metrics(params, loop)
    checks = _saturated_checks(metrics, final_error, params)
    runs = {
        "mujoco": Trajectory.of("mujoco", **arrays),
        "ind": Trajectory.of("ind", arrays["t"], sigma=ind["sigma"], omega=ind["omega"]),
    }
    return StudyResult(metrics, dict(SATURATED_REFERENCE), checks, runs, _saturated_rows(metrics), main="mujoco")


FIGURES_MRP_SATURATED: tuple[FigureSpec, ...] = (
    FigureSpec(
        "2.6",
        "Saturated MRP Feedback Control Law Simulation",
        (
            Panel("MRP attitude sigma", (("mujoco", "sigma"),), "sigma"),
            Panel("body angular velocity omega", (("mujoco", "omega"),), "omega (rad/s)"),
            Panel("control torque u (saturated)", (("mujoco", "u"),), "u (N m)"),
            Panel(
                "sigma, first 120 s; grey: Vdot > 0",
                (("mujoco", "sigma"),),
                "sigma",
                xmax=120.0,
                shade=("mujoco", "Vdot"),
            ),
        ),
    ),
)
run_saturated_batch = batched(saturated_result)
run_saturated = single_run(run_saturated_batch)

register(
    Study(
        name="mrp-saturated",
        cost=5.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 40.0},
        ref="2.3.4.2, Fig 2.6",
        summary="saturated MRP law (2.88), u_max = 1 N m: tumbles, saturation, Vdot > 0 intervals",
        params=Params(),
        run=run_saturated,
        run_batch=run_saturated_batch,
        batch_over=("sigma0", "omega0"),
        figures=FIGURES_MRP_SATURATED,
    )
)
