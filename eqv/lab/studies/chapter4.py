"""Chapter IV studies: VSCMG steering, null motion and the classical CMG baseline (4.3) on MuJoCo.

Every run drives the MuJoCo spacecraft ``spacecraft_vscmg`` (hub free joint, four gimbals, four
wheels, Table 4.1) through its joint motors with a law of :mod:`eqv.vscmg.closed_loop`: wheel
accelerations ``Omega_dot`` and either gimbal accelerations (acceleration law (4.83)) or gimbal rates
(velocity laws (4.69), (4.92), null motions (4.91)) realised by a gimbal-rate servo; the motor torques
come from :meth:`eqv.vscmg.SpacecraftVSCMG.mixed_dynamics` (MuJoCo's M and bias, = (4.26)/(4.29)).

``vscmg-velocity`` also integrates the dissertation's own velocity-level simulation of 4.3.1
(:mod:`eqv.vscmg.velocity_level`: (4.38) with the transverse and gimbal inertias neglected, gimbal
rates and wheel accelerations imposed, fixed-step RK4 on the same grid), so the two can be compared.

This module holds the studies' parameters, builds the laws' gains from them, runs and measures;
the physics, the laws and the runners are in :mod:`eqv.vscmg`. The recorded ``work_rate_abs`` is the
absolute work rate (4.96) (:func:`controllers.vscmg.absolute_work_rate`).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from controllers import vscmg as laws
from eqv.errors import InputError
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, later_window, limit, register
from eqv.metrics import energy_used, intervals, settle_time
from eqv.vscmg import (
    Law,
    Plant,
    acceleration_law,
    cmg_law,
    make_plant,
    null_law,
    pyramid_geometry,
    run_mujoco,
    run_velocity_level,
    start_state,
    velocity_law,
)
from viz.figures import FigureSpec, Panel

# ----------------------------------------------------------------------------- parameters
TABLE_4_1: dict[str, Any] = {
    "sigma0": [0.414, 0.3, 0.2],
    "omega0": [0.01, 0.05, -0.01],
    "gamma0_deg": [0.0, 0.0, 90.0, -90.0],
    "gamma_dot0": [0.0, 0.0, 0.0, 0.0],
    "Omega0": 14.4,
    "P": [13.13, 13.04, 15.08],
    "K": 1.70,
    "K_gd": 1.0,
    "Ws0": 2.0,
    "Wg": 1.0,
    "mu": 1e-9,
}

#: Numerical settings shared by the chapter's runs (not the dissertation's; chosen and checked here).
NUMERICS: dict[str, Any] = {
    "dt": 0.05,  # RK4 step (s); vs dt = 0.01 over 30 s of vscmg-velocity: |d sigma| 2e-7, |d gamma| 1e-4 rad, |d Omega| 3e-4 rad/s
    "record_every": 2,  # one row per 0.1 s
    "servo_gain": 20.0,  # gimbal-rate servo bandwidth (1/s); k dt = 1, inside RK4's stability region (2.78)
    "h_bar": 1.0,  # 1: dimensional delta (4.70) and O (4.73), as in Fig 4.4
    "wheel_speed_limit": 30.0,  # rad/s, |Omega_i| above it is reported as saturation (never clipped)
    "delta_tol": 1e-3,  # "delta near 0": delta / (J_s Omega0)^6 below this
    # Fig 4.3 (the pyramid) is missing from the text. "reference": the spin axes at gamma = 0 of
    # REFERENCE.md, g_s0 = (0,1,0), (0,-1,0), (-1,0,0), (1,0,0); "mirrored": wheels 3 and 4 reversed,
    # (1,0,0), (-1,0,0). Both give delta = 0 at gamma0 = (0, 0, 90, -90) deg. Measured: only
    # "mirrored" reproduces 4.3.1's narrative (the CMG trapped at the singularity, the VSCMG leaving
    # it after using the RW mode twice, by ~15 s); with "reference" the CMG escapes within 0.5 s.
    # But with "mirrored" the null motions of 4.3.2 toward (45, 45, -45, -45) do not move at all (the
    # target is no longer a null-motion direction from gamma = 0), while "reference" reproduces them.
    # The default is REFERENCE.md's; see the README's study table.
    "pyramid": "reference",
}

#: Round-off floor (rad/s) added to the null-motion hub-rate bound (the symmetric null-1 keeps |omega| ~ 1e-17).
OMEGA_ROUNDOFF = 1e-12

CMG_BASELINE: dict[str, Any] = {"alpha0": 0.01, "O0": 0.01, "dP0": 0.1}


# ----------------------------------------------------------------------------- model, laws and runs from the params
def pyramid_model_params(pyramid: str) -> dict[str, Any]:
    """Builder parameters of the study's pyramid convention (see ``NUMERICS["pyramid"]``)."""
    if pyramid == "reference":
        return {}
    if pyramid == "mirrored":
        g_g, g_s0 = pyramid_geometry()
        g_s0 = np.array(g_s0, float)
        g_s0[2:] *= -1.0
        return {"gimbal_axes": np.asarray(g_g).tolist(), "spin_axes": g_s0.tolist()}
    raise InputError(f"parameter pyramid must be 'reference' or 'mirrored', got {pyramid!r}")


def _velocity_law(plant: Plant, p: dict[str, Any]) -> Law:
    return velocity_law(plant.params, K=p["K"], P=p["P"], Ws0=p["Ws0"], Wg=p["Wg"], mu=p["mu"], h_bar=p["h_bar"])


def _acceleration_law(plant: Plant, p: dict[str, Any]) -> Law:
    return acceleration_law(
        plant.params, K=p["K"], P=p["P"], K_gd=p["K_gd"], Ws0=p["Ws0"], Wg=p["Wg"], mu=p["mu"], h_bar=p["h_bar"]
    )


