"""mrp-tumble: MRP Feedback Control Law Simulation Without Control Constraints (2.3.4.1, Table 2.1, Fig 2.5,
Table 2.2) on MuJoCo.

The MRP regulator (2.71) stops a body tumbling through 180 deg (the MRP switches to its shadow set); the decay
times and damped frequencies of the near-linear regime are measured and compared with the linear design
(2.78)-(2.83) and Table 2.2. The loop and its independent integration are :mod:`eqv.lab.mrp_feedback`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.mrp import linear_design
from eqv.lab.mrp_feedback import Loop, Table21Params, batched, compare_independent, pct, unmeasured
from eqv.lab.studies.registry import Check, Row, Study, StudyResult, claim, param, register, single_run
from eqv.metrics import measure_decay, shadow_switch_count
from eqv.sim import Trajectory
from viz.figures import FigureSpec, Panel, of_runs


@dataclass(frozen=True)
class Params(Table21Params):
    """mrp-tumble's parameters: Table 2.1, and the RK4 step and run (ours)."""

    dt: float = param(0.01, "s: fixed RK4 step")
    t_final: float = param(300.0, "s: simulated time")
    record_every: int = param(10, "steps between recorded states")


#: Table 2.2 and 2.3.4.1: the dissertation's measured and predicted decay times and damped frequencies.
TUMBLE_REFERENCE: dict[str, Any] = {
    "T_measured": [14.71, 76.92, 14.71],
    "T_predicted": [15.00, 75.00, 15.00],
    "omega_d_measured": [0.0938, 0.1326, 0.1343],
    "omega_d_predicted": [0.0909, 0.1326, 0.1333],
    "tumbles_through_180deg": True,
}


def _tumble_metrics(params: dict[str, Any], loop: Loop) -> dict[str, Any]:
    """Decay times and damped frequencies fitted after |sigma| last exceeds 0.2, against the linear design."""
    arrays, ind = loop
    t, sigma, omega = arrays["t"], arrays["sigma"], arrays["omega"]
    lin = linear_design(np.asarray(params["inertia"], float), K=float(params["K"]), P=np.asarray(params["P"], float))
    big = np.where(np.linalg.norm(sigma, axis=1) > 0.2)[0]
    start = float(t[big[-1]]) if len(big) else 0.0
    meas = measure_decay(t, sigma, omega, start=start)
    return {
        "T_measured": meas["T"],
        "T_predicted": lin.T.tolist(),
        "T_percent_difference": [pct(a, b) for a, b in zip(meas["T"], lin.T)],
        "T_eps_fit": meas["T_eps"],
        "omega_d_measured": meas["omega_d"],
        "omega_d_predicted": lin.omega_d.tolist(),
        "omega_d_percent_difference": [pct(a, b) for a, b in zip(meas["omega_d"], lin.omega_d)],
        "omega_n_predicted": lin.omega_n.tolist(),
        "zeta_predicted": lin.zeta.tolist(),
        "fit_window_start_s": start,
        "extrema_used": meas["n_extrema"],
        "shadow_switches": shadow_switch_count(sigma),
        "independent_switch_times_s": ind["switch_times"].tolist(),
        "max_principal_angle_deg": float(np.degrees(arrays["Phi"].max())),
        "max_abs_u": float(np.abs(arrays["u"]).max()),
        **compare_independent(arrays, ind),
    }


