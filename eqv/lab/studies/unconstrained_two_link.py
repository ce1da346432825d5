"""two-link: Unconstrained Two-Link Simulation (3.5.1, Table 3.1, Figs 3.3-3.4).

Table 3.1's two-link chain, its hand held by a spring, snaps through; integrated as EQV state (q, eta, C, S) and,
for the energy error, as the (q, q-dot) ODE with M inverted spectrally and by LU, all with fixed-step RK4. The
claims: eta-dot smoother than theta-ddot, Omega_12 = 0, the eigenvalues equal at |theta2 - theta1| = 90 deg, and
the energy errors ranked EQV, spectral inverse, LU. Signals: :func:`eqv.lab.eqv_layer.eqv_signals`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv import dynamics as dy
from eqv.lab.eqv_layer import chain_xy, deg, eqv_signals
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, param, register
from eqv.metrics import energy_error_stats, local_minima, roughness
from eqv.sim import Trajectory, simulate
from eqv.system import System
from viz.figures import FigureSpec, Panel


@dataclass(frozen=True)
class Params:
    """two-link's parameters: Table 3.1's spring and initial state; the RK4 step and run ours."""

    K: float = param(1.0, "N/m: stiffness K of the spring from the hand to the point (0, 4)", dissertation=1.0)
    theta0_deg: list = param(
        [0.0, 60.0], "deg: initial absolute link angles theta(0) (at rest)", dissertation=[0.0, 60.0]
    )
    t_final: float = param(20.0, "s: simulated time")
    dt: float = param(0.005, "s: fixed RK4 step")
    record_every: int = param(2, "steps between recorded states")


def _two_link_gap(theta: np.ndarray) -> np.ndarray:
    """lambda_2 - lambda_1 of the mass matrix (3.59) with Table 3.1's links at each row of ``theta`` (N, 2),
    in closed form: sqrt((a - d)^2 + 4 b^2), a = (m1 + m2) l1^2, d = m2 l2^2, b = m2 l1 l2 cos(theta1 - theta2)."""
    m1, m2, l1, l2 = 1.0, 1.0, 0.5, 1 / math.sqrt(2)  # Table 3.1
    a, d = (m1 + m2) * l1**2, m2 * l2**2
    b = m2 * l1 * l2 * np.cos(theta[:, 0] - theta[:, 1])
    return np.sqrt((a - d) ** 2 + 4 * b**2)


def _two_link_runs(
    params: dict[str, Any], ctx: Context
) -> tuple[System, dy.EQVModel, dict[str, np.ndarray], dict[str, Any], dict[str, np.ndarray]]:
    """The EQV run and the two (q, q-dot) baselines (spectral inverse, LU) at the same fixed RK4 step: the
    system, the EQV model, its signals, each method's energy-error statistics and its dE history."""
    mech = System("two_link", coords="theta", K=float(params["K"]), theta0=list(deg(params["theta0_deg"])))
    q0, v0 = mech.initial_state()
    dt, tf, rec = float(params["dt"]), float(params["t_final"]), int(params["record_every"])
    eq = dy.EQVModel(mech)
    sol = simulate(eq, q0=q0, v0=v0, dt=dt, t_final=tf, record_every=rec, sinks=ctx.sinks_for("eqv"), label="eqv")
    sig = eqv_signals(eq, sol)
    energy = {"eqv": energy_error_stats(sig["t"], sig["E"])}
    hist = {"eqv": sig["E"] - sig["E"][0]}
    for method in ("spectral", "lu"):
        bm = dy.BaselineModel(mech, method)
        s = simulate(bm, q0=q0, v0=v0, dt=dt, t_final=tf, record_every=rec, sinks=ctx.sinks_for(method), label=method)
        E = np.array([bm.kinetic(v, q) + mech.potential_energy(q) for q, v in zip(s["q"], s["y"])])
        energy[method] = energy_error_stats(s.t, E)
        hist[method] = E - E[0]
    return mech, eq, sig, energy, hist