def _cmg_law(plant: Plant, p: dict[str, Any]) -> Law:
    return cmg_law(plant.params, K=p["K"], P=p["P"], alpha0=p["alpha0"], O0=p["O0"], dP0=p["dP0"], h_bar=p["h_bar"])


def _null_law(plant: Plant, p: dict[str, Any], Omega_f: np.ndarray, gamma_f: np.ndarray, kind: str) -> Law:
    return null_law(
        plant.params,
        kind=kind,
        Omega_f=Omega_f,
        gamma_f=gamma_f,
        Ws=p["Ws"],
        Wg=p["Wg"],
        k_e=p["k_e"],
        a_RW=p["a_RW"],
        a_CMG=p["a_CMG"],
        alpha0=p["alpha0"],
        h_bar=p["h_bar"],
    )


def _start(
    plant: Plant, law: Law, p: dict[str, Any], gamma0: np.ndarray, Omega0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    return start_state(plant, law, sigma0=p["sigma0"], omega0=p["omega0"], gamma0=gamma0, Omega0=Omega0)


def _run(
    plant: Plant, law: Law, q0: np.ndarray, v0: np.ndarray, p: dict[str, Any], ctx: Context, label: str
) -> dict[str, np.ndarray]:
    return run_mujoco(
        plant,
        law,
        q0,
        v0,
        t_final=p["t_final"],
        dt=p["dt"],
        record_every=p["record_every"],
        servo_gain=p["servo_gain"],
        sinks=ctx.sinks_for(label),
        progress=ctx.progress,
        label=label,
    )


# ----------------------------------------------------------------------------- metrics helpers


def _rel_diff(a: np.ndarray, b: np.ndarray, floor: float = 1e-300) -> np.ndarray:
    return np.linalg.norm(a - b, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), floor)


