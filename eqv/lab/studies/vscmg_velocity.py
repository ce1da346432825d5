"""vscmg-velocity: VSCMG velocity steering (4.69) against the classical CMG SRSL (4.92)-(4.95) (4.3.1).

The spacecraft of Table 4.1 regulated from sigma0 on MuJoCo by the velocity law (through the gimbal-rate
servo, the gimbal rates starting at the law's) and by the CMG law, and the dissertation's own
velocity-level simulation of 4.3.1 (:mod:`eqv.vscmg.velocity_level`: (4.38) with the transverse and gimbal
inertias neglected, gimbal rates and wheel accelerations imposed, RK4 on the same grid). Claims: the
statements of 4.3.1 about Figs 4.4-4.5 (:data:`eqv.lab.studies.chapter4_claims.VELOCITY_CLAIMS`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers import vscmg as laws
from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.chapter4 import (
    GAMMA,
    GDOT,
    WHEEL,
    TextRuns,
    common_params,
    initial_gimbals_wheels,
    pyramid_row,
    rel_diff,
    saturation_check,
    velocity_law_from,
)
from eqv.lab.studies.chapter4_batch import BATCH_OVER, batched, law_key
from eqv.lab.studies.chapter4_claims import VELOCITY_CLAIMS, needs, text_claims
from eqv.lab.studies.chapter4_params import Section431Params
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, param, register, runs_of
from eqv.metrics import energy_used, settle_time
from eqv.vscmg import run_velocity_level
from eqv.vscmg.pyramid import reading
from viz.figures import FigureSpec, Panel, of_runs


@dataclass(frozen=True)
class Params(Section431Params):
    """vscmg-velocity's parameters: the 4.3.1 maneuver's, and whether to add the velocity-level simulation."""

    ideal: bool = param(
        True, "also integrate the dissertation's velocity-level simulation of 4.3.1 (false: MuJoCo only)"
    )


def _run_metrics(r: dict[str, np.ndarray], p: dict[str, Any], delta_scale: float, Omega0: np.ndarray) -> dict[str, Any]:
    """The metrics every run of the study (VSCMG, velocity-level model, CMG) has."""
    sn = np.linalg.norm(r["sigma"], axis=1)
    return {
        "final_sigma_norm": float(sn[-1]),
        "final_omega_norm_rad_s": float(np.linalg.norm(r["omega"][-1])),
        "settle_time_sigma_1e-2_s": settle_time(r["t"], sn, 1e-2),
        "settle_time_sigma_1e-3_s": settle_time(r["t"], sn, 1e-3),
        "max_abs_Lr_minus_La_Nm": float(np.max(np.linalg.norm(r["L_r"] - r["L_a"], axis=1))),
        "max_rel_Lr_minus_La": float(np.max(rel_diff(r["L_a"], r["L_r"], 1e-12))),
        "delta_near_zero_intervals_s": text.rounded_intervals(r["t"], r["delta"] / delta_scale < p["delta_tol"]),
        "max_wheel_speed_excursion_rad_s": float(np.max(np.abs(r["Omega"] - Omega0))),
        "final_Omega_rad_s": r["Omega"][-1].tolist(),
        "energy_used_J": energy_used(r["t"], r["work_rate_abs"]),
        "max_work_rate_W": float(np.max(r["work_rate_abs"])),
        "max_gimbal_rate_rad_s": float(np.max(np.abs(r["gamma_dot"]))),
        "max_wheel_torque_Nm": float(np.max(np.abs(r["u_s"]))),
        "wheel_saturation": laws.wheel_speed_excursion(r["t"], r["Omega"], p["wheel_speed_limit"]),
    }


def _cmg_shortfall(m: dict[str, Any], cm: dict[str, np.ndarray]) -> None:
    """CMG: episodes where it cannot deliver the required torque (|L_r - L_a| > 10 % |L_r|)."""
    cm_gap = rel_diff(cm["L_a"], cm["L_r"], 1e-12)
    m["torque_shortfall_intervals_s"] = text.rounded_intervals(cm["t"], cm_gap > 0.1)
    m["longest_torque_shortfall_s"] = max((b - a for a, b in m["torque_shortfall_intervals_s"]), default=0.0)


def _vscmg_metrics(m: dict[str, Any], mj: dict[str, np.ndarray], p: dict[str, Any], delta_scale: float) -> None:
    """VSCMG on MuJoCo: the torque realised with the servo's gimbal rates and on the hub vs L_r; the RW mode."""
    t = mj["t"]
    m["max_Lr_Nm"] = float(np.max(np.linalg.norm(mj["L_r"], axis=1)))
    m["max_abs_La_realised_minus_Lr_Nm"] = float(np.max(np.linalg.norm(mj["L_a_actual"] - mj["L_r"], axis=1)))
    m["max_abs_hub_torque_plus_Lr_Nm"] = float(np.max(np.linalg.norm(mj["hub_torque"] + mj["L_r"], axis=1)))
    m["lyapunov_balance_error"] = text.lyapunov_balance(mj)
    # RW mode: share of the wheel-speed activity spent while delta is near zero
    near = mj["delta"] / delta_scale < p["delta_tol"]
    act = np.sum(np.abs(mj["Omega_dot"]), axis=1)
    dtr = np.diff(t, append=t[-1])
    total_act = float(np.sum(act * dtr))
    m["rw_activity_share_near_singular"] = float(np.sum((act * dtr)[near]) / total_act) if total_act > 0 else 0.0
    m["wheel_speed_change_away_from_singular_rad_s"] = float(np.sum((act * dtr)[~near]))
    m["wheel_speed_change_near_singular_rad_s"] = float(np.sum((act * dtr)[near]))
    m["max_wheel_speed_deviation_after_last_singular_rad_s"] = _after_last(t, near, mj["Omega"])


