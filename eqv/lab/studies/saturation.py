"""mrp-saturated-stability: the stability condition (2.89)-(2.90) of the saturated MRP law (2.88) and K = 0
detumbling (2.3.4.2), on MuJoCo.

The text: with the saturated law (2.88) "stability ... is guaranteed if V-dot in Eq. (2.86) can be kept
negative"; a conservative condition is K |sigma_i| <= u_max,i (2.89), i.e. K <= u_max,i since |sigma| <= 1
(2.90); "it is not a necessary condition"; "one could set K = 0 and be guaranteed global asymptotic
stability" (stopping the tumble "without regard to the final attitude"); with K > u_max, V-dot > 0 "may
indeed be locally violated for finite periods of time", yet the body typically still comes to rest.

Three runs of the Table 2.1 body and gains with u_max = 1 N m (the dissertation's): K = 0, a K below u_max
and a K above it (both chosen by us: the dissertation's own run, K = 7.11, is ``mrp-saturated``). Each run
is chapter 2's loop (:func:`eqv.lab.mrp_feedback.run_loops`: MuJoCo with located kinks and shadow
switches, and the independent scipy integration).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv.lab.mrp_feedback import Loop, Table21Body, run_loops
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, param, register, require, runs_of
from viz.figures import FigureSpec, Panel


@dataclass(frozen=True)
class Params(Table21Body):
    """mrp-saturated-stability's parameters: Table 2.1's body, state and rate gains, the saturation of Fig 2.6,
    the two attitude gains about it and the rest criterion (ours), and the RK4 step and run (ours)."""

    u_max: float = param(1.0, "N m: control saturation per axis of (2.88)", dissertation=1.0)
    K_below: float = param(0.5, "N m: attitude gain K of the run that meets the stability condition K <= u_max (2.90)")
    K_above: float = param(2.0, "N m: attitude gain K of the run that violates K <= u_max (2.90)")
    rest_ratio: float = param(1e-4, "|omega(t_f)| / |omega(0)| below which the K = 0 run counts as detumbled")
    dt: float = param(0.05, "s: fixed RK4 step")
    t_final: float = param(150.0, "s: simulated time")
    record_every: int = param(2, "steps between recorded states")
    independent_tolerance: float = param(
        1e-6, "rad, rad/s: agreement asked of MuJoCo against the independent integration"
    )


#: The runs: label -> the parameter holding its K (None: K = 0).
RUNS: dict[str, str | None] = {"K0": None, "below": "K_below", "above": "K_above"}


def _run_ctx(ctx: Context, label: str) -> Context:
    """A context whose live sinks are named after the run (the loop asks for "mujoco")."""
    factory = ctx.sink_factory
    return Context(
        out_dir=ctx.out_dir,
        sinks=ctx.sinks,
        progress=ctx.progress,
        sink_factory=None if factory is None else (lambda _label: factory(label)),
    )


def _gain(params: dict[str, Any], key: str | None) -> float:
    return 0.0 if key is None else float(params[key])


def _loops(params: dict[str, Any], ctx: Context) -> dict[str, Loop]:
    out: dict[str, Loop] = {}
    for label, key in RUNS.items():
        (res,) = run_loops([{**params, "K": _gain(params, key)}], _run_ctx(ctx, label))
        if isinstance(res, Exception):
            raise res
        out[label] = res
    return out


def _largest_rise(V: np.ndarray) -> float:
    """Largest increase of V between consecutive samples, relative to V(0) (0 when V never rises)."""
    return float(max(np.max(np.diff(V)), 0.0) / V[0])


def _run_metrics(params: dict[str, Any], loop: Loop) -> dict[str, Any]:
    arrays, ind = loop
    t, sigma, omega, u, V = (arrays[k] for k in ("t", "sigma", "omega", "u", "V"))
    u_max = float(params["u_max"])
    sat = np.any(np.abs(u) >= u_max * (1 - 1e-12), axis=1)
    last_sat = float(t[np.where(sat)[0][-1]]) if sat.any() else 0.0
    after = t >= last_sat
    rise = np.diff(V) > 0
    return {
        "V_largest_rise_relative": _largest_rise(V),
        "time_V_rises_s": float(np.sum(np.diff(t)[rise])),
        "V_rises_after_last_saturation": bool(np.any(rise[after[1:]])),
        "max_Vdot_2_86": float(np.max(arrays["Vdot"])),
        "last_saturated_sample_s": last_sat,
        "saturated_at_end": bool(sat[-1]),
        "final_omega_over_initial": float(np.linalg.norm(omega[-1]) / np.linalg.norm(omega[0])),
        "final_sigma_norm": float(np.linalg.norm(sigma[-1])),
        "final_principal_angle_deg": float(np.degrees(4 * np.arctan(np.linalg.norm(sigma[-1])))),
        "max_abs_u": float(np.abs(u).max()),
        "shadow_switches": int(len(ind["switch_times"])),
        "max_attitude_difference_independent": float(np.max(np.abs(sigma - ind["sigma"]))),
        "max_omega_difference_independent": float(np.max(np.abs(omega - ind["omega"]))),
    }


def _short(r: dict[str, Any]) -> str:
    return (
        " (not evaluable: the control is still saturated at the end of the run; raise t_final)"
        if r["saturated_at_end"]
        else ""
    )


def _checks(params: dict[str, Any], m: dict[str, dict[str, Any]]) -> list[Check]:
    u_max, tol, rest = float(params["u_max"]), float(params["independent_tolerance"]), float(params["rest_ratio"])
    Kb, Ka = float(params["K_below"]), float(params["K_above"])
    out = [
        Check(
            f"MuJoCo agrees with the independent integration to {tol:g} in every run",
            all(
                r["max_attitude_difference_independent"] <= tol and r["max_omega_difference_independent"] <= tol
                for r in m.values()
            ),
            "; ".join(
                f"{k}: sigma {r['max_attitude_difference_independent']:.1e}, omega {r['max_omega_difference_independent']:.1e}"
                for k, r in m.items()
            ),
        ),
        Check(
            "|u_i| <= u_max throughout every run",
            all(r["max_abs_u"] <= u_max * (1 + 1e-12) for r in m.values()),
            ", ".join(f"{k}: {r['max_abs_u']:.12g}" for k, r in m.items()),
        ),
    ]
    b, a, z = m["below"], m["above"], m["K0"]
    out += [
        claim(
            f"K <= u_max (here K = {Kb:g}): V never increases (V-dot of (2.86) <= 0, stability guaranteed) (2.89)-(2.90)",
            b["V_largest_rise_relative"] <= 1e-12,
            f"largest rise of V (2.62) between samples {b['V_largest_rise_relative']:.2e} of V(0), V from the recorded "
            f"states; max sampled V-dot (2.86) {b['max_Vdot_2_86']:.2e}",
            ref="2.3.4.2, (2.86), (2.89), (2.90)",
        ),
        claim(
            f"K > u_max (here K = {Ka:g}): the condition is violated for finite periods (V-dot > 0)",
            a["V_largest_rise_relative"] > 1e-12,
            f"V rises during {a['time_V_rises_s']:.1f} s in total (largest rise {a['V_largest_rise_relative']:.2e} of V(0))",
            ref="2.3.4.2, after (2.90)",
        ),
        claim(
            f"K > u_max (here K = {Ka:g}) still stabilises: the control leaves saturation and V-dot <= 0 from then on",
            None if a["saturated_at_end"] else not a["V_rises_after_last_saturation"],
            f"last saturated sample at {a['last_saturated_sample_s']:.1f} s of {float(params['t_final']):g} s; V rises "
            f"after it: {a['V_rises_after_last_saturation']}; there the law is (2.71), globally asymptotically "
            f"stable; final |sigma| {a['final_sigma_norm']:.2e}" + _short(a),
            ref="2.3.4.2, after (2.90)",
        ),
        claim(
            f"K = 0 detumbles: the kinetic energy never increases and omega -> 0 (|omega(t_f)| < {rest:g} |omega(0)|), "
            "the final attitude left where it is",
            None
            if z["saturated_at_end"]
            else z["V_largest_rise_relative"] <= 1e-12 and z["final_omega_over_initial"] < rest,
            f"largest rise of T = V {z['V_largest_rise_relative']:.2e} of T(0); |omega(t_f)| / |omega(0)| = "
            f"{z['final_omega_over_initial']:.2e}; final principal angle {z['final_principal_angle_deg']:.1f} deg"
            + _short(z),
            ref="2.3.4.2, after (2.90)",
        ),
    ]
    return out


def run(params: dict[str, Any], ctx: Context) -> StudyResult:
    """mrp-saturated-stability: the three runs, their metrics, checks and rows."""
    loops = _loops(params, ctx)
    m = {k: _run_metrics(params, loop) for k, loop in loops.items()}
    runs = runs_of({k: arrays for k, (arrays, _) in loops.items()}, ("sigma", "omega", "u", "V", "Vdot", "Phi"))
    rows = []
    for k, key in RUNS.items():
        r = m[k]
        K = _gain(params, key)
        rows += [
            Row(
                f"K = {K:g}: largest rise of V / V(0)",
                r["V_largest_rise_relative"],
                "0" if K <= float(params["u_max"]) else "> 0",
            ),
            Row(f"K = {K:g}: last saturated sample (s)", r["last_saturated_sample_s"], None),
            Row(f"K = {K:g}: |omega(t_f)| / |omega(0)|", r["final_omega_over_initial"], None),
        ]
    ref = {
        "condition": "K |sigma_i| <= u_max,i (2.89), K <= u_max,i (2.90): V-dot <= 0",
        "K0": "global asymptotic stability of the rates with K = 0",
        "above": "K > u_max: V-dot > 0 for finite periods, still asymptotically stable",
    }
    return StudyResult(
        {"runs": m, "K": {k: _gain(params, key) for k, key in RUNS.items()}}, ref, _checks(params, m), runs, rows
    )


def _requires(params: dict[str, Any]) -> None:
    u_max = float(params["u_max"])
    require(
        0 < float(params["K_below"]) <= u_max,
        f"K_below = {params['K_below']} must be in (0, u_max = {u_max:g}]: the run that meets (2.90)",
    )
    require(float(params["K_above"]) > u_max, f"K_above = {params['K_above']} must exceed u_max = {u_max:g}")
    require(0 < float(params["rest_ratio"]) < 1, f"rest_ratio = {params['rest_ratio']} must be in (0, 1)")


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "saturated-stability",
        "Saturated MRP law (2.88) at K = 0, K <= u_max and K > u_max (no figure in the dissertation)",
        (
            Panel("Lyapunov function V (2.62) of each run", (("*", "V"),), "ln V", "ln"),
            Panel("V-dot (2.86) of each run", (("*", "Vdot"),), "V-dot"),
            Panel("body angular velocity omega", (("*", "omega"),), "omega (rad/s)"),
            Panel("control torque u", (("*", "u"),), "u (N m)"),
        ),
    ),
)

register(
    Study(
        name="mrp-saturated-stability",
        cost=3.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 40.0},
        ref="2.3.4.2, (2.86)-(2.90)",
        summary="saturated MRP law (2.88): V-dot <= 0 for K <= u_max (2.90), violations above it, K = 0 detumbling",
        params=Params(),
        run=run,
        figures=FIGURES,
        requires=_requires,
    )
)