def _two_link_metrics(mech: System, sig: dict[str, np.ndarray], energy: dict[str, Any]) -> dict[str, Any]:
    """Smoothness of eta-dot and theta-ddot, snap-throughs, the eigenvalue gap along the motion and at the
    geometric condition, Omega_12, the tracking, and the methods ranked by energy error."""
    th = sig["theta"]
    snap = np.abs(np.angle(np.exp(1j * (th[:, 1] - th[:, 0]))))
    lam = sig["lam"]
    gap = sig["lam_sorted"][:, 1] - sig["lam_sorted"][:, 0]  # eig(M(q(t))) of MuJoCo's M along the motion
    metrics: dict[str, Any] = {
        "energy_error": energy,
        "roughness_eta_dot": roughness(sig["t"], sig["eta_dot"]),
        "roughness_theta_ddot": roughness(sig["t"], sig["theta_ddot"]),
        "snap_throughs": int(len([i for i in local_minima(snap) if snap[i] < math.radians(10)])),
        "min_abs_theta2_minus_theta1_deg": float(np.degrees(snap.min())),
        "eigenvalue_crossings": int(np.count_nonzero(np.diff(np.sign(lam[:, 1] - lam[:, 0])) != 0)),
        "max_abs_theta2_minus_theta1_deg": float(np.degrees(snap.max())),
        "gap_at_90deg": float(np.ptp(np.linalg.eigvalsh(mech.mass(mech.from_theta(np.radians([0.0, 90.0])))))),
        "min_eigenvalue_gap_along_motion": float(gap.min()),
        "t_min_eigenvalue_gap": float(sig["t"][int(np.argmin(gap))]),
        "eigenvalue_gap_formula_error": float(np.abs(gap - _two_link_gap(th)).max()),
        "max_abs_omega_12": float(np.abs(sig["omega"][:, 0, 1]).max()),
        "factor_tracking_error": float(sig["factor_error"].max()),
    }
    metrics["ranking_by_max_energy_error"] = sorted(energy, key=lambda k: energy[k]["max_abs"])
    return metrics


def _two_link_checks(m: dict[str, Any]) -> list[Check]:
    energy, order, cross = m["energy_error"], m["ranking_by_max_energy_error"], m["eigenvalue_crossings"]
    lu_over_spectral = energy["lu"]["max_abs"] / max(energy["spectral"]["max_abs"], 1e-300)
    return [
        claim(
            "eta-dot smoother than theta-ddot",
            m["roughness_eta_dot"] < m["roughness_theta_ddot"],
            f"max|d/dt|/rms: eta-dot {m['roughness_eta_dot']:.3g}, theta-ddot {m['roughness_theta_ddot']:.3g}",
            ref="3.5.1, Fig 3.4",
        ),
        claim(
            "snap-through occurs",
            m["snap_throughs"] >= 1,
            f"{m['snap_throughs']} passes with |theta2-theta1| < 10 deg",
            ref="3.5.1, Fig 3.3",
        ),
        claim(
            "Omega_12 = 0 along the motion",
            m["max_abs_omega_12"] < 1e-9,
            f"max |Omega_12| = {m['max_abs_omega_12']:.2e}",
            ref="3.5.1, (3.60)-(3.62)",
        ),
        claim(
            "geometric condition: lambda_1 = lambda_2 at |theta2 - theta1| = 90 deg",
            m["gap_at_90deg"] < 1e-10,
            f"|lambda_2 - lambda_1| of MuJoCo's M at theta = (0, 90) deg = {m['gap_at_90deg']:.1e}",
            ref="3.5.1",
        ),
        Check(
            "eigenvalue gap of MuJoCo's M along the motion equals that of (3.59)",
            m["eigenvalue_gap_formula_error"] < 1e-9,
            f"max |(lambda_2 - lambda_1) - gap of (3.59)| = {m['eigenvalue_gap_formula_error']:.1e} (tolerance 1e-9)",
        ),
        claim(
            "lambda_1 = lambda_2 along the motion (the case illustrates crossing eigenvalues)",
            cross >= 1 or m["min_eigenvalue_gap_along_motion"] < 1e-6,
            f"along the simulated motion: max |theta2 - theta1| = {m['max_abs_theta2_minus_theta1_deg']:.1f} "
            f"deg, min lambda_2 - lambda_1 of eig(M(q(t))) = {m['min_eigenvalue_gap_along_motion']:.3f} at "
            f"t = {m['t_min_eigenvalue_gap']:.2f} s, {cross} sign changes of the tracked lambda_2 - lambda_1",
            ref="3.5.1",
            expected="not reproduced",
            why="from Table 3.1's initial state (theta = (0, 60) deg, at rest) the motion never reaches the "
            "geometric condition |theta2 - theta1| = 90 deg, so the eigenvalues of M along it stay apart; the "
            "crossing is a property of M(theta), not of this motion",
        ),
        claim(
            "EQV has the smallest energy error",
            order[0] == "eqv",
            "ranking by max |dE|: " + ", ".join(f"{k} {energy[k]['max_abs']:.2e}" for k in order),
            ref="3.5.1, Fig 3.4(iii)",
        ),
        Check(
            "integrated eigenfactors track eig(M(q(t)))",
            m["factor_tracking_error"] < 1e-8,
            f"{m['factor_tracking_error']:.2e} (tolerance 1e-8)",
        ),
        claim(
            "energy error: spectral inverse next, LU worst (drifting)",
            lu_over_spectral > 1.5,
            f"max |dE| spectral {energy['spectral']['max_abs']:.2e}, LU {energy['lu']['max_abs']:.2e} J "
            f"(LU / spectral = {lu_over_spectral:.6f}); drift spectral {energy['spectral']['drift_per_s']:.2e}, "
            f"LU {energy['lu']['drift_per_s']:.2e} J/s",
            ref="3.5.1, Fig 3.4(iii)",
            expected="not reproduced",
            why="the spectral inverse and LU integrate the same (q, q-dot) ODE with the same M and forces, so "
            "they agree to round-off: the dissertation's LU drift is not a property of the method",
        ),
    ]