def _ideal_vs_mujoco(ideal: dict[str, np.ndarray], mj: dict[str, np.ndarray]) -> dict[str, float]:
    """The velocity-level simulation against MuJoCo's run."""
    return {
        "max_sigma_diff": float(np.max(np.linalg.norm(ideal["sigma"] - mj["sigma"], axis=1))),
        "max_omega_diff_rad_s": float(np.max(np.linalg.norm(ideal["omega"] - mj["omega"], axis=1))),
        "max_gamma_diff_deg": float(np.degrees(np.max(np.abs(ideal["gamma"] - mj["gamma"])))),
        "max_Omega_diff_rad_s": float(np.max(np.abs(ideal["Omega"] - mj["Omega"]))),
        "max_gamma_dot_servo_lag_rad_s": float(np.max(np.abs(mj["gamma_dot_cmd"] - mj["gamma_dot"]))),
    }


def _metrics(
    tr: TextRuns, p: dict[str, Any], runs: dict[str, dict[str, np.ndarray]], delta_scale: float
) -> dict[str, Any]:
    mj, ideal, cm = runs["vscmg"], runs.get("ideal"), runs["cmg"]
    plant = tr.plant
    _, Omega0 = initial_gimbals_wheels(plant, p)
    m: dict[str, Any] = {name: _run_metrics(r, p, delta_scale, Omega0) for name, r in runs.items()}
    _cmg_shortfall(m["cmg"], cm)
    _vscmg_metrics(m["vscmg"], mj, p, delta_scale)
    if ideal is not None:
        m["ideal_vs_mujoco"] = _ideal_vs_mujoco(ideal, mj)
        m["ideal"]["lyapunov_balance_error"] = text.lyapunov_balance(ideal)
    for name, r in (("vscmg", mj), ("cmg", cm)):
        H = r["H_N"]
        m[name]["momentum_drift_rel"] = float(np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]))
    m["delta_scale_Nms6"] = delta_scale
    m["delta_at_t0_Nms6"] = float(mj["delta"][0])
    m["pyramid"] = reading(p["pyramid"]).name
    m["mujoco_params"] = {
        "J_s": plant.params.J_s.tolist(),
        "J_t": plant.params.J_t.tolist(),
        "J_g": plant.params.J_g.tolist(),
    }
    return m