def _prefixed(arrays: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {f"{prefix}{k}": v for k, v in arrays.items()}


def _saturation_check(name: str, rep: dict[str, Any]) -> Check:
    if rep["saturated"]:
        detail = (
            f"SATURATION: wheel(s) {rep['wheels_over']} exceeded |Omega| <= {rep['limit']:g} rad/s from "
            f"t = {rep['first_time']:.2f} s for {rep['time_over_limit']:.2f} s (max {rep['max_abs_Omega']:.3f}); "
            "not clipped"
        )
    else:
        detail = f"max |Omega| = {rep['max_abs_Omega']:.3f} rad/s <= limit {rep['limit']:g}"
    return limit(f"{name}: wheel speeds within the limit", not rep["saturated"], detail)


def _common(params: dict[str, Any]) -> dict[str, Any]:
    p = dict(params)
    for key in ("t_final", "dt", "servo_gain", "h_bar", "wheel_speed_limit"):
        if not (isinstance(p[key], (int, float)) and math.isfinite(p[key]) and p[key] > 0):
            raise InputError(f"parameter {key} must be a positive number, got {p[key]!r}")
    return p


# ----------------------------------------------------------------------------- vscmg-velocity
def run_velocity(params: dict[str, Any], ctx: Context) -> StudyResult:
    p = _common(params)
    plant = make_plant(pyramid_model_params(p["pyramid"]))
    n = plant.params.N
    gamma0 = np.radians(np.asarray(p["gamma0_deg"], float))
    Omega0 = np.full(n, float(p["Omega0"]))
    h_nom = float(plant.params.J_s[0]) * float(p["Omega0"])
    delta_scale = h_nom**6 / float(p["h_bar"]) ** 2

    # MuJoCo run of the velocity law through the gimbal-rate servo; gimbal rates start at the law's
    v_law, c_law = _velocity_law(plant, p), _cmg_law(plant, p)
    mj = _run(plant, v_law, *_start(plant, v_law, p, gamma0, Omega0), p, ctx, "vscmg")
    ideal = run_velocity_level(
        plant.params,
        v_law,
        sigma0=p["sigma0"],
        omega0=p["omega0"],
        gamma0=gamma0,
        Omega0=Omega0,
        t_final=p["t_final"],
        dt=p["dt"],
        record_every=p["record_every"],
        K=p["K"],
        P=p["P"],
        label="ideal",
    )
    cm = _run(plant, c_law, *_start(plant, c_law, p, gamma0, Omega0), p, ctx, "cmg")

    t = mj["t"]
    m: dict[str, Any] = {}
    for name, r in (("vscmg", mj), ("ideal", ideal), ("cmg", cm)):
        sn = np.linalg.norm(r["sigma"], axis=1)
        m[name] = {
            "final_sigma_norm": float(sn[-1]),
            "final_omega_norm": float(np.linalg.norm(r["omega"][-1])),
            "settle_time_sigma_1e-2": settle_time(r["t"], sn, 1e-2),
            "settle_time_sigma_1e-3": settle_time(r["t"], sn, 1e-3),
            "max_abs_Lr_minus_La": float(np.max(np.linalg.norm(r["L_r"] - r["L_a"], axis=1))),
            "max_rel_Lr_minus_La": float(np.max(_rel_diff(r["L_a"], r["L_r"], 1e-12))),
            "delta_near_zero_intervals": intervals(r["t"], r["delta"] / delta_scale < p["delta_tol"]),
            "max_wheel_speed_excursion": float(np.max(np.abs(r["Omega"] - Omega0))),
            "final_Omega": r["Omega"][-1].tolist(),
            "energy_used": energy_used(r["t"], r["work_rate_abs"]),
            "max_work_rate": float(np.max(r["work_rate_abs"])),
            "max_gimbal_rate": float(np.max(np.abs(r["gamma_dot"]))),
            "wheel_saturation": laws.wheel_speed_excursion(r["t"], r["Omega"], p["wheel_speed_limit"]),
        }
    # CMG: episodes where it cannot deliver the required torque (|L_r - L_a| > 10 % |L_r|)
    cm_gap = _rel_diff(cm["L_a"], cm["L_r"], 1e-12)
    m["cmg"]["torque_shortfall_intervals"] = intervals(cm["t"], cm_gap > 0.1)
    m["cmg"]["longest_torque_shortfall_s"] = max(
        (b - a for a, b in m["cmg"]["torque_shortfall_intervals"]), default=0.0
    )
    # VSCMG: realised (commanded) torque vs required; with actual servo gimbal rates
    m["vscmg"]["max_rel_Lr_minus_La_actual_rates"] = float(np.max(_rel_diff(mj["L_a_actual"], mj["L_r"], 1e-12)))
    # RW mode: share of the wheel-speed activity spent while delta is near zero
    near = mj["delta"] / delta_scale < p["delta_tol"]
    act = np.sum(np.abs(mj["Omega_dot"]), axis=1)
    dtr = np.diff(t, append=t[-1])
    total_act = float(np.sum(act * dtr))
    m["vscmg"]["rw_activity_share_near_singular"] = (
        float(np.sum((act * dtr)[near]) / total_act) if total_act > 0 else 0.0
    )
    far = ~near
    # wheel-speed change while away from the singular set (should be small)
    m["vscmg"]["wheel_speed_change_away_from_singular"] = float(np.sum((act * dtr)[far]))
    m["vscmg"]["wheel_speed_change_near_singular"] = float(np.sum((act * dtr)[near]))
    m["vscmg"]["max_wheel_speed_deviation_after_last_singular"] = _after_last(t, near, mj["Omega"])
    # ideal velocity-level simulation vs MuJoCo
    m["ideal_vs_mujoco"] = {
        "max_sigma_diff": float(np.max(np.linalg.norm(ideal["sigma"] - mj["sigma"], axis=1))),
        "max_omega_diff": float(np.max(np.linalg.norm(ideal["omega"] - mj["omega"], axis=1))),
        "max_gamma_diff_deg": float(np.degrees(np.max(np.abs(ideal["gamma"] - mj["gamma"])))),
        "max_Omega_diff": float(np.max(np.abs(ideal["Omega"] - mj["Omega"]))),
        "max_gamma_dot_servo_lag": float(np.max(np.abs(mj["gamma_dot_cmd"] - mj["gamma_dot"]))),
    }
    # Lyapunov rate of the ideal run: V(t) - V(0) against the integral of -omega^T P omega
    Vd = ideal["Vdot_design"]
    Vint = np.concatenate([[0.0], np.cumsum(0.5 * (Vd[1:] + Vd[:-1]) * np.diff(ideal["t"]))])
    m["ideal"]["max_lyapunov_balance_error"] = float(np.max(np.abs(ideal["V"] - ideal["V"][0] - Vint)) / ideal["V"][0])
    for name, r in (("vscmg", mj), ("cmg", cm)):
        H = r["H_N"]
        m[name]["momentum_drift_rel"] = float(np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]))
    m["delta_scale"] = delta_scale
    m["delta_at_t0"] = float(mj["delta"][0])
    m["mujoco_params"] = {
        "J_s": plant.params.J_s.tolist(),
        "J_t": plant.params.J_t.tolist(),
        "J_g": plant.params.J_g.tolist(),
    }

    ref = {
        "vscmg_always_produces_Lr": True,
        "rw_mode_engagements": 2,
        "delta_zero_at_t0": True,
        "delta_nonzero_after_s": 18.0,
        "cmg_delta_zero_after_s": 5.0,
        "cmg_gimbals_stall_after_s": 6.0,
        "maneuver_s": 500.0,
    }
    n_near = len(m["vscmg"]["delta_near_zero_intervals"])
    checks = [
        claim(
            "VSCMG realises L_a = L_r",
            m["vscmg"]["max_rel_Lr_minus_La"] <= 1e-6,
            f"max |L_r - L_a|/|L_r| = {m['vscmg']['max_rel_Lr_minus_La']:.2e} (bound 1e-6)",
            ref="4.3.1, Fig 4.4",
        ),
        claim(
            "CMG SRSL shows |L_r - L_a| episodes",
            len(m["cmg"]["torque_shortfall_intervals"]) > 0
            and m["cmg"]["max_abs_Lr_minus_La"] > 1e3 * m["vscmg"]["max_abs_Lr_minus_La"],
            f"{len(m['cmg']['torque_shortfall_intervals'])} intervals with |L_r - L_a| > 10 % |L_r|, "
            f"max {m['cmg']['max_abs_Lr_minus_La']:.3g} N m",
            ref="4.3.1, Fig 4.5",
        ),
        claim(
            "|sigma| < 1e-3 at 500 s (VSCMG on MuJoCo)",
            m["vscmg"]["final_sigma_norm"] < 1e-3,
            f"|sigma(tf)| = {m['vscmg']['final_sigma_norm']:.3e}",
            ref="4.3.1, Fig 4.4",
        ),
        claim(
            "delta = 0 at t = 0",
            abs(m["delta_at_t0"]) < 1e-12 * delta_scale,
            f"delta(0) = {m['delta_at_t0']:.3e} (scale (J_s Omega0)^6 = {delta_scale:.3g})",
            ref="4.3.1",
        ),
        claim(
            "RW mode engages when delta -> 0",
            m["vscmg"]["rw_activity_share_near_singular"] > 0.5 and n_near >= 1,
            f"{100 * m['vscmg']['rw_activity_share_near_singular']:.1f} % of int |Omega_dot| dt while "
            f"delta/(J_s Omega0)^6 < {p['delta_tol']:g}; near-singular intervals {m['vscmg']['delta_near_zero_intervals']}",
            ref="4.3.1, Figs 4.4-4.5",
            expected="not reproduced",
            why="with docs/reference.md's pyramid the weights (4.72) stay at W_s0 (mu delta < 1e-7) and the CMG escapes the singular set within 0.4 s, so delta never returns to ~0 for the RW mode to engage",
        ),
        claim(
            "wheel speeds stay near 14.4 rad/s away from the singular set",
            m["vscmg"]["max_wheel_speed_deviation_after_last_singular"] < 0.05 * float(p["Omega0"]),
            f"after the last near-singular interval the wheel speeds move by at most "
            f"{m['vscmg']['max_wheel_speed_deviation_after_last_singular']:.3g} rad/s; max excursion over the run "
            f"{m['vscmg']['max_wheel_speed_excursion']:.3g} rad/s",
            ref="4.3.1, Fig 4.5",
            expected="not reproduced",
            why="the RW columns carry ~1 % of Q W Q^T (|D0| = J_s against |D1| ~ J_s Omega), and the wheels drift by the mode split the fixed weights give",
        ),
        _saturation_check("VSCMG", m["vscmg"]["wheel_saturation"]),
    ]
    rows = [
        Row(
            "final |sigma| VSCMG / CMG",
            f"{m['vscmg']['final_sigma_norm']:.2e} / {m['cmg']['final_sigma_norm']:.2e}",
            "VSCMG decays as designed; CMG slow",
        ),
        Row(
            "max |L_r - L_a| VSCMG / CMG (N m)",
            f"{m['vscmg']['max_abs_Lr_minus_La']:.2e} / {m['cmg']['max_abs_Lr_minus_La']:.3g}",
            "0 / episodes",
        ),
        Row("delta ~ 0 intervals (VSCMG)", str(m["vscmg"]["delta_near_zero_intervals"]), "0-~18 s, twice"),
        Row("delta ~ 0 intervals (CMG)", str(m["cmg"]["delta_near_zero_intervals"][:4]), "after 5 s, stays"),
        Row("wheel speed excursion (rad/s)", f"{m['vscmg']['max_wheel_speed_excursion']:.3g}", "RW mode used twice"),
        Row("energy used VSCMG / CMG (J)", f"{m['vscmg']['energy_used']:.3g} / {m['cmg']['energy_used']:.3g}", None),
        Row(
            "ideal vs MuJoCo max |d sigma|",
            f"{m['ideal_vs_mujoco']['max_sigma_diff']:.2e}",
            None,
            "velocity-level model neglects J_t, J_g and the servo lag",
        ),
    ]
    checks += narrative_claims(
        m["vscmg"]["delta_near_zero_intervals"],
        m["cmg"]["delta_near_zero_intervals"],
        m["cmg"]["final_sigma_norm"],
        float(p["t_final"]),
        "velocity law (4.69)",
    )
    traj = {**{k: v for k, v in mj.items()}, **_prefixed(ideal, "ideal_"), **_prefixed(cm, "cmg_")}
    return StudyResult(metrics=m, reference=ref, checks=checks, trajectory=traj, rows=rows)


