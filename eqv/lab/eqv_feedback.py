"""The runs, signals and measurements the EQV velocity feedback studies of 3.6.3 share (Tables 3.3-3.5,
Figs 3.9-3.11): the three-link chain and the tumbling rigid body on MuJoCo, their parameters, the
exactness claim (3.98) and the flat trajectory the figures read.

Coordinates. The chains' laws are built in the dissertation's absolute link angles theta = T q:
M_theta = T^-T M_q T^-1, theta-dot = T v, the law's force Q_theta is applied as Q_q = T^T Q_theta.
The EQV law (3.87) takes its eigenfactors from M_theta (eqv.eigenfactors, warm-started from the
previous evaluation so order and signs stay continuous), so eta = S C theta-dot are the
dissertation's quasivelocities. T = 1/2 eta^T eta = 1/2 v^T M_q v is invariant; eta itself, and a
per-mode gain, are not (eta_q = R eta_theta with R orthogonal), which is why theta is used. For a
scalar gain (3.87) equals (3.88) (-P M v is invariant); the studies run (3.87) and record its
difference from (3.88). The rigid body's EQV law is momentum feedback (3.107)/(3.111) on MuJoCo's
rotational mass block M[3:6, 3:6] (= the body inertia) with omega = qvel[3:6].

Efforts |Q| are Euclidean norms of Q_theta (link torques, N m) or of the body torque u.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

import mujoco
import numpy as np

from controllers.velocity import control_effort, eqv_feedback, eqv_feedback_scalar
from eqv.eigenfactors import eigenfactors, eqv_velocity
from eqv.errors import PartialRunError
from eqv.lab.studies.registry import Check, Context, claim, failed_run, param
from eqv.laws import ChainLaw, RigidBodyLaw
from eqv.metrics import exponential_error, log_rate
from eqv.sim import Trajectory, simulate, simulate_batch
from eqv.system import System
from viz.figures import Panel, of_runs

LN10 = math.log(10.0)


@dataclass(frozen=True)
class ChainParams:
    """What the three-link studies of 3.6.3.1 share (Tables 3.3-3.4): the spring-free chain, x(t0), the
    theta-dot law's gain, the RK4 step and the run, and our late window; each study adds x-dot(t0) and P^eta."""

    l: list = param([1.0, 1.0, 1.0], "m: link lengths", dissertation=[1.0, 1.0, 1.0])
    m: list = param([1.0, 1.0, 1.0], "kg: link (tip) masses", dissertation=[1.0, 1.0, 1.0])
    theta0_deg: list = param(
        [-90.0, 30.0, 0.0], "deg: initial absolute link angles theta(0)", dissertation=[-90.0, 30.0, 0.0]
    )
    dt: float = param(0.005, "s: fixed RK4 step", dissertation=0.005)
    t_final: float = param(15.0, "s: simulated time", dissertation=15.0)
    P_xdot: float = param(1.0, "N m s: rate gain of the theta-dot law (3.89)", dissertation=1.0)
    late_from: float = param(10.0, "s: start of the late window of the decay-rate fits (ours)")


@dataclass(frozen=True)
class Table33Params(ChainParams):
    """Table 3.3 (3.6.3.1): the chain with large initial rates (the table's dashes read as minus signs) and its
    EQV gain; the parameters of ``eqv-three-link-compare``, and of ``eqv-three-link-large`` with the other reading."""

    thetadot0_deg: list = param(
        [93.0, -110.0, -73.0],
        "deg/s: initial link rates x-dot(t0), Table 3.3's dashes read as minus signs (the run Fig 3.9 draws)",
        dissertation="[93 - 110 - 73]",
    )
    P_eta: float = param(0.7, "1/s: EQV feedback gain P^eta of (3.87)", dissertation=0.7)


#: Table 3.5's inertia was lost in the OCR. Our choice: fully populated, positive definite
#: (eigenvalues 1.28, 7.83, 8.89 kg m^2), with |I omega0| / |omega0| = 6.06 = P^x / P^eta of the
#: table (2.0 / 0.33), so the table's gains give equal control effort at t0, the study's own rule.
RIGID_BODY_INERTIA = [[7.0, 3.0, 1.0], [3.0, 4.0, -2.0], [1.0, -2.0, 7.0]]


