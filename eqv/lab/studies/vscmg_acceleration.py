"""vscmg-acceleration: VSCMG acceleration steering (4.83), K_gd = 1, full inertias, on MuJoCo (4.2.4, 4.3.1).

The spacecraft of Table 4.1 from sigma0 under the acceleration law, compared with 4.3.1's velocity-law and
CMG runs (the runs of :class:`eqv.lab.studies.chapter4.TextRuns`). Claims: the statements of 4.3.1 about
Fig 4.6 (:data:`eqv.lab.studies.chapter4_claims.ACCELERATION_CLAIMS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers import vscmg as laws
from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.chapter4 import (
    TextRuns,
    common_params,
    pyramid_row,
    rel_diff,
    saturation_check,
)
from eqv.lab.studies.chapter4_batch import BATCH_OVER, batched
from eqv.lab.studies.chapter4_claims import ACCELERATION_CLAIMS, needs, text_claims
from eqv.lab.studies.chapter4_params import Section431Params
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, later_window, param, register, runs_of
from eqv.metrics import energy_used
from eqv.vscmg.pyramid import reading
from viz.figures import FigureSpec, Panel, of_runs


@dataclass(frozen=True)
class Params(Section431Params):
    """vscmg-acceleration's parameters: the 4.3.1 maneuver's, and the window of the tracking claims (ours)."""

    track_after: float = param(
        20.0,
        "s: start of the window where the gimbal rates are judged against their target (4.76) and the velocity "
        "law's (ours; the text: they approach after 10-20 s)",
    )


def _metrics(
    acc: dict[str, np.ndarray], vel: dict[str, np.ndarray], cm: dict[str, np.ndarray], R: text.Runs, p: dict[str, Any]
) -> dict[str, Any]:
    t = acc["t"]
    err = np.abs(acc["gamma_dot"] - acc["gamma_dot_d"])
    peak = float(np.max(np.abs(acc["gamma_dot_d"])))
    after = t >= float(p["track_after"])
    m: dict[str, Any] = {
        "pyramid": reading(p["pyramid"]).name,
        "peak_desired_gimbal_rate_rad_s": peak,
        "max_tracking_error_after_rad_s": float(np.max(err[after])),
        "max_tracking_error_after_rel_peak": float(np.max(err[after]) / peak),
        "tracking_error_at_rad_s": {
            f"{s:g}": float(np.max(err[np.argmin(np.abs(t - s))])) for s in (0.0, 5.0, 10.0, 20.0)
        },
        "acc_vs_vel": {
            "max_gamma_dot_diff_after_rad_s": float(np.max(np.abs(acc["gamma_dot"] - vel["gamma_dot"])[after])),
            "velocity_law_peak_gamma_dot_rad_s": float(np.max(np.abs(vel["gamma_dot"]))),
            "max_gamma_diff_deg": float(np.degrees(np.max(np.abs(acc["gamma"] - vel["gamma"])))),
            "max_sigma_diff": float(np.max(np.linalg.norm(acc["sigma"] - vel["sigma"], axis=1))),
            "max_Omega_diff_rad_s": float(np.max(np.abs(acc["Omega"] - vel["Omega"]))),
        },
        "final_sigma_norm": {
            k: float(np.linalg.norm(r["sigma"][-1])) for k, r in (("acc", acc), ("vel", vel), ("cmg", cm))
        },
        "max_rel_Lr_minus_La_acc": float(np.max(rel_diff(acc["L_a"], acc["L_r"], 1e-12))),
        "energy_used_J": {k: energy_used(t, r["work_rate_abs"]) for k, r in (("acc", acc), ("vel", vel), ("cmg", cm))},
        "max_work_rate_W": {"acc": float(np.max(acc["work_rate_abs"])), "cmg": float(np.max(cm["work_rate_abs"]))},
        "max_wheel_torque_Nm": {k: float(np.max(np.abs(r["u_s"]))) for k, r in (("acc", acc), ("cmg", cm))},
        "wheel_saturation": laws.wheel_speed_excursion(t, acc["Omega"], p["wheel_speed_limit"]),
        "lyapunov_balance_error_acc": text.lyapunov_balance(acc),
    }
    early = t <= 30.0
    m["work_rate_mean_first_30s_W"] = {
        "acc": float(np.mean(acc["work_rate_abs"][early])),
        "cmg": float(np.mean(cm["work_rate_abs"][early])),
    }
    late = t >= 100.0  # empty for a run shorter than 100 s: not measured (None), not a NaN
    m["work_rate_mean_after_100s_W"] = {
        k: float(np.mean(r["work_rate_abs"][late])) if late.any() else None for k, r in (("acc", acc), ("cmg", cm))
    }
    m["delta_near_zero_intervals_s"] = {k: R.near_zero(k) for k in ("acc", "cmg")}
    return m


def _checks(m: dict[str, Any], R: text.Runs, p: dict[str, Any]) -> list[Check]:
    peak = m["peak_desired_gimbal_rate_rad_s"]
    return [
        Check(
            f"acceleration law: gimbal rates follow its own target (4.76) after {p['track_after']:g} s within 5 % of the peak",
            m["max_tracking_error_after_rel_peak"] <= 0.05,
            f"max |gd - gd_d| after {p['track_after']:g} s = {m['max_tracking_error_after_rad_s']:.3g} rad/s = "
            f"{100 * m['max_tracking_error_after_rel_peak']:.2f} % of peak {peak:.3g} rad/s (the design of (4.83): "
            "a check of our law, not the text's claim, which compares with the velocity-law run)",
        ),
        *text_claims(ACCELERATION_CLAIMS, R, p["pyramid"]),
        saturation_check("acceleration law", m["wheel_saturation"]),
    ]


def _rows(m: dict[str, Any]) -> list[Row]:
    return [
        pyramid_row(m["pyramid"]),
        Row(
            "max |gd_acc - gd_vel| after 20 s (rad/s)",
            f"{m['acc_vs_vel']['max_gamma_dot_diff_after_rad_s']:.3g}",
            "approaches after 10-20 s",
            f"velocity-law peak {m['acc_vs_vel']['velocity_law_peak_gamma_dot_rad_s']:.3g} rad/s",
        ),
        Row(
            "energy used acc / vel / CMG (J)",
            " / ".join(f"{m['energy_used_J'][k]:.3g}" for k in ("acc", "vel", "cmg")),
            "VSCMG large near singularity, CMG-like elsewhere",
        ),
        Row("delta ~ 0 intervals, acceleration law (s)", str(m["delta_near_zero_intervals_s"]["acc"][:4]), None),
    ]


#: What the text states of Fig 4.6 (for comparison in results.json).
REFERENCE = {"gimbal_rates_converge_after_s": "10-20", "K_gd": 1.0}


def run(params: dict[str, Any], ctx: Context) -> StudyResult:
    """vscmg-acceleration: the acceleration law on MuJoCo beside 4.3.1's velocity-law and CMG runs, the claims."""
    p = common_params(params)
    return _result(TextRuns(p["pyramid"], ctx, own=("vscmg-acceleration", p)), p)