_NARRATIVE_EVIDENCE = (
    "sweeps/vscmg-alpha0-pyramid.json, sweeps/vscmg-acceleration-alpha0-pyramid.json, docs/cmg-trapping.md"
)
_NARRATIVE_WHY = (
    "with docs/reference.md's pyramid delta is ~0 only at the start ([0, 0.4] s) and the CMG leaves the singular "
    "set within 0.1 s and converges like the VSCMG; with pyramid=mirrored the narrative appears (docs/cmg-trapping.md)"
)


def narrative_claims(
    vscmg_near: list[list[float]],
    cmg_near: list[list[float]],
    cmg_final_sigma: float,
    t_final: float,
    law: str,
    *,
    twice_expected: str = "not reproduced",
) -> list[Check]:
    """The narrative of Figs 4.4-4.5 as claims: delta ~ 0 at the start, non-zero for a few seconds, back to ~0
    (the RW mode used twice) until about 18 s; the classical CMG trapped near the singular set after about 5 s.

    ``*_near`` are the [start, end] intervals where delta / (J_s Omega0)^6 is below the study's tolerance.
    """
    twice = len(vscmg_near) >= 2 and vscmg_near[0][0] == 0.0 and abs(vscmg_near[-1][1] / 18.0 - 1) <= 0.3
    trapped_s = sum(b - max(a, 5.0) for a, b in cmg_near if b >= 5.0)
    trapped = trapped_s > 0.5 * (t_final - 5.0) and cmg_final_sigma > 1e-3
    return [
        claim(
            f"{law}: delta ~ 0 at t0, non-zero for a few seconds, back to ~0 (RW mode used twice) until about 18 s",
            twice,
            f"VSCMG delta ~ 0 intervals {vscmg_near[:4]} ('about 18 s': the last ends within 30 %)",
            ref="4.3.1, Figs 4.4-4.5",
            expected=twice_expected,
            why="" if twice_expected == "reproduced" else _NARRATIVE_WHY,
            evidence=_NARRATIVE_EVIDENCE,
        ),
        claim(
            f"{law}: the classical CMG SRSL stays trapped near the singular set after about 5 s, slow convergence",
            trapped,
            f"CMG delta ~ 0 intervals {cmg_near[:4]} ({trapped_s:.1f} s after 5 s); final |sigma| {cmg_final_sigma:.2e}",
            ref="4.3.1, Figs 4.4-4.5",
            expected="not reproduced",
            why=_NARRATIVE_WHY,
            evidence=_NARRATIVE_EVIDENCE,
        ),
    ]


def _after_last(t: np.ndarray, near: np.ndarray, Omega: np.ndarray) -> float:
    idx = np.flatnonzero(near)
    start = 0 if idx.size == 0 else min(idx[-1] + 1, len(t) - 1)
    return float(np.max(np.abs(Omega[start:] - Omega[start])))