@dataclass(frozen=True)
class RigidBodyParams:
    """Table 3.5 (3.6.3.2) without its lost inertia: initial rates, gains, the RK4 step and the run, and our
    late window; a study's inertia replaces the default."""

    inertia: list = param(
        RIGID_BODY_INERTIA, "kg m^2: body inertia [I] (the full 3x3 matrix; Table 3.5's is lost in the OCR)"
    )
    omega0_deg: list = param(
        [90.0, -70.0, 50.0], "deg/s: initial body angular velocity omega(0)", dissertation=[90.0, -70.0, 50.0]
    )
    P_eta: float = param(0.33, "1/s: EQV (momentum) feedback gain P^eta of (3.107)", dissertation=0.33)
    P_x: float = param(2.0, "N m s: rate gain of (3.76)", dissertation=2.0)
    dt: float = param(0.1, "s: fixed RK4 step", dissertation=0.1)
    t_final: float = param(15.0, "s: simulated time", dissertation=15.0)
    late_from: float = param(10.0, "s: start of the late window of the decay-rate fits (ours)")


#: Fig 3.11's panels (the MuJoCo runs of eqv-rigid-body, Euler's equations in eqv-rigid-body-euler).
RIGID_BODY_PANELS: tuple[Panel, ...] = (
    Panel("control magnitude |u|", of_runs("effort", "eqv", "rate"), "log10 |u| (N m)", "log10"),
    Panel("kinetic energy T", of_runs("T", "eqv", "rate"), "log10 T (J)", "log10"),
    Panel("body rate magnitude |omega|", of_runs("omega_norm", "eqv", "rate"), "log10 |omega| (rad/s)", "log10"),
)


# ----------------------------------------------------------------------------- chain laws


def chain_signals(law: ChainLaw, n: int) -> Callable[..., dict[str, Any]]:
    """Recorded signals of n chain runs recorded together (``simulate_batch``): theta, theta-dot, eta,
    Q_theta, |Q|, T, 1/2 eta^T eta - T, the eigenvalues, and for an EQV law with a scalar gain the
    relative difference between (3.87) and (3.88). The eigenfactors of each run's M_theta are
    warm-started from that run's previous record."""
    tracker = ChainLaw(law.system, "eqv", 1.0)  # factors only: its own warm starts, apart from the law's
    tracker.start(n)
    T, Ti = law.T, law.Ti
    scalar_eqv = law.kind == "eqv" and np.ndim(law.gain) == 0

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, fields: Any) -> dict[str, Any]:
        Mth = Ti.T @ fields.mass_matrix @ Ti  # M_theta = T^-T M_q T^-1
        C, S = tracker.factors_batch(Mth, fields.ids)
        thetadot = v @ T.T
        eta = np.einsum("kij,kj->ki", C, thetadot) * S  # (3.20)
        Q = tau @ Ti  # Q_theta = T^-T Q_q
        kin = fields.energy[:, 1]
        out = {
            "theta": q @ T.T,
            "thetadot": thetadot,
            "eta": eta,
            "Q": Q,
            "effort": np.linalg.norm(Q, axis=1),
            "T": kin,
            "T_eta_err": 0.5 * np.einsum("ki,ki->k", eta, eta) - kin,
            "lam": S**2,
        }
        if scalar_eqv:
            Q88 = eqv_feedback_scalar(Mth, thetadot, gain=float(law.gain))
            Q87 = eqv_feedback(C, S, thetadot, gain=law.gain)
            out["dev_87_88"] = np.linalg.norm(Q87 - Q88, axis=1) / np.maximum(np.linalg.norm(Q88, axis=1), 1e-300)
        return out

    return signals


def run_chains(
    system: System,
    kind: str,
    gain: float | np.ndarray,
    q0: np.ndarray,
    v0: np.ndarray,
    params: dict[str, Any],
    ctx: Context | None,
    label: str,
) -> list[Trajectory]:
    """Closed-loop runs of one chain law from B initial states together (``simulate_batch``), with the
    signals of :func:`chain_signals` every ``params["record_every"]`` steps (default 1); a run that fails is a
    partial trajectory (``complete`` False)."""
    law = ChainLaw(system, kind, gain)
    try:
        trajs = simulate_batch(
            system,
            law,
            t_final=params["t_final"],
            dt=params["dt"],
            record_every=int(params.get("record_every", 1)),
            q0=q0,
            v0=v0,
            signals=chain_signals(law, len(q0)),
            sinks=ctx.sinks_for(label) if ctx is not None else (),
            progress=bool(ctx and ctx.progress),
            label=label,
        )
    except PartialRunError as exc:  # an error that ended the whole batch: every run is partial
        trajs = list(exc.partial)
    for i, tr in enumerate(trajs):
        tr.signals["max_sweeps"] = np.full(len(tr.t), float(law.sweeps_of(i)))
    return trajs


def three_link_system(params: dict[str, Any]) -> System:
    """The spring-free three-link of 3.6.3 at the study's initial state."""
    return System(
        "three_link",
        K=0.0,
        l1=params["l"][0],
        l2=params["l"][1],
        l3=params["l"][2],
        m1=params["m"][0],
        m2=params["m"][1],
        m3=params["m"][2],
        theta0=np.radians(params["theta0_deg"]).tolist(),
        thetadot0=np.radians(params["thetadot0_deg"]).tolist(),
        timestep=params["dt"],
    )