def _tumble_checks(m: dict[str, Any]) -> list[Check]:
    dev_T, dev_w, n_sw = m["T_percent_difference"], m["omega_d_percent_difference"], m["shadow_switches"]
    return [
        claim(
            "decay times within 4 % of the linear prediction",
            None if not np.all(np.isfinite(dev_T)) else bool(np.all(np.abs(dev_T) <= 4.0)),
            f"percent differences {np.round(dev_T, 2).tolist()}" + unmeasured(dev_T),
            ref="2.3.4.1, Table 2.2",
        ),
        claim(
            "damped frequencies within 4 % of the linear prediction",
            None if not np.all(np.isfinite(dev_w)) else bool(np.all(np.abs(dev_w) <= 4.0)),
            f"percent differences {np.round(dev_w, 2).tolist()}" + unmeasured(dev_w),
            ref="2.3.4.1, Table 2.2",
        ),
        claim(
            "tumbles through 180 deg and switches to the shadow set",
            n_sw >= 1,
            f"{n_sw} switch(es); max principal angle {m['max_principal_angle_deg']:.2f} deg",
            ref="2.3.4.1, Fig 2.5",
        ),
        Check(
            "MuJoCo agrees with the independent integration to 1e-6",
            m["max_attitude_difference_rad"] <= 1e-6 and m["max_omega_difference"] <= 1e-6,
            f"attitude {m['max_attitude_difference_rad']:.2e} rad, omega {m['max_omega_difference']:.2e} rad/s",
        ),
    ]


def _tumble_rows(m: dict[str, Any]) -> list[Row]:
    ref = TUMBLE_REFERENCE
    T, w = m["T_measured"], m["omega_d_measured"]
    rows = [
        Row(f"T_{i + 1} measured (s)", T[i], ref["T_measured"][i], f"prediction {m['T_predicted'][i]:.3f}")
        for i in range(3)
    ]
    rows += [
        Row(
            f"w_d{i + 1} measured (rad/s)",
            w[i],
            ref["omega_d_measured"][i],
            f"prediction {m['omega_d_predicted'][i]:.4f}",
        )
        for i in range(3)
    ]
    return rows + [
        Row("shadow switches", m["shadow_switches"], ">= 1 (tumble through 180 deg)"),
        Row("max |MuJoCo - independent| attitude (rad)", m["max_attitude_difference_rad"], None),
        Row("max |MuJoCo - independent| omega (rad/s)", m["max_omega_difference"], None),
    ]


def tumble_result(params: dict[str, Any], loop: Loop) -> StudyResult:
    """mrp-tumble: decay times and damped frequencies of (2.71) vs the linear design (Table 2.2)."""
    arrays, ind = loop
    metrics = _tumble_metrics(params, loop)
    eps = np.sqrt(arrays["sigma"] ** 2 + arrays["omega"] ** 2)  # (2.84)
    runs = {
        "mujoco": Trajectory.of("mujoco", **arrays, eps=eps),
        "ind": Trajectory.of("ind", arrays["t"], sigma=ind["sigma"], omega=ind["omega"]),
    }
    return StudyResult(
        metrics, dict(TUMBLE_REFERENCE), _tumble_checks(metrics), runs, _tumble_rows(metrics), main="mujoco"
    )


FIGURES_MRP_TUMBLE: tuple[FigureSpec, ...] = (
    FigureSpec(
        "2.5",
        "MRP Feedback Control Law Simulation Without Control Constraints",
        (
            Panel("MRP attitude sigma", of_runs("sigma", "mujoco", "ind"), "sigma"),
            Panel("body angular velocity omega", of_runs("omega", "mujoco", "ind"), "omega (rad/s)"),
            Panel("control torque u", (("mujoco", "u"),), "u (N m)"),
            Panel("state error ln eps_i (2.84)", (("mujoco", "eps"),), "ln eps_i", "ln"),
        ),
    ),
)
run_tumble_batch = batched(tumble_result)
run_tumble = single_run(run_tumble_batch)

register(
    Study(
        name="mrp-tumble",
        quick={"t_final": 40.0},
        ref="2.3.4.1, Table 2.1, Fig 2.5, Table 2.2",
        summary="MRP regulator (2.71) stops a tumbling body; decay times/frequencies vs the linear design",
        params=Params(),
        run=run_tumble,
        run_batch=run_tumble_batch,
        batch_over=("sigma0", "omega0"),
        figures=FIGURES_MRP_TUMBLE,
    )
)