# ----------------------------------------------------------------------------- vscmg-acceleration
def run_acceleration(params: dict[str, Any], ctx: Context) -> StudyResult:
    p = _common(params)
    plant = make_plant(pyramid_model_params(p["pyramid"]))
    n = plant.params.N
    gamma0 = np.radians(np.asarray(p["gamma0_deg"], float))
    Omega0 = np.full(n, float(p["Omega0"]))
    q0, v0 = plant.sc.state_to_mujoco(
        np.asarray(p["sigma0"], float),
        np.asarray(p["omega0"], float),
        gamma0,
        np.asarray(p["gamma_dot0"], float),
        Omega0,
    )
    acc = _run(plant, _acceleration_law(plant, p), q0, v0, p, ctx, "vscmg_acc")
    v_law, c_law = _velocity_law(plant, p), _cmg_law(plant, p)
    vel = _run(plant, v_law, *_start(plant, v_law, p, gamma0, Omega0), p, ctx, "vscmg_vel")
    cm = _run(plant, c_law, *_start(plant, c_law, p, gamma0, Omega0), p, ctx, "cmg")
    t = acc["t"]
    err = np.abs(acc["gamma_dot"] - acc["gamma_dot_d"])
    peak = float(np.max(np.abs(acc["gamma_dot_d"])))
    after = t >= float(p["track_after"])
    m: dict[str, Any] = {
        "peak_desired_gimbal_rate": peak,
        "max_tracking_error_after": float(np.max(err[after])),
        "max_tracking_error_after_rel_peak": float(np.max(err[after]) / peak),
        "tracking_error_at": {f"{s:g}": float(np.max(err[np.argmin(np.abs(t - s))])) for s in (0.0, 5.0, 10.0, 20.0)},
        "acc_vs_vel": {
            "max_gamma_dot_diff_after": float(np.max(np.abs(acc["gamma_dot"] - vel["gamma_dot"])[after])),
            "max_gamma_diff_deg": float(np.degrees(np.max(np.abs(acc["gamma"] - vel["gamma"])))),
            "max_sigma_diff": float(np.max(np.linalg.norm(acc["sigma"] - vel["sigma"], axis=1))),
            "max_Omega_diff": float(np.max(np.abs(acc["Omega"] - vel["Omega"]))),
        },
        "final_sigma_norm": {
            "acc": float(np.linalg.norm(acc["sigma"][-1])),
            "vel": float(np.linalg.norm(vel["sigma"][-1])),
            "cmg": float(np.linalg.norm(cm["sigma"][-1])),
        },
        "max_rel_Lr_minus_La_acc": float(np.max(_rel_diff(acc["L_a"], acc["L_r"], 1e-12))),
        "energy_used": {
            "acc": energy_used(t, acc["work_rate_abs"]),
            "vel": energy_used(t, vel["work_rate_abs"]),
            "cmg": energy_used(t, cm["work_rate_abs"]),
        },
        "max_work_rate": {"acc": float(np.max(acc["work_rate_abs"])), "cmg": float(np.max(cm["work_rate_abs"]))},
        "wheel_saturation": laws.wheel_speed_excursion(t, acc["Omega"], p["wheel_speed_limit"]),
    }
    early = t <= 30.0
    m["work_rate_mean_first_30s"] = {
        "acc": float(np.mean(acc["work_rate_abs"][early])),
        "cmg": float(np.mean(cm["work_rate_abs"][early])),
    }
    late = t >= 100.0  # empty for a run shorter than 100 s: not measured (None), not a NaN
    m["work_rate_mean_after_100s"] = {
        k: float(np.mean(r["work_rate_abs"][late])) if late.any() else None for k, r in (("acc", acc), ("cmg", cm))
    }
    h_nom = float(np.asarray(plant.params.J_s)[0]) * float(p["Omega0"])
    delta_scale = h_nom**6 / float(p["h_bar"]) ** 2
    m["delta_near_zero_intervals"] = {
        k: intervals(r["t"], r["delta"] / delta_scale < p["delta_tol"]) for k, r in (("acc", acc), ("cmg", cm))
    }
    ref = {"gimbal_rates_converge_after_s": "10-20", "K_gd": 1.0}
    checks = [
        claim(
            f"gimbal rates track (4.76) after {p['track_after']:g} s within 5 % of the peak",
            m["max_tracking_error_after_rel_peak"] <= 0.05,
            f"max |gd - gd_d| after {p['track_after']:g} s = {m['max_tracking_error_after']:.3g} rad/s = "
            f"{100 * m['max_tracking_error_after_rel_peak']:.2f} % of peak {peak:.3g} rad/s",
            ref="4.2.4, Fig 4.6",
        ),
        _saturation_check("acceleration law", m["wheel_saturation"]),
        *narrative_claims(
            m["delta_near_zero_intervals"]["acc"],
            m["delta_near_zero_intervals"]["cmg"],
            m["final_sigma_norm"]["cmg"],
            float(p["t_final"]),
            "acceleration law (4.83)",
            twice_expected="reproduced",  # docs/cmg-trapping.md: delta ~ 0 at 0-1.5 s, 12.2-12.3 s, 14.8-16.1 s
        ),
    ]
    rows = [
        Row(
            "tracking error after 20 s / peak",
            f"{100 * m['max_tracking_error_after_rel_peak']:.2f} %",
            "converged by 10-20 s",
        ),
        Row("max |gd_acc - gd_vel| after 20 s (rad/s)", f"{m['acc_vs_vel']['max_gamma_dot_diff_after']:.3g}", None),
        Row(
            "energy used acc / vel / CMG (J)",
            f"{m['energy_used']['acc']:.3g} / {m['energy_used']['vel']:.3g} / {m['energy_used']['cmg']:.3g}",
            "VSCMG large near singularity, CMG-like elsewhere",
        ),
    ]
    traj = {**acc, **_prefixed(vel, "vel_"), **_prefixed(cm, "cmg_")}
    return StudyResult(metrics=m, reference=ref, checks=checks, trajectory=traj, rows=rows)