def run_chain(
    system: System, kind: str, gain: float | np.ndarray, params: dict[str, Any], ctx: Context | None, label: str
) -> Trajectory:
    """One closed-loop run of a chain law from the system's initial state (:func:`run_chains` with one run)."""
    q0, v0 = system.initial_state()
    (tr,) = run_chains(system, kind, gain, q0[None], v0[None], params, ctx, label)
    if not tr.complete:
        raise failed_run(tr)
    return tr


def chain_peak_effort(system: System, kind: str, params: dict[str, Any]) -> Callable[[float], float]:
    """gain -> max |Q_theta| over the run (for :func:`eqv.tuning.match_gain`). EQV runs use
    (3.88), equal to (3.87) for a scalar gain (the main runs record the difference)."""
    kind = "eqv_scalar" if kind == "eqv" else kind

    def peak(gain: float) -> float:
        law = ChainLaw(system, kind, gain)
        TiT = law.Ti.T
        traj = simulate(
            system,
            law,
            t_final=params["t_final"],
            dt=params["dt"],
            signals=lambda t, q, v, tau, d: {"effort": float(np.linalg.norm(TiT @ tau))},
        )
        return float(traj["effort"].max())

    return peak


# ----------------------------------------------------------------------------- measurements


def decay_summary(t: np.ndarray, T: np.ndarray, late_from: float) -> dict[str, float]:
    """Decades of T per second over the run and over its late window (from ``late_from``), T0 and T(t_f)."""
    overall = (math.log10(T[0]) - math.log10(T[-1])) / float(t[-1] - t[0])
    final = log_rate(t, T, late_from) / LN10
    return {
        "decades_per_s_overall": overall,
        "decades_per_s_final": final,
        "s_per_decade_final": 1.0 / final,
        "T0": float(T[0]),
        "T_final": float(T[-1]),
    }


def chain_law_metrics(tr: Trajectory, late_from: float) -> dict[str, Any]:
    """A chain run's decay summary, efforts (peak, its time, at t0), the largest relative error of
    T = 1/2 eta^T eta, the most Jacobi sweeps, and (3.87) against (3.88) where recorded."""
    t, T, eff = tr.t, tr["T"], tr["effort"]
    out = decay_summary(t, T, late_from)
    out.update(
        {
            "max_effort": float(eff.max()),
            "t_max_effort": float(t[int(np.argmax(eff))]),
            "effort_t0": float(eff[0]),
            "max_T_eta_err_rel": float(np.max(np.abs(tr["T_eta_err"]) / T)),
            "max_jacobi_sweeps": int(tr["max_sweeps"][0]),
        }
    )
    if "dev_87_88" in tr.signals:
        out["max_rel_diff_3_87_vs_3_88"] = float(tr["dev_87_88"].max())
    return out


def eqv_exactness(tr: Trajectory, P: float, half_step: Callable[[], Trajectory] | None = None) -> dict[str, float]:
    """Fitted rate of T vs 2P and the deviation from T0 exp(-2Pt); with ``half_step`` (a rerun at dt/2)
    also the deviation's reduction factor (~16 for RK4: the deviation is integration error)."""
    t, T = tr.t, tr["T"]
    out = {
        "fitted_rate": log_rate(t, T),
        "predicted_rate_2P": 2 * P,
        "rel_rate_error": abs(log_rate(t, T) / (2 * P) - 1),
        "max_ln_deviation": exponential_error(t, T, 2 * P),
    }
    if half_step is not None:
        h = half_step()
        out["max_ln_deviation_half_dt"] = exponential_error(h.t, h["T"], 2 * P)
        out["deviation_reduction_at_half_dt"] = out["max_ln_deviation"] / out["max_ln_deviation_half_dt"]
    return out


def chain_half_step(system: System, P: float, params: dict[str, Any]) -> Callable[[], Trajectory]:
    """The EQV (3.88) run again at dt / 2 recording T only (the step-halving test of :func:`eqv_exactness`)."""

    def run() -> Trajectory:
        law = ChainLaw(system, "eqv_scalar", P)
        return simulate(
            system,
            law,
            t_final=params["t_final"],
            dt=params["dt"] / 2,
            signals=lambda t, q, v, tau, d: {"T": float(d.energy[1])},
        )

    return run


#: Below this, max |ln T - ln T0 + 2Pt| is at the level of rounding accumulated over ~10^4 steps.
ROUNDING_FLOOR = 1e-10