def _two_link_rows(m: dict[str, Any]) -> list[Row]:
    energy = m["energy_error"]
    rows = [
        Row(
            f"max |dE| {k}",
            f"{energy[k]['max_abs']:.3e}",
            {"eqv": "best", "spectral": "middle", "lu": "worst"}[k],
            f"final {energy[k]['final']:.2e}, drift {energy[k]['drift_per_s']:.1e}/s",
        )
        for k in ("eqv", "spectral", "lu")
    ]
    return rows + [
        Row(
            "roughness eta-dot / theta-ddot",
            f"{m['roughness_eta_dot']:.3g} / {m['roughness_theta_ddot']:.3g}",
            "eta-dot smoother",
        ),
        Row(
            "eigenvalue crossings, max|Omega_12|",
            f"{m['eigenvalue_crossings']}, {m['max_abs_omega_12']:.1e}",
            "cross, 0",
        ),
        Row(
            "min lambda_2 - lambda_1 along the motion, max |theta2 - theta1|",
            f"{m['min_eigenvalue_gap_along_motion']:.3f}, {m['max_abs_theta2_minus_theta1_deg']:.1f} deg",
            "0 at 90 deg (crossing)",
        ),
    ]


#: 3.5.1's statements about Figs 3.3-3.4.
TWO_LINK_REFERENCE = {
    "ranking": ["eqv", "spectral", "lu"],
    "lu": "non-zero offset (drift) after snap-throughs",
    "eta_dot": "smoother than theta-ddot through snap-through",
    "omega_12": 0.0,
    "eigenvalues": "equal at |theta2 - theta1| = 90 deg; the case illustrates crossing eigenvalues",
}


def run_two_link(params: dict[str, Any], ctx: Context) -> StudyResult:
    """3.5.1, Table 3.1, Figs 3.3-3.4: snap-through, smoothness of eta-dot, energy error of three methods."""
    mech, eq, sig, energy, hist = _two_link_runs(params, ctx)
    metrics = _two_link_metrics(mech, sig, energy)
    run = Trajectory.of(
        "mujoco",
        **{k: sig[k] for k in ("t", "theta", "thetadot", "theta_ddot", "eta", "eta_dot", "lam", "omega")},
        chain_xy=chain_xy(eq.system, sig["q"]),
        **{f"energy_error_{k}": v for k, v in hist.items()},
    )
    checks = _two_link_checks(metrics)
    return StudyResult(
        metrics, dict(TWO_LINK_REFERENCE), checks, {"mujoco": run}, _two_link_rows(metrics), main="mujoco"
    )


FIGURES_TWO_LINK: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.3",
        "Initial Motion of Two-Link System",
        (Panel("link configurations", (("mujoco", "chain_xy"),), kind="snapshots"),),
    ),
    FigureSpec(
        "3.4",
        "Unconstrained Two-Link Simulation Results",
        (
            Panel("configuration angles theta", (("mujoco", "theta"),), "theta (deg)", "deg"),
            Panel(
                "accelerations thetaddot and EQV rates etadot",
                (("mujoco", "theta_ddot"), ("mujoco", "eta_dot")),
                "thetaddot, etadot",
            ),
            Panel("energy error dE of the three methods", (("mujoco", "energy_error_*"),), "dE (J)"),
        ),
    ),
)

register(
    Study(
        name="two-link",
        cost=6.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 2.0},
        ref="3.5.1, Table 3.1, Figs 3.3-3.4",
        summary="two-link snap-through: eta-dot vs theta-ddot and energy error of EQV / spectral inverse / LU at fixed RK4 step",
        params=Params(),
        run=run_two_link,
        figures=FIGURES_TWO_LINK,
    )
)