# ----------------------------------------------------------------------------- null motions
NULL_CASES: dict[int, dict[str, Any]] = {
    1: {
        "gamma0_deg": [0, 0, 0, 0],
        "a_RW": 0,
        "a_CMG": 1,
        "compare": "cmg",
        "figure": "4.7",
        "claim": "identical to the CMG null motion; reaches (45, 45, -45, -45)",
    },
    2: {
        "gamma0_deg": [0, 0, 0, 2],
        "a_RW": 0,
        "a_CMG": 1,
        "compare": "cmg",
        "figure": "4.8",
        "claim": "VSCMG reaches the target; CMG stops short",
    },
    3: {
        "gamma0_deg": [0, 0, 0, 2],
        "a_RW": 1,
        "a_CMG": 1,
        "compare": None,
        "figure": "4.9",
        "claim": "close to the target, not as close as null-2; wheel speeds return toward Omega0",
    },
    4: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 0,
        "a_CMG": 1,
        "compare": "cmg",
        "figure": "4.10",
        "claim": "VSCMG reaches close to the target, CMG does not",
    },
    5: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 1,
        "a_CMG": 1,
        "compare": None,
        "figure": "4.11",
        "claim": "gimbals stall far from the target; wheel speeds stay near Omega0",
    },
    6: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 1,
        "a_CMG": 0,
        "compare": "rw",
        "figure": "4.12",
        "claim": "all wheel speeds reversed after ~60 s; pure RW null motion cannot do it",
    },
}


def run_null(case: int) -> Callable[[dict[str, Any], Context], StudyResult]:
    def run(params: dict[str, Any], ctx: Context) -> StudyResult:
        p = _common(params)
        for key in ("a_RW", "a_CMG"):
            if p[key] not in (0, 1):
                raise InputError(f"parameter {key} must be 0 or 1, got {p[key]!r}")
        plant = make_plant(pyramid_model_params(p["pyramid"]))
        n = plant.params.N
        gamma0 = np.radians(np.asarray(p["gamma0_deg"], float))
        Omega0 = np.full(n, float(p["Omega0"]))
        gamma_f = np.radians(np.asarray(p["gamma_f_deg"], float))
        Omega_f = Omega0 * float(p["Omega_f_factor"])
        spec = NULL_CASES[case]
        results: dict[str, dict[str, np.ndarray]] = {}
        for kind, label in (("vscmg", "vscmg"), (spec["compare"], spec["compare"])):
            if kind is None:
                continue
            law = _null_law(plant, p, Omega_f, gamma_f, kind)
            results[label] = _run(plant, law, *_start(plant, law, p, gamma0, Omega0), p, ctx, label)
        r = results["vscmg"]
        m: dict[str, Any] = {}
        I_inv_norm = float(np.linalg.norm(np.linalg.inv(np.asarray(plant.params.I_s)), 2))
        for label, res in results.items():
            H0 = res["H_N"][0]
            m[label] = {
                "final_gamma_deg": np.degrees(res["gamma"][-1]).tolist(),
                "final_gamma_error_deg": float(np.degrees(np.max(np.abs(res["gamma"][-1] - gamma_f)))),
                "final_Omega": res["Omega"][-1].tolist(),
                "final_Omega_error": float(np.max(np.abs(res["Omega"][-1] - Omega_f))),
                "max_gimbal_rate": float(np.max(np.abs(res["gamma_dot"]))),
                "max_wheel_torque": float(np.max(np.abs(res["u_s"]))),
                "max_hub_omega": float(np.max(np.linalg.norm(res["omega"], axis=1))),
                "max_null_residual": float(np.max(res["null_residual"])),
                "max_model_torque_norm": float(np.max(np.linalg.norm(res["L_a"], axis=1))),
                "momentum_drift_rel": float(
                    np.max(np.linalg.norm(res["H_N"] - H0, axis=1)) / max(np.linalg.norm(H0), 1e-12)
                ),
                # hub-rate bound from momentum conservation, [I] omega = H_B - h_gimbal - h_spin: the null
                # motion of the simplified [Q] holds h_spin fixed only for the commanded rates (the servo lags)
                # and ignores the gimbal-frame momentum J_g gd g_g, so |omega| <= |[I]^-1| (|dh_gimbal| + |dh_spin|)
                "omega_bound_gimbal_term": float(
                    I_inv_norm * np.max(np.linalg.norm(res["h_gimbal"] - res["h_gimbal"][0], axis=1))
                ),
                "omega_bound_spin_drift_term": float(
                    I_inv_norm * np.max(np.linalg.norm(res["h_spin"] - res["h_spin"][0], axis=1))
                ),
                "max_hub_torque": float(np.max(np.linalg.norm(res["hub_torque"], axis=1))),
                "energy_used": energy_used(res["t"], res["work_rate_abs"]),
                "wheel_saturation": laws.wheel_speed_excursion(res["t"], res["Omega"], p["wheel_speed_limit"]),
            }
            m[label]["omega_bound"] = (
                m[label]["omega_bound_gimbal_term"] + m[label]["omega_bound_spin_drift_term"] + OMEGA_ROUNDOFF
            )
        checks = [
            Check(
                "commanded motion lies in the null space of [Q]",
                m["vscmg"]["max_null_residual"] <= 1e-9,
                f"max |[Q] eta_dot| / (|[Q]| |eta_dot|) = {m['vscmg']['max_null_residual']:.2e} (bound 1e-9)",
            ),
            Check(
                "hub rate within the bound of the terms the simplified [Q] ignores",
                m["vscmg"]["max_hub_omega"] <= m["vscmg"]["omega_bound"],
                f"max |omega| = {m['vscmg']['max_hub_omega']:.3e} rad/s <= |[I]^-1| (max|d h_gimbal| + max|d h_spin|) = "
                f"{m['vscmg']['omega_bound_gimbal_term']:.3e} + {m['vscmg']['omega_bound_spin_drift_term']:.3e} rad/s",
            ),
            _saturation_check("VSCMG null motion", m["vscmg"]["wheel_saturation"]),
        ]
        checks += _null_claim_checks(case, m, results, p)
        rows = [
            Row(
                "final gamma (deg) VSCMG",
                str(np.round(m["vscmg"]["final_gamma_deg"], 2).tolist()),
                str(p["gamma_f_deg"]) if p["a_CMG"] else "free (a_CMG = 0)",
                spec["claim"],
            ),
            Row(
                "final Omega (rad/s) VSCMG",
                str(np.round(m["vscmg"]["final_Omega"], 3).tolist()),
                str(np.round(Omega_f, 3).tolist()) if p["a_RW"] else "free (a_RW = 0)",
            ),
            Row("max hub |omega| (rad/s)", f"{m['vscmg']['max_hub_omega']:.2e}", "0 (no torque on the hub)"),
        ]
        if spec["compare"]:
            o = spec["compare"]
            rows.append(Row(f"final gamma (deg) {o.upper()}", str(np.round(m[o]["final_gamma_deg"], 2).tolist()), None))
            rows.append(Row(f"final Omega (rad/s) {o.upper()}", str(np.round(m[o]["final_Omega"], 3).tolist()), None))
        traj = dict(r)
        for label, res in results.items():
            if label != "vscmg":
                traj.update(_prefixed(res, f"{label}_"))
        return StudyResult(
            metrics=m,
            reference={"claim": spec["claim"], "figure": spec["figure"]},
            checks=checks,
            trajectory=traj,
            rows=rows,
        )

    return run


