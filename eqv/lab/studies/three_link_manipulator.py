"""three-link-eigen: Three-Link Manipulator Simulation (3.3, Figs 3.1-3.2): the eigenvalues of the mass matrix
along the motion of a sprung three-link chain, integrated as EQV state (q, eta, C, S), and the eigenaxis rates.

lambda_2 and lambda_3 come close but never equal (near-misses, each resolved by the sampling as a non-zero gap),
and Omega_23 spikes at each. Fig 3.1 (the chain's arrangement) is missing: the spring K = 0.2 holds the hand to a
fixed point, as in the two-link (our reading). Signals: :func:`eqv.lab.eqv_layer.eqv_signals`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv import dynamics as dy
from eqv.lab.eqv_layer import deg, eqv_signals
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, param, register
from eqv.metrics import local_minima
from eqv.sim import Trajectory, simulate
from eqv.system import System
from viz.figures import FigureSpec, Panel


@dataclass(frozen=True)
class Params:
    """three-link-eigen's parameters: 3.3's chain and initial state; the integration ours."""

    K: float = param(
        0.2, "N/m: stiffness K of the spring holding the hand (our reading of the missing Fig 3.1)", dissertation=0.2
    )
    theta0_deg: list = param(
        [-90.0, -30.0, 0.0], "deg: initial absolute link angles theta(0) (at rest)", dissertation=[-90.0, -30.0, 0.0]
    )
    t_final: float = param(20.0, "s: simulated time", dissertation=20.0)
    rtol: float = param(1e-10, "relative tolerance of the adaptive (DOP853) integration (atol = rtol / 100)")
    samples: int = param(4000, "recorded states")


RESOLUTION_WINDOW = 5  # samples either side of a sampled minimum over which the gap's rate is bounded


def _gap_resolution(model: dy.EQVModel, sol: Trajectory, gap: np.ndarray, minima: np.ndarray) -> dict[str, float]:
    """Whether the sampling resolves every near-miss of lambda_2, lambda_3 as a non-zero gap.

    Between samples dt apart the gap g = lambda3 - lambda2 can fall below a sampled minimum g_i by at most
    dt/2 x max |g-dot| near it, g-dot being the difference of the tracked pair's eigenvalue rates mu_ii (3.34)
    (the tracked and the sorted pair are the same while they do not cross, a check of the study). A crossing between samples would give g_i <= that bound; the returned ratio g_i / bound is the
    smallest over the sampled minima (> 1: no crossing can hide between the samples).
    """
    mech = model.system
    rate = np.empty(len(sol.t))
    for k, (t, q, y) in enumerate(zip(sol.t, sol["q"], sol["y"])):
        mu = model.rates(float(t), q, y[: mech.nv * (mech.nv + 2)]).mu
        rate[k] = mu[1, 1] - mu[0, 0]
    dt = float(np.diff(sol.t).max())
    best = {"ratio": math.inf, "gap": math.nan, "bound": math.nan, "t": math.nan}
    for i in minima:
        w = slice(max(i - RESOLUTION_WINDOW, 0), i + RESOLUTION_WINDOW + 1)
        bound = 0.5 * dt * float(np.abs(rate[w]).max())
        ratio = float(gap[i]) / bound if bound > 0 else math.inf
        if ratio < best["ratio"]:
            best = {"ratio": ratio, "gap": float(gap[i]), "bound": bound, "t": float(sol.t[i])}
    return {
        "min_gap_over_resolution": best["ratio"],
        "gap_at_worst_minimum": best["gap"],
        "resolution_at_worst_minimum": best["bound"],
        "t_worst_minimum": best["t"],
    }


def _eigen_run(params: dict[str, Any], ctx: Context) -> tuple[dy.EQVModel, Trajectory, dict[str, np.ndarray]]:
    """The EQV state of the three-link integrated by DOP853 (tight tolerance), sampled ``samples`` times, and
    its signals."""
    mech = System("three_link", coords="theta", K=float(params["K"]), theta0=list(deg(params["theta0_deg"])))
    model = dy.EQVModel(mech)
    q0, v0 = mech.initial_state()
    tf = float(params["t_final"])
    sol = simulate(
        model,
        q0=q0,
        v0=v0,
        t_final=tf,
        dt=tf,
        method="DOP853",
        rtol=float(params["rtol"]),
        atol=float(params["rtol"]) * 1e-2,
        t_eval=np.linspace(0.0, tf, int(params["samples"]) + 1),
        sinks=ctx.sinks_for("eqv"),
        label="eqv",
    )
    return model, sol, eqv_signals(model, sol)


def _eigen_metrics(model: dy.EQVModel, sol: Trajectory, sig: dict[str, np.ndarray]) -> dict[str, Any]:
    """The gaps of the eigenvalue pairs, their near-misses and resolution, Omega_23, the tracking and energy."""
    ls = sig["lam_sorted"]
    # The dissertation numbers eigenvalues from the largest (its lambda_2, lambda_3 are the two smallest,
    # which near-miss); ours are ascending, so its (2, 3) pair is our (1, 2) (0-based (0, 1)).
    gap23 = ls[:, 1] - ls[:, 0]
    gap12 = ls[:, 2] - ls[:, 1]
    # the tracked (integrated) factors start in ascending order and keep their labels
    om23 = np.abs(sig["omega"][:, 0, 1])
    lam = sig["lam"]
    minima = local_minima(gap23)
    near = [int(i) for i in minima if gap23[i] < 0.2 * np.median(gap23)]
    E = sig["E"]
    return {
        "min_gap_23": float(gap23.min()),
        "t_min_gap_23": float(sig["t"][int(np.argmin(gap23))]),
        "median_gap_23": float(np.median(gap23)),
        "near_misses_23": len(near),
        "near_miss_times": [float(sig["t"][i]) for i in near],
        "min_gap_12": float(gap12.min()),
        **_gap_resolution(model, sol, gap23, minima),
        "peak_abs_omega_23": float(om23.max()),
        "median_abs_omega_23": float(np.median(om23)),
        "tracked_crossings_23": int(np.count_nonzero(np.diff(np.sign(lam[:, 1] - lam[:, 0])) != 0)),
        "factor_tracking_error": float(sig["factor_error"].max()),
        "energy_error_rel": float(np.abs(E - E[0]).max() / max(abs(E[0]), 1e-300)),
        "ivp_evaluations": sol.evaluations,
    }


def _eigen_checks(m: dict[str, Any], n_minima: int) -> list[Check]:
    crossings = m["tracked_crossings_23"]
    return [
        claim(
            "eigenvalues never equal",
            m["min_gap_over_resolution"] > 1,
            f"at each of the {n_minima} local minima of the sampled gap lambda3 - lambda2, the gap against the "
            "most it could fall between samples (dt/2 x max |lambdadot_3 - lambdadot_2| of (3.34) within 5 samples): "
            f"smallest ratio {m['min_gap_over_resolution']:.2f} (gap {m['gap_at_worst_minimum']:.3e} vs "
            f"bound {m['resolution_at_worst_minimum']:.3e} at t = {m['t_worst_minimum']:.3f} s); "
            f"min gap of the other pair = {m['min_gap_12']:.3e}",
            ref="3.3, Fig 3.2",
        ),
        claim(
            "near-misses of lambda_2, lambda_3",
            m["near_misses_23"] >= 1,
            f"{m['near_misses_23']} minima of the gap below 0.2 x its median at t = {m['near_miss_times']}",
            ref="3.3, Fig 3.2(i)",
        ),
        claim(
            "Omega_23 spikes",
            m["peak_abs_omega_23"] > 10 * m["median_abs_omega_23"],
            f"peak |Omega_23| = {m['peak_abs_omega_23']:.3g} vs median {m['median_abs_omega_23']:.3g}",
            ref="3.3, Fig 3.2(ii)",
        ),
        Check(
            "integrated eigenfactors track eig(M(q(t)))",
            m["factor_tracking_error"] < 1e-8,
            f"max |S - S_eig|, |C - C_eig| = {m['factor_tracking_error']:.2e} (tolerance 1e-8)",
        ),
        Check(
            "tracked lambda_2, lambda_3 do not cross", crossings == 0, f"{crossings} sign changes of lambda3-lambda2"
        ),
    ]


def _eigen_rows(m: dict[str, Any], params: dict[str, Any]) -> list[Row]:
    return [
        Row("near-misses lambda2~lambda3 (count)", m["near_misses_23"], "several (Fig 3.2)"),
        Row("min lambda3 - lambda2", f"{m['min_gap_23']:.4g}", "> 0, 'never exactly equal'"),
        Row("peak |Omega_23| (rad/s)", f"{m['peak_abs_omega_23']:.4g}", "spikes (Fig 3.2(ii), value not legible)"),
        Row(
            "eigenfactor tracking error", f"{m['factor_tracking_error']:.2e}", "n/a", "integrated (3.31)/(3.36) vs eigh"
        ),
        Row("relative energy error", f"{m['energy_error_rel']:.2e}", "n/a", f"DOP853 rtol={params['rtol']}"),
    ]


#: 3.3's statements about Fig 3.2.
EIGEN_REFERENCE = {
    "near_misses_23": "several in 20 s (Fig 3.2(i))",
    "min_gap_23": "> 0 (never exactly equal)",
    "min_gap_over_resolution": "> 1 (every near-miss resolved as a non-zero gap)",
    "omega_23": "clear spike at every near-miss (Fig 3.2(ii))",
}


def run_three_link_eigen(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Fig 3.1-3.2: eigenvalue near-misses of lambda_2, lambda_3 and spikes of Omega_23."""
    model, sol, sig = _eigen_run(params, ctx)
    metrics = _eigen_metrics(model, sol, sig)
    n_minima = len(local_minima(sig["lam_sorted"][:, 1] - sig["lam_sorted"][:, 0]))
    run = Trajectory.of(
        "mujoco", **{k: sig[k] for k in ("t", "theta", "thetadot", "eta", "lam", "lam_sorted", "omega", "E")}
    )
    checks = _eigen_checks(metrics, n_minima)
    return StudyResult(
        metrics, dict(EIGEN_REFERENCE), checks, {"mujoco": run}, _eigen_rows(metrics, params), main="mujoco"
    )


FIGURES_THREE_LINK_EIGEN: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.2",
        "Three-Link Manipulator Simulation",
        (
            Panel("eigenvalues of the system mass matrix", (("mujoco", "lam"),), "lambda_i (kg m^2)", symbol="lambda"),
            Panel(
                "eigenvector axis angular velocity Omega_ij",
                (("mujoco", "omega"),),
                "Omega_ij (rad/s)",
                offdiag=True,
                symbol="Omega",
            ),
        ),
    ),
)

register(
    Study(
        name="three-link-eigen",
        quick={"t_final": 2.0, "samples": 200},
        ref="3.3, Fig 3.1-3.2",
        summary="three-link eigenvalue near-misses of lambda_2, lambda_3 and Omega_23 spikes (EQV-integrated eigenfactors)",
        params=Params(),
        run=run_three_link_eigen,
        figures=FIGURES_THREE_LINK_EIGEN,
    )
)