def _checks(m: dict[str, Any], R: text.Runs, p: dict[str, Any]) -> list[Check]:
    v, ideal = m["vscmg"]["max_rel_Lr_minus_La"], m.get("ideal")  # ideal: None with ideal = false
    model = "" if ideal is None else f", {ideal['max_rel_Lr_minus_La']:.2e} (velocity-level model)"
    checks = [
        Check(
            "weighted pseudo-inverse: the commanded [D0] Omega_dot + [D1] gammadot_cmd equals L_r (4.69)",
            v <= 1e-9 and (ideal is None or ideal["max_rel_Lr_minus_La"] <= 1e-9),
            f"max |L_a - L_r| / |L_r| = {v:.2e} (MuJoCo commands){model} (bound 1e-9): an identity of the "
            "weighted pseudo-inverse, it proves our algebra",
        )
    ]
    if ideal is not None:
        checks.append(
            Check(
                "velocity-level model: V - V(0) = int -omega^T P omega dt (4.49)",
                ideal["lyapunov_balance_error"] <= 1e-4,
                f"max |V - V(0) - int Vdot_design dt| = {ideal['lyapunov_balance_error']:.2e} V(0) (bound 1e-4: "
                "trapezoid on the 0.1 s record)",
            )
        )
    return [
        *checks,
        *text_claims(VELOCITY_CLAIMS, R, p["pyramid"]),
        saturation_check("VSCMG", m["vscmg"]["wheel_saturation"]),
    ]


def _rows(m: dict[str, Any]) -> list[Row]:
    v, c, delta_scale = m["vscmg"], m["cmg"], m["delta_scale_Nms6"]
    return [
        pyramid_row(m["pyramid"]),
        Row(
            "final |sigma| VSCMG / CMG",
            f"{v['final_sigma_norm']:.2e} / {c['final_sigma_norm']:.2e}",
            "VSCMG decays as designed; CMG slow",
        ),
        Row(
            "max |L_a - L_r| VSCMG realised / CMG (N m)",
            f"{v['max_abs_La_realised_minus_Lr_Nm']:.3g} / {c['max_abs_Lr_minus_La_Nm']:.3g}",
            "0 / several segments",
            f"max |L_r| = {v['max_Lr_Nm']:.3g} N m",
        ),
        Row("delta ~ 0 intervals, VSCMG (s)", str(v["delta_near_zero_intervals_s"][:4]), "0-~18 s, twice"),
        Row("delta ~ 0 intervals, CMG (s)", str(c["delta_near_zero_intervals_s"][:4]), "from 5 s on"),
        Row(
            "delta(0) ((N m s)^6)", f"{m['delta_at_t0_Nms6']:.2e}", "0", f"(J_s Omega0)^6 = {delta_scale:.3g} (N m s)^6"
        ),
        Row("wheel speed excursion (rad/s)", f"{v['max_wheel_speed_excursion_rad_s']:.3g}", "RW mode used twice"),
        Row(
            "max RW motor torque VSCMG / CMG (N m)",
            f"{v['max_wheel_torque_Nm']:.3g} / {c['max_wheel_torque_Nm']:.3g}",
            None,
        ),
        Row("energy used VSCMG / CMG (J)", f"{v['energy_used_J']:.3g} / {c['energy_used_J']:.3g}", None),
        Row(
            "ideal vs MuJoCo max |d sigma|",
            f"{m['ideal_vs_mujoco']['max_sigma_diff']:.2e}" if "ideal_vs_mujoco" in m else "not run (ideal = false)",
            None,
            "velocity-level model neglects J_t, J_g and the servo lag",
        ),
    ]