def _null_claim_checks(
    case: int, m: dict[str, Any], results: dict[str, dict[str, np.ndarray]], p: dict[str, Any]
) -> list[Check]:
    v = m["vscmg"]
    if case == 1:
        c = results["cmg"]
        diff = float(np.max(np.abs(results["vscmg"]["gamma"] - c["gamma"])))
        return [
            claim(
                "null-1 equals the CMG null motion",
                diff < 1e-6 and v["final_gamma_error_deg"] < 1.0,
                f"max |gamma_VSCMG - gamma_CMG| = {np.degrees(diff):.2e} deg; final error {v['final_gamma_error_deg']:.3f} deg",
                ref="4.3.2, Fig 4.7",
            )
        ]
    if case in (2, 4):
        c = m["cmg"]
        return [
            claim(
                f"null-{case}: VSCMG gets closer to the target than the CMG",
                v["final_gamma_error_deg"] < c["final_gamma_error_deg"],
                f"final max gimbal error VSCMG {v['final_gamma_error_deg']:.2f} deg, CMG {c['final_gamma_error_deg']:.2f} deg",
                ref=f"4.3.2, Fig {'4.8' if case == 2 else '4.10'}",
            ),
            claim(
                f"null-{case}: the VSCMG null motion reaches (very close to) the target",
                v["final_gamma_error_deg"] < 5.0,
                f"final max gimbal error {v['final_gamma_error_deg']:.2f} deg at {float(p['t_final']):g} s ('very close' "
                "read as < 5 deg)",
                ref=f"4.3.2, Fig {'4.8' if case == 2 else '4.10'}",
                expected="reproduced" if case == 2 else "not reproduced",
                why=""
                if case == 2
                else "from gamma = (0, 0, 0, 20) deg with a_RW = 0 the gimbals are still 22 deg "
                "from the target at 60 s; the text gives no number and the cause is not identified",
            ),
        ]
    if case == 3:
        return [
            claim(
                "null-3: with a_RW = 1 the gimbals reach the target and the wheels return to their speed",
                v["final_gamma_error_deg"] < 5.0 and v["final_Omega_error"] < 0.01 * float(p["Omega0"]),
                f"final max gimbal error {v['final_gamma_error_deg']:.2f} deg (< 5 asked), wheel speeds "
                f"{np.round(v['final_Omega'], 3).tolist()} rad/s",
                ref="4.3.2, Fig 4.9",
            )
        ]
    if case == 5:
        return [
            claim(
                "null-5: gimbals stall far from the target",
                v["final_gamma_error_deg"] > 10.0,
                f"final max gimbal error {v['final_gamma_error_deg']:.2f} deg; wheel-speed error {v['final_Omega_error']:.3g} rad/s",
                ref="4.3.2, Fig 4.11",
            )
        ]
    if case == 6:
        rw = m["rw"]
        return [
            claim(
                "null-6: wheel speeds reversed by the VSCMG null motion, not by the pure RW null motion",
                v["final_Omega_error"] < 0.05 * float(p["Omega0"]) < rw["final_Omega_error"],
                f"final max |Omega - Omega_f| VSCMG {v['final_Omega_error']:.3g}, pure RW {rw['final_Omega_error']:.3g} rad/s",
                ref="4.3.2, Fig 4.12",
            )
        ]
    return []


# ----------------------------------------------------------------------------- registration
_VEL = {**TABLE_4_1, **CMG_BASELINE, **NUMERICS, "t_final": 500.0}