def _result(tr: TextRuns, p: dict[str, Any]) -> StudyResult:
    """The study's result from its runs in ``tr`` (the acceleration law's, the velocity law's, the CMG law's)."""
    acc, vel, cm = tr.get("acc", "vscmg_acc"), tr.get("vel", "vscmg_vel"), tr.get("cmg", "cmg")
    R = tr.bundle(needs(ACCELERATION_CLAIMS))
    m = _metrics(acc, vel, cm, R, p)
    runs = runs_of({"acc": acc, "vel": vel, "cmg": cm})
    return StudyResult(m, REFERENCE, _checks(m, R, p), runs, _rows(m), main="acc")


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.6",
        "Gimbal Acceleration Based Steering Law Simulation",
        (
            Panel("gimbal rates gammadot (start)", of_runs("gamma_dot", "acc", "vel"), "gammadot (rad/s)", xmax=20.0),
            Panel(
                "gimbal rates gammadot (after 10 s)", of_runs("gamma_dot", "acc", "vel"), "gammadot (rad/s)", xmin=10.0
            ),
            Panel("gimbal angles gamma", of_runs("gamma", "acc", "vel"), "gamma (deg)", "deg"),
            Panel("absolute work rate Wdot (4.96)", of_runs("work_rate_abs", "acc", "cmg"), "Wdot (W)"),
        ),
    ),
)

register(
    Study(
        name="vscmg-acceleration",
        cost=5.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 22.0},
        ref="4.2.4, 4.3.1, Fig 4.6",
        summary="VSCMG acceleration steering (4.83), K_gd = 1, full inertias, on MuJoCo",
        params=Params(),
        run=run,
        run_batch=batched("vscmg-acceleration", needs(ACCELERATION_CLAIMS), _result),
        batch_over=BATCH_OVER,
        figures=FIGURES,
        requires=later_window("track_after"),
    )
)
