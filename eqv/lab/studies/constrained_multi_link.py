"""forked-chain: Constrained Multi-Link Simulation (3.5.2, Table 3.2, Figs 3.5-3.7).

The forked chain of Table 3.2, its hand constrained to move horizontally, integrated as constrained EQV state
((3.38)-(3.56), :mod:`eqv.constraints`) and as the brute-force DAE, at the same fixed RK4 step and with the
dissertation's variable-step RK3/4 (scipy's RK23) at its mean step 0.0027 s. The claims: the separate link's
eigenvalue constant with Omega_1j = 0, near-misses among the others, the constraint error of EQV about the DAE's,
and EQV's energy error (3.69) about 10x the DAE's. Signals: :func:`eqv.lab.eqv_layer.eqv_signals`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv import constraints as cs
from eqv.lab.eqv_layer import chain_xy, deg, eqv_signals
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, param, register
from eqv.sim import Trajectory, simulate
from eqv.system import System
from viz.figures import FigureSpec, Panel


@dataclass(frozen=True)
class Params:
    """forked-chain's parameters: Table 3.2's initial state, the dissertation's run and mean step, the RK23
    tolerances set for that mean step (ours)."""

    theta0_deg: list = param(
        [30.0, 60.0, 0.0, 135.0],
        "deg (the third, the stretch, in m): initial link angles theta(0) and stretch (at rest)",
        dissertation=[30.0, 60.0, 0.0, 135.0],
    )
    t_final: float = param(100.0, "s: simulated time", dissertation=100.0)
    dt: float = param(0.0027, "s: fixed RK4 step (the dissertation's mean step)", dissertation=0.0027)
    record_every: int = param(10, "steps between recorded states")
    delta: str = param("eigen", "treatment of the constraint matrix Delta: eigen (3.51)-(3.56) or direct")
    rk23_rtol_eqv: float = param(
        1.3e-9, "rtol = atol of the constrained EQV run with RK23 (set for the dissertation's mean step 0.0027 s)"
    )
    rk23_rtol_dae: float = param(
        1.25e-9, "rtol = atol of the brute-force DAE run with RK23 (set for the dissertation's mean step 0.0027 s)"
    )


#: Polyline through the point masses of the forked chain for the snapshots of Fig 3.6 ("" is the
#: shoulder at the origin); a serial chain goes shoulder -> each body's mass in order.
FORKED_PATH = ("link3", "", "stretch", "link2")


#: The dissertation's mean integration step of 3.5.2 (its variable-step RK3/4, "setup such that the average
#: integration step size was about 0.0027 seconds for each method").
FORKED_MEAN_STEP = 0.0027


_WHY_DRIFT = (
    "neither the DAE nor EQV is stabilised: both enforce only the acceleration-level constraint "
    "(A x-ddot + A-dot x-dot = 0 in the augmented solve, (3.46) in EQV), so in both the position constraint "
    "drifts by integration error; at an equal mean step EQV's drift is the larger (it integrates the eigenfactors "
    "too): measured 40x at fixed RK4, 1.4e4x with RK23, the dissertation's variable-step RK3/4"
)


_WHY_ENERGY = (
    "the ordering holds (EQV worse) but not the size: 33 at fixed RK4 over the dissertation's 100 s at its mean "
    "step 0.0027 s, 9.2e3 with RK23 at that mean step; 'about 10' is read as within a factor of 3"
)


#: Expected statuses (and why) of the forked chain's error claims, per integrator: (constraint, energy).
FORKED_EXPECTED: dict[str, tuple[tuple[str, str], tuple[str, str]]] = {
    "RK4, fixed step 0.0027 s": (("not reproduced", _WHY_DRIFT), ("not reproduced", _WHY_ENERGY)),
    "RK23, mean step 0.0027 s": (("not reproduced", _WHY_DRIFT), ("not reproduced", _WHY_ENERGY)),
}


def _dae_energy(mech: System, tr: Trajectory) -> np.ndarray:
    """E = T + V along a DAE run (state (q, v))."""
    return np.array(
        [0.5 * mech.to_x(v) @ mech.mass(q) @ mech.to_x(v) + mech.potential_energy(q) for q, v in zip(tr["q"], tr["y"])]
    )


def _forked_rk23(
    mech: System, con: cs.Pfaffian, q0: np.ndarray, v0: np.ndarray, params: dict[str, Any]
) -> dict[str, Any]:
    """Constrained EQV and the brute-force DAE integrated as the dissertation did: a variable-step 3rd/4th order
    Runge-Kutta pair (scipy's RK23, Bogacki-Shampine), each method's tolerance (``rk23_rtol_eqv``,
    ``rk23_rtol_dae``; atol = rtol) set so that its mean step over the run is about 0.0027 s. Returns the
    measured mean steps and the constraint and energy errors of both."""
    tf, rec = float(params["t_final"]), int(params["record_every"])
    t_eval = np.linspace(0.0, tf, int(round(tf / (FORKED_MEAN_STEP * rec))) + 1)
    out: dict[str, Any] = {}
    for kind in ("eqv", "dae"):
        rtol = float(params[f"rk23_rtol_{kind}"])
        model = (
            cs.ConstrainedEQVModel(mech, con, delta=str(params["delta"])) if kind == "eqv" else cs.DAEModel(mech, con)
        )
        tr = simulate(model, q0=q0, v0=v0, dt=tf, t_final=tf, method="RK23", rtol=rtol, atol=rtol, t_eval=t_eval)
        if isinstance(model, cs.ConstrainedEQVModel):  # T = 1/2 eta^T eta (3.22)
            E = np.array([model.kinetic(y) + mech.potential_energy(q) for q, y in zip(tr["q"], tr["y"])])
        else:
            E = _dae_energy(mech, tr)
        dy = np.array([abs(con.error(q)[0]) for q in tr["q"]])
        out[kind] = {
            "rtol": rtol,
            "steps": int(tr.steps),
            "mean_step": tf / tr.steps,
            "evaluations": int(tr.evaluations),
            "max_constraint_error": float(dy.max()),
            "energy_integral": float(np.trapezoid(np.abs(E - E[0]), tr.t)),  # (3.69)
        }
    out["constraint_error_ratio"] = out["eqv"]["max_constraint_error"] / max(out["dae"]["max_constraint_error"], 1e-300)
    out["energy_integral_ratio"] = out["eqv"]["energy_integral"] / max(out["dae"]["energy_integral"], 1e-300)
    return out


def _forked_rk23_rows(rk: dict[str, Any]) -> list[Row]:
    e, d = rk["eqv"], rk["dae"]
    return [
        Row(
            "RK23 mean step EQV / DAE (s)",
            f"{e['mean_step']:.5f} / {d['mean_step']:.5f}",
            FORKED_MEAN_STEP,
            f"rtol = atol = {e['rtol']:.3g} / {d['rtol']:.3g}; {e['steps']} / {d['steps']} steps",
        ),
        Row(
            "RK23 max |dy| EQV / DAE",
            f"{e['max_constraint_error']:.2e} / {d['max_constraint_error']:.2e} (ratio {rk['constraint_error_ratio']:.3g})",
            "same magnitude",
            "variable step, no stabilisation",
        ),
        Row(
            "RK23 int |dE| dt EQV / DAE (3.69)",
            f"{e['energy_integral']:.2e} / {d['energy_integral']:.2e} (ratio {rk['energy_integral_ratio']:.2g})",
            "EQV ~10x worse",
            "",
        ),
    ]


def _forked_rk23_checks(rk: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """The variable-step runs are set up as the dissertation's: each method's mean step is 0.0027 s (within 5 %).
    The tolerances are set for the dissertation's 100 s run; a shorter run only reports its mean steps (rows)."""
    if float(params["t_final"]) < 100.0:
        return []
    means = {k: rk[k]["mean_step"] for k in ("eqv", "dae")}
    return [
        Check(
            "RK23 runs at the dissertation's mean step 0.0027 s (within 5 %, each method)",
            all(abs(m / FORKED_MEAN_STEP - 1) <= 0.05 for m in means.values()),
            f"mean step EQV {means['eqv']:.5f} s (rtol {rk['eqv']['rtol']:.3g}), DAE {means['dae']:.5f} s "
            f"(rtol {rk['dae']['rtol']:.3g}) over {params['t_final']:g} s",
        )
    ]


def _forked_error_claims(m: dict[str, Any], rk: dict[str, Any], dt: float) -> list[Check]:
    """The constraint- and energy-error claims of 3.5.2 at both integrators: fixed RK4 at 0.0027 s and the
    dissertation's variable-step RK3/4 (RK23) at a mean step of 0.0027 s."""
    fixed_dy = m["max_constraint_error_eqv"] / max(m["max_constraint_error_dae"], 1e-300)
    runs = {
        f"RK4, fixed step {dt:g} s": (
            fixed_dy,
            m["max_constraint_error_eqv"],
            m["max_constraint_error_dae"],
            m["energy_integral_ratio"],
        ),
        "RK23, mean step 0.0027 s": (
            rk["constraint_error_ratio"],
            rk["eqv"]["max_constraint_error"],
            rk["dae"]["max_constraint_error"],
            rk["energy_integral_ratio"],
        ),
    }
    out = []
    for label, (r_dy, e_dy, d_dy, r_E) in runs.items():
        out += [
            claim(
                f"constraint error of EQV about that of the brute-force DAE at equal mean step ({label})",
                1 / 3 <= r_dy <= 3,
                f"max |dy| EQV {e_dy:.2e} vs DAE {d_dy:.2e} m (ratio {r_dy:.3g}; 'about' read as within a factor of 3)",
                ref="3.5.2, Fig 3.7",
                expected=FORKED_EXPECTED[label][0][0],
                why=FORKED_EXPECTED[label][0][1],
            ),
            claim(
                f"EQV energy error about 10x the brute force's ({label})",
                10 / 3 <= r_E <= 30,
                f"energy integral (3.69) EQV / DAE = {r_E:.3g} ('about 10' read as within a factor of 3)",
                ref="3.5.2, (3.69)",
                expected=FORKED_EXPECTED[label][1][0],
                why=FORKED_EXPECTED[label][1][1],
            ),
        ]
    return out


def _forked_runs(params: dict[str, Any], ctx: Context) -> dict[str, Any]:
    """Constrained EQV and the brute-force DAE at the same fixed RK4 step: the system, constraint, models, runs,
    the EQV signals, the DAE's energy and both constraint errors."""
    mech = System(
        "forked_chain",
        coords="theta",
        theta0=[*deg(params["theta0_deg"][:2]), float(params["theta0_deg"][2]), *deg(params["theta0_deg"][3:])],
    )
    con = cs.Pfaffian(mech)
    q0, v0 = mech.initial_state()
    dt, tf, rec = float(params["dt"]), float(params["t_final"]), int(params["record_every"])
    eq = cs.ConstrainedEQVModel(mech, con, delta=str(params["delta"]))
    sol = simulate(eq, q0=q0, v0=v0, dt=dt, t_final=tf, record_every=rec, sinks=ctx.sinks_for("eqv"), label="eqv")
    dae = cs.DAEModel(mech, con)
    s2 = simulate(dae, q0=q0, v0=v0, dt=dt, t_final=tf, record_every=rec, sinks=ctx.sinks_for("dae"), label="dae")
    return {
        "mech": mech,
        "con": con,
        "q0": q0,
        "v0": v0,
        "eq": eq,
        "sol": sol,
        "sig": eqv_signals(eq, sol),
        "dae": s2,
        "E_dae": _dae_energy(mech, s2),
        "dy_eqv": np.array([abs(con.error(q)[0]) for q in sol["q"]]),
        "dy_dae": np.array([abs(con.error(q)[0]) for q in s2["q"]]),
    }


def _forked_metrics(r: dict[str, Any], params: dict[str, Any]) -> dict[str, Any]:
    """The separate link's mode (eigenvalue, Omega), the two-link modes' gaps, constraint and energy errors of
    both methods, their agreement, and the RK23 runs (:func:`_forked_rk23`)."""
    mech, sol, sig, s2, E2 = r["mech"], r["sol"], r["sig"], r["dae"], r["E_dae"]
    iE_eqv = float(np.trapezoid(np.abs(sig["E"] - sig["E"][0]), sig["t"]))  # (3.69)
    iE_dae = float(np.trapezoid(np.abs(E2 - E2[0]), s2.t))  # (3.69)
    rk23 = _forked_rk23(mech, r["con"], r["q0"], r["v0"], params)
    # the separate link: the mode whose eigenvector is the theta_4 axis
    F0 = r["eq"].layout.unpack(sol["y"][0][: mech.nv * (mech.nv + 2)])[1]
    k = int(np.argmax(np.abs(F0.C[:, 3])))
    lam, om = sig["lam"], sig["omega"]
    others = [i for i in range(4) if i != k]
    gaps = [np.abs(lam[:, i] - lam[:, j]).min() for a, i in enumerate(others) for j in others[a + 1 :]]
    return {
        "separate_mode_index": k,
        "lambda_separate_variation": float(np.abs(lam[:, k] - lam[0, k]).max()),
        "lambda_separate": float(lam[0, k]),
        "max_abs_omega_separate": float(np.abs(om[:, k, :]).max()),
        "min_gap_two_link_modes": float(min(gaps)),
        "peak_abs_omega": float(np.abs(om).max()),
        "max_constraint_error_eqv": float(r["dy_eqv"].max()),
        "max_constraint_error_dae": float(r["dy_dae"].max()),
        "energy_integral_eqv": iE_eqv,
        "energy_integral_dae": iE_dae,
        "energy_integral_ratio": iE_eqv / iE_dae if iE_dae > 0 else float("inf"),
        "max_q_difference_eqv_dae": float(np.abs(sol["q"] - s2["q"]).max()),
        # both are integrated with RK4 at the same fixed step, so their difference is bounded by their
        # integration errors, which grow with time: the check uses the 10 s window
        "max_q_difference_eqv_dae_10s": float(np.abs(sol["q"] - s2["q"])[np.asarray(sol.t) <= 10.0 + 1e-9].max()),
        "agreement_window_s": float(min(10.0, sol.t[-1])),
        "dt": float(params["dt"]),
        "factor_tracking_error": float(sig["factor_error"].max()),
        "rk23": rk23,
    }


def _forked_checks(m: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """The claims about the separate link and the verifications at the fixed step; then the RK23 set-up check and
    the error claims at both integrators."""
    dt, tf = float(params["dt"]), float(params["t_final"])
    checks = [
        claim(
            "separate link eigenvalue constant",
            m["lambda_separate_variation"] < 1e-9,
            f"lambda = {m['lambda_separate']:.6f}, variation {m['lambda_separate_variation']:.1e}",
            ref="3.5.2, Fig 3.7",
        ),
        claim(
            "Omega_1j = 0",
            m["max_abs_omega_separate"] < 1e-9,
            f"max {m['max_abs_omega_separate']:.1e}",
            ref="3.5.2, Fig 3.7",
        ),
        Check(
            "constraint held",
            max(m["max_constraint_error_eqv"], m["max_constraint_error_dae"]) < 1e-4,
            f"max |dy| EQV {m['max_constraint_error_eqv']:.2e}, DAE {m['max_constraint_error_dae']:.2e}",
        ),
        Check(
            f"EQV and DAE trajectories agree over the first {m['agreement_window_s']:g} s (RK4, same step)",
            m["max_q_difference_eqv_dae_10s"] < 1e-4,
            f"max |q_EQV - q_DAE| = {m['max_q_difference_eqv_dae_10s']:.2e} over {m['agreement_window_s']:g} s, "
            f"{m['max_q_difference_eqv_dae']:.2e} over {tf:g} s, at dt = {dt}",
        ),
    ]
    return checks + _forked_rk23_checks(m["rk23"], params) + _forked_error_claims(m, m["rk23"], dt)


def _forked_rows(m: dict[str, Any], params: dict[str, Any]) -> list[Row]:
    dt, tf = float(params["dt"]), float(params["t_final"])
    rows = [
        Row(
            "lambda (separate link), variation",
            f"{m['lambda_separate']:.4f}, {m['lambda_separate_variation']:.1e}",
            "constant",
        ),
        Row("max |Omega_1j|", f"{m['max_abs_omega_separate']:.1e}", "0"),
        Row("min gap among two-link modes", f"{m['min_gap_two_link_modes']:.3g}", "near-misses"),
        Row(
            "max |dy| EQV / DAE",
            f"{m['max_constraint_error_eqv']:.2e} / {m['max_constraint_error_dae']:.2e}",
            "same magnitude",
            f"RK4, equal step {dt} s, no stabilisation",
        ),
        Row(
            "int |dE| dt EQV / DAE (3.69)",
            f"{m['energy_integral_eqv']:.2e} / {m['energy_integral_dae']:.2e} (ratio {m['energy_integral_ratio']:.2g})",
            "EQV ~10x worse",
            f"over {tf} s",
        ),
    ]
    return rows + _forked_rk23_rows(m["rk23"])


#: 3.5.2's statements about Figs 3.5-3.7 and (3.69).
FORKED_REFERENCE = {
    "lambda_1": "constant",
    "omega_1j": 0.0,
    "near_misses": "among lambda_2..4",
    "constraint_error": "EQV ~ brute force at mean step 0.0027 s",
    "energy_integral_ratio": "about 10 (EQV one order less accurate)",
}


def run_forked_chain(params: dict[str, Any], ctx: Context) -> StudyResult:
    """3.5.2, Table 3.2, Figs 3.5-3.7: constrained EQV vs the brute-force DAE at equal step."""
    r = _forked_runs(params, ctx)
    metrics = _forked_metrics(r, params)
    sig = r["sig"]
    run = Trajectory.of(
        "mujoco",
        t=sig["t"],
        theta=sig["theta"],
        eta=sig["eta"],
        lam=sig["lam"],
        omega=sig["omega"],
        E=sig["E"],
        chain_xy=chain_xy(r["eq"].system, sig["q"], FORKED_PATH),
        constraint_error_eqv=r["dy_eqv"],
        constraint_error_dae=r["dy_dae"],
        energy_error_dae=r["E_dae"] - r["E_dae"][0],
        lambda_constraint=sig["lam_multiplier"],
    )
    checks = _forked_checks(metrics, params)
    return StudyResult(
        metrics, dict(FORKED_REFERENCE), checks, {"mujoco": run}, _forked_rows(metrics, params), main="mujoco"
    )


FIGURES_FORKED_CHAIN: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.6",
        "Constrained Multi-Link Motion",
        (Panel("link configurations", (("mujoco", "chain_xy"),), kind="snapshots"),),
    ),
    FigureSpec(
        "3.7",
        "Constrained Multi-Link Simulation Results",
        (
            Panel("eigenvalues lambda_i", (("mujoco", "lam"),), "lambda_i", symbol="lambda"),
            Panel(
                "eigenaxis angular velocities Omega_ij",
                (("mujoco", "omega"),),
                "Omega_ij (rad/s)",
                offdiag=True,
                symbol="Omega",
            ),
            Panel("constraint error |y(t) - y(t0)|", (("mujoco", "constraint_error_*"),), "dy (m)"),
        ),
    ),
)

register(
    Study(
        name="forked-chain",
        cost=13.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 1.0},
        ref="3.5.2, Table 3.2, Figs 3.5-3.7",
        summary="constrained forked chain: lambda_1 constant, Omega_1j = 0, constraint and energy error of EQV vs brute-force DAE",
        params=Params(),
        run=run_forked_chain,
        figures=FIGURES_FORKED_CHAIN,
    )
)