#: What the text states of Figs 4.4-4.5 (for comparison in results.json).
REFERENCE = {
    "vscmg_always_produces_Lr": True,
    "rw_mode_engagements": 2,
    "delta_zero_at_t0": True,
    "delta_nonzero_after_s": 18.0,
    "cmg_delta_zero_after_s": 5.0,
    "cmg_gimbals_stall_after_s": 6.0,
    "maneuver_s": 500.0,
}


def _result(tr: TextRuns, p: dict[str, Any]) -> StudyResult:
    """The study's result from its runs in ``tr`` (the velocity law's and the CMG law's on MuJoCo), with the
    velocity-level simulation of 4.3.1 run here when ``ideal``."""
    plant = tr.plant
    mj, cm = tr.get("vel", "vscmg"), tr.get("cmg", "cmg")
    R = tr.bundle(needs(VELOCITY_CLAIMS))
    runs = {"vscmg": mj, "cmg": cm}
    if p["ideal"]:  # the dissertation's own velocity-level simulation
        gamma0, Omega0 = initial_gimbals_wheels(plant, p)
        law = velocity_law_from(plant, p)
        kw: dict[str, Any] = dict(sigma0=p["sigma0"], omega0=p["omega0"], gamma0=gamma0, Omega0=Omega0, K=p["K"])
        kw.update(P=p["P"], t_final=p["t_final"], dt=p["dt"], record_every=p["record_every"])
        key = ("ideal", law_key(law), json.dumps({k: np.asarray(x).tolist() for k, x in kw.items()}))
        # one run for the sets of a batch that it does not tell apart (e.g. a sweep over the CMG's alpha0)
        runs["ideal"] = tr.once(key, lambda: run_velocity_level(plant.params, law, **kw, label="ideal"))
    m = _metrics(tr, p, {k: runs[k] for k in ("vscmg", "ideal", "cmg") if k in runs}, R.delta_scale)
    out = runs_of({k: runs[k] for k in ("vscmg", "ideal", "cmg") if k in runs})
    return StudyResult(m, REFERENCE, _checks(m, R, p), out, _rows(m), main="vscmg")


def run(params: dict[str, Any], ctx: Context) -> StudyResult:
    """vscmg-velocity: the velocity law and the CMG law on MuJoCo, the velocity-level simulation, the claims."""
    p = common_params(params)
    return _result(TextRuns(p["pyramid"], ctx, own=("vscmg-velocity", p)), p)


def _after_last(t: np.ndarray, near: np.ndarray, Omega: np.ndarray) -> float:
    idx = np.flatnonzero(near)
    start = 0 if idx.size == 0 else min(idx[-1] + 1, len(t) - 1)
    return float(np.max(np.abs(Omega[start:] - Omega[start])))


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.4",
        "Spacecraft Information of gammadot Based Steering Law",
        (
            Panel("determinant delta", of_runs("delta", "vscmg", "cmg"), "delta"),
            Panel("orthogonality index O", of_runs("O", "vscmg", "cmg"), "O"),
            Panel("MRP attitude sigma", of_runs("sigma", "vscmg", "cmg"), "sigma"),
            Panel("body angular velocity omega", of_runs("omega", "vscmg", "cmg"), "omega (rad/s)"),
        ),
    ),
    FigureSpec(
        "4.5",
        "VSCMG Information of gamma Based Steering Law",
        (
            GAMMA,
            GDOT,
            Panel("CMG law: required L_r and actual L_a", (("cmg", "L_r"), ("cmg", "L_a")), "L (N m)"),
            WHEEL,
        ),
    ),
)

register(
    Study(
        name="vscmg-velocity",
        cost=5.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 5.0},
        ref="4.3.1, Table 4.1, Figs 4.4-4.5",
        summary="VSCMG velocity steering (4.69) vs classical CMG SRSL (4.92)-(4.95) on MuJoCo, plus the "
        "velocity-level simulation",
        params=Params(),
        run=run,
        run_batch=batched("vscmg-velocity", needs(VELOCITY_CLAIMS), _result),
        batch_over=BATCH_OVER,
        figures=FIGURES,
    )
)