EXACT_CLAIM = "kinetic energy is T0 exp(-2 P^eta t) to within RK4 integration error (3.98)"


def exact_outcome(exact: dict[str, float], dt: float, tol: float) -> tuple[bool, str]:
    """(holds, detail) of :data:`EXACT_CLAIM`: the deviation is below ``tol`` and falls ~16x per halving of dt."""
    red = exact["deviation_reduction_at_half_dt"]
    at_floor = exact["max_ln_deviation"] < ROUNDING_FLOOR  # too small for a step-halving test
    return (
        exact["max_ln_deviation"] < tol and (at_floor or 10.0 < red < 24.0),
        f"max |ln T - ln T0 + 2Pt| = {exact['max_ln_deviation']:.2e} at dt = {dt} (limit {tol:.0e}), "
        f"{exact['max_ln_deviation_half_dt']:.2e} at dt/2 (x{red:.1f} smaller, RK4: ~16"
        f"{'; at the rounding floor' if at_floor else ''}); "
        f"fitted rate {exact['fitted_rate']:.10f} vs 2P = {exact['predicted_rate_2P']}",
    )


def exact_check(exact: dict[str, float], dt: float, tol: float) -> Check:
    """The claim :data:`EXACT_CLAIM` from :func:`eqv_exactness`'s measurements (:func:`exact_outcome`)."""
    holds, detail = exact_outcome(exact, dt, tol)
    return claim(EXACT_CLAIM, holds, detail, ref="(3.86), (3.98), Figs 3.9-3.11")


#: Limit on max |ln T - ln T0 + 2 P t| for the chains at dt = 0.005: measured 1.2e-7 (large rates,
#: Table 3.3), shrinking 15x per halving of dt (RK4), so the deviation is integration error.
EXP_TOL = 1e-6


def about(value: float | None, target: float) -> bool | None:
    """'about target', read as within 30 % (the 3.6.3 studies' reading of the text's 'about'); None if not measured."""
    return None if value is None else abs(value / target - 1) <= 0.3


def study_runs(runs: dict[str, Trajectory]) -> dict[str, Trajectory]:
    """The runs a chain study returns: each run's signals without the loop's state and the law's sweep
    count."""
    out: dict[str, Trajectory] = {}
    for name, tr in runs.items():
        signals = {k: v for k, v in tr.signals.items() if k not in ("max_sweeps", "q", "v", "tau")}
        out[name] = dataclasses.replace(tr, signals=signals)
    return out


def matched_run(name: str, tr: Trajectory) -> Trajectory:
    """The energy and effort of a gain-matched run (``T``, ``effort``), the only signals its figures draw."""
    return Trajectory.of(name, tr.t, T=tr["T"], effort=tr["effort"])


def jsonable(x: Any) -> Any:
    """``x`` with numpy arrays and scalars turned into lists and Python numbers (JSON-able metrics)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


# ----------------------------------------------------------------------------- rigid body


def rigid_body_system(params: dict[str, Any]) -> System:
    """The rigid body of 3.6.3.2 with ``params``' inertia, at rest in attitude and tumbling at ``omega0_deg``."""
    return System(
        "rigid_body",
        inertia=params["inertia"],
        sigma0=[0.0, 0.0, 0.0],
        omega0=np.radians(params["omega0_deg"]).tolist(),
        timestep=params["dt"],
    )


def run_rigid(
    system: System, kind: str, gain: float, params: dict[str, Any], ctx: Context | None, label: str
) -> Trajectory:
    """One closed-loop MuJoCo run of a rigid-body law (``kind`` "eqv": momentum feedback (3.107), "rate": (3.76))
    with its rates, torque, effort and T, and for "eqv" eta and the difference of (3.87) from (3.107)."""
    law = RigidBodyLaw(system, kind, gain)

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, d: mujoco.MjData) -> dict[str, Any]:
        omega, u = v[3:6], tau[3:6]
        out = {
            "omega": omega,
            "omega_norm": float(np.linalg.norm(omega)),
            "u": u,
            "effort": float(control_effort(u)),
            "T": float(d.energy[1]),
        }
        if kind == "eqv":  # (3.87) from the eigenfactors of I equals (3.107) for a scalar gain
            f = eigenfactors(law.inertia(q))
            u87 = eqv_feedback(f.C, f.S, omega, gain=gain)
            out["eta"] = eqv_velocity(f, omega)
            out["dev_87_107"] = float(np.linalg.norm(u87 - u) / max(float(np.linalg.norm(u)), 1e-300))
        return out

    return simulate(
        system,
        law,
        t_final=params["t_final"],
        dt=params["dt"],
        signals=signals,
        sinks=ctx.sinks_for(label) if ctx is not None else (),
        progress=bool(ctx and ctx.progress),
        label=label,
    )