# ----------------------------------------------------------------------------- figures
# The dissertation's figures this module's studies redraw: panels name the recorded signals
# (a run's signals are ``<run>_<name>`` in the study's trajectory; see viz.figures.Panel).
_CMP = ("cmg_", "rw_")
_GAMMA = Panel("gimbal angles gamma", ("gamma",) + tuple(c + "gamma" for c in _CMP), "gamma (deg)", "deg")
_GDOT = Panel("gimbal rates gammadot", ("gamma_dot",) + tuple(c + "gamma_dot" for c in _CMP), "gammadot (rad/s)")
_WHEEL = Panel("RW spin speeds Omega", ("Omega",) + tuple(c + "Omega" for c in _CMP), "Omega (rad/s)")
_US = Panel("RW motor torques u_s", ("u_s",) + tuple(c + "u_s" for c in _CMP), "u_s (N m)")
FIGURES_VSCMG_VELOCITY: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.4",
        "Spacecraft Information of gammadot Based Steering Law",
        (
            Panel("determinant delta", ("delta", "cmg_delta"), "delta"),
            Panel("orthogonality index O", ("O", "cmg_O"), "O"),
            Panel("MRP attitude sigma", ("sigma", "cmg_sigma"), "sigma"),
            Panel("body angular velocity omega", ("omega", "cmg_omega"), "omega (rad/s)"),
        ),
    ),
    FigureSpec(
        "4.5",
        "VSCMG Information of gamma Based Steering Law",
        (_GAMMA, _GDOT, Panel("CMG law: required L_r and actual L_a", ("cmg_L_r", "cmg_L_a"), "L (N m)"), _WHEEL),
    ),
)
FIGURES_VSCMG_ACCELERATION: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.6",
        "Gimbal Acceleration Based Steering Law Simulation",
        (
            Panel("gimbal rates gammadot (start)", ("gamma_dot", "vel_gamma_dot"), "gammadot (rad/s)", xmax=20.0),
            Panel("gimbal rates gammadot (after 10 s)", ("gamma_dot", "vel_gamma_dot"), "gammadot (rad/s)", xmin=10.0),
            Panel("gimbal angles gamma", ("gamma", "vel_gamma"), "gamma (deg)", "deg"),
            Panel("absolute work rate Wdot (4.96)", ("work_rate_abs", "cmg_work_rate_abs"), "Wdot (W)"),
        ),
    ),
)
FIGURES_VSCMG_NULL_1: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.7",
        "VSCMG Null Motion Simulation No. 1",
        (_GAMMA, Panel("determinant delta", ("delta", "cmg_delta"), "delta")),
    ),
)
FIGURES_VSCMG_NULL_2: tuple[FigureSpec, ...] = (
    FigureSpec("4.8", "VSCMG Null Motion Simulation No. 2", (_GAMMA, _GDOT, _WHEEL, _US)),
)
FIGURES_VSCMG_NULL_3: tuple[FigureSpec, ...] = (
    FigureSpec("4.9", "VSCMG Null Motion Simulation No. 3", (_GAMMA, _WHEEL, _US)),
)
FIGURES_VSCMG_NULL_4: tuple[FigureSpec, ...] = (
    FigureSpec("4.10", "VSCMG Null Motion Simulation No. 4", (_GAMMA, _GDOT, _WHEEL, _US)),
)
FIGURES_VSCMG_NULL_5: tuple[FigureSpec, ...] = (
    FigureSpec("4.11", "VSCMG Null Motion Simulation No. 5", (_GAMMA, _WHEEL)),
)
FIGURES_VSCMG_NULL_6: tuple[FigureSpec, ...] = (
    FigureSpec("4.12", "VSCMG Null Motion Simulation No. 6", (_GAMMA, _GDOT, _WHEEL, _US)),
)
NULL_FIGURES = {
    1: FIGURES_VSCMG_NULL_1,
    2: FIGURES_VSCMG_NULL_2,
    3: FIGURES_VSCMG_NULL_3,
    4: FIGURES_VSCMG_NULL_4,
    5: FIGURES_VSCMG_NULL_5,
    6: FIGURES_VSCMG_NULL_6,
}


register(
    Study(
        name="vscmg-velocity",
        cost=9.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 5.0},
        ref="4.3.1, Table 4.1, Figs 4.4-4.5",
        summary="VSCMG velocity steering (4.69) vs classical CMG SRSL (4.92)-(4.95) on MuJoCo, plus the "
        "velocity-level simulation",
        params=_VEL,
        run=run_velocity,
        figures=FIGURES_VSCMG_VELOCITY,
    )
)
register(
    Study(
        name="vscmg-acceleration",
        cost=7.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 22.0},
        ref="4.2.4, 4.3.1, Fig 4.6",
        summary="VSCMG acceleration steering (4.83), K_gd = 1, full inertias, on MuJoCo",
        params={**_VEL, "track_after": 20.0},
        run=run_acceleration,
        figures=FIGURES_VSCMG_ACCELERATION,
        requires=later_window("track_after"),
    )
)
for _case, _spec in NULL_CASES.items():
    register(
        Study(
            name=f"vscmg-null-{_case}",
            cost=1.0 if _case == 6 else 0.5,  # s on the 2-core development machine (scheduling only)
            quick={"t_final": 4.0},
            ref=f"4.3.2, Fig {_spec['figure']}",
            summary=f"VSCMG null motion (4.91) no. {_case}: {_spec['claim']}",
            params={
                "sigma0": [0.0, 0.0, 0.0],
                "omega0": [0.0, 0.0, 0.0],
                "gamma0_deg": _spec["gamma0_deg"],
                "gamma_f_deg": [45.0, 45.0, -45.0, -45.0],
                "Omega0": 14.4,
                "Omega_f_factor": -1.0 if _case == 6 else 1.0,
                "a_RW": _spec["a_RW"],
                "a_CMG": _spec["a_CMG"],
                "k_e": 0.1,
                "Ws": 2.0,
                "Wg": 1.0,
                "K": 0.0,
                "P": [0.0, 0.0, 0.0],
                **CMG_BASELINE,
                **NUMERICS,
                "t_final": 100.0 if _case == 6 else 60.0,
            },
            run=run_null(_case),
            figures=NULL_FIGURES[_case],
        )
    )
