"""vscmg-tracking: the VSCMG tracking formulation (4.41)-(4.57) on the MuJoCo spacecraft.

The text derives the stability constraint (4.53) for tracking a reference (sigma relative to R, delta omega
(4.41), the Lyapunov function (4.45), V-dot = -delta omega^T [P] delta omega (4.49), [D] = D1 - D2 + D3 + D4 with
the reference term D4 (4.52e), L_r of (4.54)) and states that it guarantees global asymptotic stability
((4.55)-(4.57)); it simulates only the regulator. Here the spacecraft of Table 4.1 (the pyramid reading of
chapter 4) tracks a slewing reference of ours (``eqv.trajectories.SlewingReference``) with a law that meets
(4.53) exactly (:class:`eqv.vscmg.closed_loop.TrackingLaw`: the velocity law (4.69) steers the gimbals,
the commanded wheel and gimbal accelerations are corrected to satisfy (4.53) with its [B] gamma-ddot term).

Verifications: the command meets (4.53); MuJoCo's tracking errors equal the designed error dynamics (4.50)
integrated independently (``eqv.reference.tracking_error_dynamics``: scipy, with [I](t) (4.36) and its rate
(4.48) from the recorded gimbal motion; no reference, no VSCMG command, no MuJoCo); V(t) - V(0) equals
-integral delta omega^T [P] delta omega (4.49). Claims: V never increases, and the errors decay.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from eqv.lab.studies.chapter4 import NUMERICS, TABLE_4_1, pyramid_model_params
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, limit, param, register, require
from eqv.metrics import rate_identity_errors
from eqv.reference import tracking_error_dynamics
from eqv.sim import Trajectory
from eqv.trajectories import SlewingReference
from eqv.vscmg.closed_loop import TrackingLaw, make_plant, run_mujoco, start_state
from eqv.vscmg.model import inertia_rate, total_inertia
from viz.figures import FigureSpec, Panel


@dataclass(frozen=True)
class Params:
    """vscmg-tracking's parameters: Table 4.1's spacecraft, state and gains; the reference and numerics ours."""

    sigma0: list = param(
        list(TABLE_4_1["sigma0"]), "initial MRP attitude sigma_B/N(0)", dissertation=TABLE_4_1["sigma0"]
    )
    omega0: list = param(list(TABLE_4_1["omega0"]), "rad/s: initial hub rate", dissertation=TABLE_4_1["omega0"])
    gamma0_deg: list = param(list(TABLE_4_1["gamma0_deg"]), "deg: initial gimbal angles (gimbals at rest)")
    Omega0: float = param(TABLE_4_1["Omega0"], "rad/s: initial wheel speeds", dissertation=TABLE_4_1["Omega0"])
    K: float = param(TABLE_4_1["K"], "N m: attitude gain K of (4.45)", dissertation=TABLE_4_1["K"])
    P: list = param(list(TABLE_4_1["P"]), "N m s: rate gains [P] (diagonal) of (4.49)", dissertation=TABLE_4_1["P"])
    Ws0: float = param(TABLE_4_1["Ws0"], "weight W_s0 of the RW modes (4.72) of the gimbal steering")
    Wg: float = param(TABLE_4_1["Wg"], "weight W_g of the gimbals (4.72)")
    mu: float = param(TABLE_4_1["mu"], "RW-mode weight decay mu of (4.72)")
    K_gd: float = param(20.0, "1/s: gimbal-rate gain toward the velocity law's rates (ours)")
    gimbal_weight: float = param(1e-2, "metric weight of the gimbal accelerations against the wheels' (ours)")
    ref_amplitude: list = param([0.2, 0.1, 0.15], "amplitudes of the reference MRPs sigma_R/N,i(t) (ours)")
    ref_frequency: list = param([0.3, 0.5, 0.2], "rad/s: angular frequencies of the reference MRPs")
    ref_phase: list = param([0.0, 1.0, 2.0], "rad: phases of the reference MRPs")
    ref_offset: list = param([0.0, 0.0, 0.0], "offsets of the reference MRPs")
    dt: float = param(0.05, "s: fixed RK4 step (chapter 4's)")
    t_final: float = param(20.0, "s: simulated time")
    t_verify: float = param(5.0, "s: window of the convergence check (the run again at dt / 2)")
    record_every: int = param(1, "steps between recorded states")
    pyramid: str = param(NUMERICS["pyramid"], "reading of the missing Fig 4.3 (chapter 4's best-scoring)")
    wheel_speed_limit: float = param(
        NUMERICS["wheel_speed_limit"], "rad/s: wheel-speed limit (reported, never clipped)"
    )
    rest_ratio: float = param(0.05, "|error(t_f)| / |error(0)| below which the errors count as decayed")
    independent_tolerance: float = param(1e-5, "1, rad/s: agreement asked at dt / 2 of MuJoCo against (4.50)")


#: Why the decay claim is not evaluable at the default length (the long runs: sweeps/vscmg-tracking-reference.json).
WHY_SHORT = (
    "the default run (20 s, kept short for eqv run all) ends before the errors, which decay at the slow mode of "
    "(4.50) + (2.61) with Table 4.1's gains, can reach 5 % of their initial size; the sweep "
    "vscmg-tracking-reference runs 120 s over the reference's amplitude (ours), docs/sweeps.md reports what it measured"
)


def _reference(p: dict[str, Any]) -> SlewingReference:
    return SlewingReference(
        amplitude=p["ref_amplitude"], frequency=p["ref_frequency"], phase=p["ref_phase"], offset=p["ref_offset"]
    )


def _simulate(p: dict[str, Any], ctx: Context) -> tuple[Any, dict[str, np.ndarray]]:
    plant = make_plant(pyramid_model_params(p["pyramid"]))
    law = TrackingLaw(
        plant.params,
        _reference(p),
        K=p["K"],
        P=p["P"],
        K_gd=p["K_gd"],
        Ws0=p["Ws0"],
        Wg=p["Wg"],
        mu=p["mu"],
        gimbal_weight=p["gimbal_weight"],
    )
    n = plant.params.N
    q0, v0 = start_state(
        plant,
        law,
        sigma0=p["sigma0"],
        omega0=p["omega0"],
        gamma0=np.radians(p["gamma0_deg"]),
        Omega0=np.full(n, float(p["Omega0"])),
    )
    r = run_mujoco(
        plant,
        law,
        q0,
        v0,
        t_final=p["t_final"],
        dt=p["dt"],
        record_every=p["record_every"],
        servo_gain=p["K_gd"],  # unused: the law commands accelerations
        sinks=ctx.sinks_for("mujoco"),
        progress=ctx.progress,
    )
    return plant, r


def _independent(plant: Any, p: dict[str, Any], r: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """(4.50) + (2.61) by scipy with [I](t), [I-dot](t) from cubic splines of the recorded gimbal motion."""
    t = r["t"]
    gam, gd = CubicSpline(t, r["gamma"]), CubicSpline(t, r["gamma_dot"])
    par = plant.params
    return tracking_error_dynamics(
        lambda s: total_inertia(par, gam(s)),  # (4.36)
        lambda s: inertia_rate(par, gam(s), gd(s)),  # (4.48)
        float(p["K"]),
        np.diag(np.asarray(p["P"], float)),
        r["sigma_BR"][0],
        r["delta_omega"][0],
        t,
    )


def _rate(t: np.ndarray, x: np.ndarray) -> float:
    """Exponential decay rate of x between the first and last sample (1/s)."""
    return float(-np.log(x[-1] / x[0]) / (t[-1] - t[0]))


def _slow_mode(I: np.ndarray, K: float, P: np.ndarray) -> float:
    """Slowest decay rate of (4.50) + (2.61) linearised at sigma = delta omega = 0 with [I] frozen: the
    eigenvalues of [[0, 1/4 1], [-K [I]^-1, -[I]^-1 [P]]] (an independent prediction of how fast the errors go)."""
    Ii = np.linalg.inv(I)
    A = np.block([[np.zeros((3, 3)), 0.25 * np.eye(3)], [-K * Ii, -Ii @ np.diag(P)]])
    return float(np.min(-np.linalg.eigvals(A).real))


def _errors(plant: Any, p: dict[str, Any], r: dict[str, np.ndarray], t_end: float) -> tuple[float, float]:
    """Largest differences of MuJoCo's sigma_B/R and delta omega from the independent (4.50) up to t_end."""
    keep = r["t"] <= t_end + 1e-12
    rr = {k: v[keep] for k, v in r.items()}
    ind = _independent(plant, p, rr)
    return float(np.abs(rr["sigma_BR"] - ind["sigma"]).max()), float(
        np.abs(rr["delta_omega"] - ind["delta_omega"]).max()
    )


def _convergence(plant: Any, p: dict[str, Any], r: dict[str, np.ndarray], ctx: Context) -> dict[str, Any]:
    """The errors against (4.50) on [0, t_verify] at dt (the run) and at dt / 2 (a second run)."""
    tv = float(p["t_verify"])
    q = {**p, "t_final": tv, "dt": float(p["dt"]) / 2}  # samples twice as dense: the splines converge too
    _, r2 = _simulate(q, Context(progress=False))
    e1, e2 = _errors(plant, p, r, tv), _errors(plant, q, r2, tv)
    keep = r["t"] <= tv + 1e-12
    v1 = rate_identity_errors(r["t"][keep], *(x[keep] for x in _lyapunov(plant, p, r)))[0]
    v2 = rate_identity_errors(r2["t"], *_lyapunov(plant, q, r2))[0]
    return {
        "at_dt": list(e1),
        "at_half_dt": list(e2),
        "ratio": [a / b for a, b in zip(e1, e2)],
        "V_identity_at_dt": v1,
        "V_identity_at_half_dt": v2,
    }


def _lyapunov(plant: Any, p: dict[str, Any], r: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """V (4.45) with the total inertia (4.36) and its designed rate (4.49) along a recorded run."""
    s, dw = r["sigma_BR"], r["delta_omega"]
    I_tot = total_inertia(plant.params, r["gamma"])
    V = 0.5 * np.einsum("ti,tij,tj->t", dw, I_tot, dw) + 2 * float(p["K"]) * np.log1p(np.sum(s * s, axis=1))  # (4.45)
    return V, -np.einsum("ti,i,ti->t", dw, np.asarray(p["P"], float), dw)  # (4.49)


def _metrics(plant: Any, p: dict[str, Any], r: dict[str, np.ndarray]) -> dict[str, Any]:
    t, s, dw = r["t"], r["sigma_BR"], r["delta_omega"]
    I_tot = total_inertia(plant.params, r["gamma"])
    V, Vdot = _lyapunov(plant, p, r)
    sn, wn = np.linalg.norm(s, axis=1), np.linalg.norm(dw, axis=1)
    half = t >= t[-1] / 2
    above = np.flatnonzero((sn >= float(p["rest_ratio"]) * sn[0]) | (wn >= float(p["rest_ratio"]) * wn[0]))
    rest_from = None if len(above) and above[-1] == len(t) - 1 else float(t[above[-1] + 1] if len(above) else t[0])
    return {
        "errors_below_rest_from_s": rest_from,  # both below rest_ratio of their initial size from then on
        "constraint_4_53_max_residual": float(np.abs(r["L_a"] - r["L_r"]).max()),
        "max_abs_L_r": float(np.abs(r["L_r"]).max()),
        "V_identity_4_49": list(rate_identity_errors(t, V, Vdot)),
        "V_largest_rise_relative": float(max(np.max(np.diff(V)), 0.0) / V[0]),
        "V_final_over_V0": float(V[-1] / V[0]),
        "sigma_final_over_initial": float(sn[-1] / sn[0]),
        "delta_omega_final_over_initial": float(wn[-1] / wn[0]),
        "late_decay_rate_sigma": _rate(t[half], sn[half]),
        "late_decay_rate_delta_omega": _rate(t[half], wn[half]),
        "linearised_slow_mode_rate": _slow_mode(I_tot[-1], float(p["K"]), np.asarray(p["P"], float)),
        "max_abs_Omega": float(np.abs(r["Omega"]).max()),
        "max_abs_gamma_dot": float(np.abs(r["gamma_dot"]).max()),
        "V": V,
        "Vdot": Vdot,
    }


def _checks(p: dict[str, Any], m: dict[str, Any]) -> list[Check]:
    tol, rest = float(p["independent_tolerance"]), float(p["rest_ratio"])
    fine, coarse = m["V_identity_4_49"]
    decayed = m["sigma_final_over_initial"] < rest and m["delta_omega_final_over_initial"] < rest
    growing = not (m["late_decay_rate_sigma"] > 0 and m["late_decay_rate_delta_omega"] > 0)
    c = m["convergence"]
    return [
        Check(
            "the command meets the tracking constraint (4.53) to 1e-10 of max |L_r|",
            m["constraint_4_53_max_residual"] <= 1e-10 * m["max_abs_L_r"],
            f"max |[D0] Omega-dot + [B] gamma-ddot + [D] gamma-dot - L_r| = {m['constraint_4_53_max_residual']:.1e} "
            f"(max |L_r| {m['max_abs_L_r']:.3g} N m)",
        ),
        Check(
            f"MuJoCo's tracking errors converge to the error dynamics (4.50) + (2.61) integrated independently: "
            f"within {tol:g} at dt / 2 and >= 4x closer than at dt",
            max(c["at_half_dt"]) <= tol and min(c["ratio"]) >= 4.0,
            f"over the first {float(p['t_verify']):g} s: sigma {c['at_dt'][0]:.1e} -> {c['at_half_dt'][0]:.1e}, "
            f"delta omega {c['at_dt'][1]:.1e} -> {c['at_half_dt'][1]:.1e} rad/s (x{c['ratio'][0]:.1f}, "
            f"x{c['ratio'][1]:.1f}); [I](t), [I-dot](t) from splines of the recorded gimbals",
        ),
        Check(
            f"V(t) - V(0) equals -int delta omega^T [P] delta omega (4.49): within {tol:g} of V(0) at dt / 2 and >= 4x "
            "closer than at dt (the integration's error: every other sample gives the same)",
            c["V_identity_at_half_dt"] <= tol and c["V_identity_at_dt"] >= 4.0 * c["V_identity_at_half_dt"],
            f"over the first {float(p['t_verify']):g} s: {c['V_identity_at_dt']:.1e} -> {c['V_identity_at_half_dt']:.1e} "
            f"of V(0); over the whole run at dt {fine:.1e} ({coarse:.1e} on every other sample)",
        ),
        limit(
            f"wheel speeds within {float(p['wheel_speed_limit']):g} rad/s (chapter 4's limit)",
            m["max_abs_Omega"] <= float(p["wheel_speed_limit"]),
            f"max |Omega| {m['max_abs_Omega']:.1f} rad/s: the correction that meets (4.53) exactly puts what the "
            "gimbals do not deliver on the wheels",
        ),
        claim(
            "V-dot = -delta omega^T [P] delta omega <= 0 along the tracking motion (4.49): V never increases",
            m["V_largest_rise_relative"] <= 1e-12,
            f"largest rise of V (4.45) between samples {m['V_largest_rise_relative']:.1e} of V(0), V from MuJoCo's "
            f"states; V(t_f) / V(0) = {m['V_final_over_V0']:.2e}",
            ref="4.2.1, (4.45), (4.49)",
        ),
        claim(
            f"(4.53) gives global asymptotic stability: sigma and delta omega -> 0 (below {rest:g} of their initial "
            "size by t_f)",
            True if decayed else (None if growing is False else False),
            f"|sigma_B/R(t_f)| / |sigma_B/R(0)| = {m['sigma_final_over_initial']:.3f}, |delta omega(t_f)| / "
            f"|delta omega(0)| = {m['delta_omega_final_over_initial']:.3f}; over the second half |sigma| decays at "
            f"{m['late_decay_rate_sigma']:.4f} 1/s, |delta omega| at {m['late_decay_rate_delta_omega']:.4f} 1/s, the "
            f"slow mode of (4.50) + (2.61) linearised at [I](t_f) at {m['linearised_slow_mode_rate']:.4f} 1/s (at that "
            f"rate {rest:g} of the initial size takes {np.log(1 / rest) / m['linearised_slow_mode_rate']:.0f} s)"
            + ("" if decayed else " (not evaluable: the run ends first, the errors still decaying)"),
            ref="4.2.1, (4.55)-(4.57)",
            expected="not evaluable",
            why=WHY_SHORT,
        ),
    ]


def run(params: dict[str, Any], ctx: Context) -> StudyResult:
    """vscmg-tracking: one MuJoCo run, its metrics, checks and rows."""
    plant, r = _simulate(params, ctx)
    m = _metrics(plant, params, r)
    m["convergence"] = _convergence(plant, params, r, ctx)
    V, Vdot = m.pop("V"), m.pop("Vdot")
    keep = ("t", "sigma_BR", "delta_omega", "omega_r", "gamma", "gamma_dot", "Omega", "L_r")
    run = Trajectory.of("vscmg", **{k: r[k] for k in keep}, V=V, Vdot=Vdot)
    rows = [
        Row("constraint (4.53) residual (N m)", m["constraint_4_53_max_residual"], 0.0),
        Row("|sigma(t_f)| / |sigma(0)|", m["sigma_final_over_initial"], "-> 0"),
        Row("|delta omega(t_f)| / |delta omega(0)|", m["delta_omega_final_over_initial"], "-> 0"),
        Row("max |MuJoCo - (4.50)| sigma at dt / 2", m["convergence"]["at_half_dt"][0], None, "first t_verify s"),
        Row("late decay rate of |sigma| (1/s)", m["late_decay_rate_sigma"], None, "linearised slow mode in the note"),
        Row("max |Omega| (rad/s)", m["max_abs_Omega"], None, "wheels absorb what the gimbals do not"),
    ]
    ref = {"V_dot": "-delta omega^T [P] delta omega (4.49)", "stability": "global asymptotic (4.57)"}
    return StudyResult(m, ref, _checks(params, m), {"vscmg": run}, rows, main="vscmg")


def _requires(params: dict[str, Any]) -> None:
    require(0 < float(params["rest_ratio"]) < 1, f"rest_ratio = {params['rest_ratio']} must be in (0, 1)")
    require(
        0 < float(params["t_verify"]) <= float(params["t_final"]),
        f"t_verify = {params['t_verify']} must be in (0, t_final = {params['t_final']}]",
    )
    require(
        float(params["K_gd"]) * float(params["dt"]) <= 2.0,
        f"K_gd dt = {float(params['K_gd']) * float(params['dt']):g} must be <= 2 (RK4's stability on the gimbal lag)",
    )


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "vscmg-tracking",
        "VSCMG tracking (4.53) of a slewing reference (no figure in the dissertation)",
        (
            Panel("MRP tracking error sigma_B/R", (("vscmg", "sigma_BR"),), "sigma"),
            Panel("rate error delta omega (4.41)", (("vscmg", "delta_omega"),), "delta omega (rad/s)"),
            Panel("Lyapunov function V (4.45)", (("vscmg", "V"),), "ln V", "ln"),
            Panel("wheel speeds Omega", (("vscmg", "Omega"),), "Omega (rad/s)"),
        ),
    ),
)

register(
    Study(
        name="vscmg-tracking",
        cost=5.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 4.0, "t_verify": 2.0},
        ref="4.2.1, (4.41)-(4.57)",
        summary="VSCMG tracking constraint (4.53) met exactly on MuJoCo: error dynamics (4.50), V-dot (4.49)",
        params=Params(),
        run=run,
        figures=FIGURES,
        requires=_requires,
    )
)
