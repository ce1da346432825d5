"""EQV velocity feedback studies of dissertation 3.6.3 (Tables 3.3-3.5, Figs 3.9-3.11) on MuJoCo.

Three studies, one loop (:func:`eqv.sim.simulate`, RK4, the law evaluated at every stage):

* ``eqv-three-link-large`` (Table 3.3, Fig 3.9): three-link chain without spring, large initial
  rates; EQV feedback (3.87) against classical theta-dot feedback (3.89).
* ``eqv-three-link-isolated`` (Table 3.4, Fig 3.10): only link 3 moves initially; the EQV law's
  link-wise decoupling.
* ``eqv-rigid-body`` (Table 3.5, Fig 3.11): tumbling rigid body with a fully populated inertia;
  momentum feedback (3.107) against rate feedback (3.76).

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

import math
from typing import Any, Callable

import mujoco
import numpy as np

from controllers.velocity import (
    control_effort,
    eqv_feedback,
    eqv_feedback_scalar,
    momentum_feedback,
    rate_feedback,
)
from eqv.dynamics import EulerEquations
from eqv.eigenfactors import eigenfactors, eqv_velocity
from eqv.errors import PartialRunError
from eqv.inertia import euler_feedback_runs, physical_inertias
from eqv.lab.format import fmt
from eqv.lab.studies.registry import (
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim,
    claim_over,
    failed_run,
    later_window,
    register,
    results_per_run,
    single_run,
)
from eqv.laws import ChainLaw, RigidBodyLaw
from eqv.metrics import (
    exponential_error,
    first_crossing,
    log_rate,
    onset_of_linear_decay,
)
from eqv.reference import euler_rate_feedback
from eqv.sim import Trajectory, simulate, simulate_batch
from eqv.system import System
from eqv.tuning import match_gain, match_gains
from viz.figures import FigureSpec, Panel, run_signals

LN10 = math.log(10.0)

#: Table 3.5's inertia was lost in the OCR. Our choice: fully populated, positive definite
#: (eigenvalues 1.28, 7.83, 8.89 kg m^2), with |I omega0| / |omega0| = 6.06 = P^x / P^eta of the
#: table (2.0 / 0.33), so the table's gains give equal control effort at t0, the study's own rule.
RIGID_BODY_INERTIA = [[7.0, 3.0, 1.0], [3.0, 4.0, -2.0], [1.0, -2.0, 7.0]]

#: Table 3.5 without its lost inertia: initial rates, gains, the RK4 step and the run (and our late window).
TABLE_3_5: dict[str, Any] = {
    "omega0_deg": [90.0, -70.0, 50.0],
    "P_eta": 0.33,
    "P_x": 2.0,
    "dt": 0.1,
    "t_final": 15.0,
    "late_from": 10.0,
}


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


# ----------------------------------------------------------------------------- analysis helpers


def _decay_summary(t: np.ndarray, T: np.ndarray, late_from: float) -> dict[str, float]:
    overall = (math.log10(T[0]) - math.log10(T[-1])) / float(t[-1] - t[0])
    final = log_rate(t, T, late_from) / LN10
    return {
        "decades_per_s_overall": overall,
        "decades_per_s_final": final,
        "s_per_decade_final": 1.0 / final,
        "T0": float(T[0]),
        "T_final": float(T[-1]),
    }


def _f(x: Any) -> Any:
    """JSON-able floats/lists."""
    if isinstance(x, dict):
        return {k: _f(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_f(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


# ----------------------------------------------------------------------------- three-link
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


def _chain_law_metrics(tr: Trajectory, late_from: float) -> dict[str, Any]:
    t, T, eff = tr.t, tr["T"], tr["effort"]
    out = _decay_summary(t, T, late_from)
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


def _eqv_exactness(tr: Trajectory, P: float, half_step: Callable[[], Trajectory] | None = None) -> dict[str, float]:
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


def _chain_half_step(system: System, P: float, params: dict[str, Any]) -> Callable[[], Trajectory]:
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


def _exact_outcome(exact: dict[str, float], dt: float, tol: float) -> tuple[bool, str]:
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


def _exact_check(exact: dict[str, float], dt: float, tol: float) -> Check:
    holds, detail = _exact_outcome(exact, dt, tol)
    return claim(EXACT_CLAIM, holds, detail, ref="(3.86), (3.98), Figs 3.9-3.11")


def _trajectory(runs: dict[str, Trajectory]) -> dict[str, np.ndarray]:
    first = next(iter(runs.values()))
    out: dict[str, np.ndarray] = {"t": first.t}
    for prefix, tr in runs.items():
        if len(tr.t) != len(first.t):
            raise ValueError("runs of one study must share their time grid")
        for k, v in tr.signals.items():
            if k in ("max_sweeps", "q", "v", "tau"):
                continue
            out[f"{prefix}_{k}"] = v
        if "thetadot" in tr.signals:  # the dissertation's x-dot (Fig 3.10(i)); viz.figures reads "xdot"
            out[f"{prefix}_xdot"] = tr.signals["thetadot"]
    return out


#: Limit on max |ln T - ln T0 + 2 P t| for the chains at dt = 0.005: measured 1.2e-7 (large rates,
#: Table 3.3), shrinking 15x per halving of dt (RK4), so the deviation is integration error.
EXP_TOL = 1e-6


def _table_gain_runs(
    params: dict[str, Any], ctx: Context
) -> tuple[System, Trajectory, Trajectory, dict[str, Any], dict[str, Any], dict[str, float]]:
    """The three-link studies' runs at the table's gains: (system, EQV run, theta-dot run, their metrics,
    the EQV run's exactness against T0 exp(-2 P^eta t) with its step-halving rerun)."""
    sys_ = three_link_system(params)
    Pe, Px, late = float(params["P_eta"]), float(params["P_xdot"]), float(params["late_from"])
    eqv = run_chain(sys_, "eqv", Pe, params, ctx, "eqv")
    xd = run_chain(sys_, "xdot", Px, params, ctx, "xdot")
    me, mx = _chain_law_metrics(eqv, late), _chain_law_metrics(xd, late)
    return sys_, eqv, xd, me, mx, _eqv_exactness(eqv, Pe, _chain_half_step(sys_, Pe, params))


#: Table 3.3 prints x-dot(t0) as "[93 - 110 - 73]" deg/s, and the OCR renders minus signs and dashes alike.
#: The text admits two readings: both dashes are minus signs ([93, -110, -73], ``thetadot0_deg``, the run
#: the figure draws) or both are separators ([93, 110, 73], ``thetadot0_alt_deg``). A mixed reading would
#: need a separator in one gap and none in the other (the table's x(t0), "[-90 30 0]", has none): not admitted.
LARGE_READINGS = ("thetadot0_deg", "thetadot0_alt_deg")


def _reading_label(xdot0: Any) -> str:
    return "xdot0 = [" + ", ".join(f"{float(x):g}" for x in xdot0) + "] deg/s"


def _large_reading_runs(params: dict[str, Any], ctx: Context) -> list[tuple[str, System, Trajectory, Trajectory]]:
    """Both laws at the table's gains under each reading of x-dot(t0) (:data:`LARGE_READINGS`), each law's
    readings in one batch; the first reading's runs go to the sinks. Returns (label, system, EQV run,
    theta-dot run) per distinct reading."""
    readings = {_reading_label(params[k]): params[k] for k in LARGE_READINGS}  # equal readings run once
    systems = [three_link_system({**params, "thetadot0_deg": r}) for r in readings.values()]
    states = [s.initial_state() for s in systems]
    q0, v0 = np.array([q for q, _ in states]), np.array([v for _, v in states])
    eqv = run_chains(systems[0], "eqv", float(params["P_eta"]), q0, v0, params, ctx, "eqv")
    xd = run_chains(systems[0], "xdot", float(params["P_xdot"]), q0, v0, params, ctx, "xdot")
    for tr in (*eqv, *xd):
        if not tr.complete:
            raise failed_run(tr)
    return list(zip(readings, systems, eqv, xd))


def _match_both(
    sys_: System, me: dict[str, Any], mx: dict[str, Any], params: dict[str, Any]
) -> tuple[dict[str, Any], Trajectory, Trajectory]:
    """The matching rule of 3.6.3 both ways for one reading: P^eta matched to the theta-dot law's peak |Q|,
    P^xdot matched to the EQV law's; their metrics and the two matched runs."""
    late = float(params["late_from"])
    m_eta = match_gain(chain_peak_effort(sys_, "eqv", params), mx["max_effort"], bracket=(0.2, 0.6))
    m_x = match_gain(chain_peak_effort(sys_, "xdot", params), me["max_effort"], bracket=(1.0, 3.0))
    eqv_m = run_chain(sys_, "eqv", m_eta.gain, params, None, "eqv_matched")
    xd_m = run_chain(sys_, "xdot", m_x.gain, params, None, "xdot_matched")
    mem, mxm = _chain_law_metrics(eqv_m, late), _chain_law_metrics(xd_m, late)
    out = {
        f"match_{name}": {"gain": m.gain, "target": m.target, "peak": m.peak, "evaluations": m.evaluations}
        for name, m in (("P_eta_for_xdot_peak", m_eta), ("P_xdot_for_eqv_peak", m_x))
    }
    out.update(
        eqv_matched=mem,
        xdot_matched=mxm,
        final_rate_ratio_matched_eqv_over_xdot=mem["decades_per_s_final"] / mx["decades_per_s_final"],
        final_rate_ratio_eqv_over_matched_xdot=me["decades_per_s_final"] / mxm["decades_per_s_final"],
        residual_T_ratio_matched_xdot_over_eqv=mxm["T_final"] / me["T_final"],
    )
    return out, eqv_m, xd_m


def _large_measure(
    sys_: System, eqv: Trajectory, xd: Trajectory, params: dict[str, Any]
) -> tuple[dict[str, Any], Trajectory, Trajectory]:
    """Every measured statement of Table 3.3 / Fig 3.9 for one reading of x-dot(t0): the laws' metrics, the
    EQV run's exactness (with its step-halving rerun), both matchings, the effort crossing and the
    log-linear onsets; and the two matched runs."""
    Pe, late = float(params["P_eta"]), float(params["late_from"])
    me, mx = _chain_law_metrics(eqv, late), _chain_law_metrics(xd, late)
    matched, eqv_m, xd_m = _match_both(sys_, me, mx, params)
    t = eqv.t
    cross = first_crossing(t, eqv["effort"], xd["effort"])
    onset_Q_eqv = onset_of_linear_decay(t, eqv["effort"], Pe)
    metrics = {
        "eqv": me,
        "xdot": mx,
        "eqv_exponential": _eqv_exactness(eqv, Pe, _chain_half_step(sys_, Pe, params)),
        **matched,
        "final_rate_ratio_eqv_over_xdot": me["decades_per_s_final"] / mx["decades_per_s_final"],
        "t_eqv_effort_below_xdot": cross,
        "ke_fraction_removed_at_crossing": None
        if cross is None
        else 1.0 - float(np.interp(cross, t, eqv["T"])) / float(eqv["T"][0]),
        "xdot_T_linear_onset_s": onset_of_linear_decay(t, xd["T"], mx["decades_per_s_final"] * LN10),
        "xdot_effort_linear_onset_s": onset_of_linear_decay(t, xd["effort"], mx["decades_per_s_final"] * LN10 / 2),
        "eqv_effort_linear_onset_s": onset_Q_eqv,
        "ke_fraction_removed_at_eqv_effort_linear_onset": 1.0
        - float(np.interp(onset_Q_eqv, t, eqv["T"])) / float(eqv["T"][0]),
    }
    return metrics, eqv_m, xd_m


def _about(value: float | None, target: float) -> bool | None:
    """'about target', read as within 30 % (the convention of this module's 'about' claims)."""
    return None if value is None else abs(value / target - 1) <= 0.3


def _large_outcomes(m: dict[str, Any], dt: float) -> dict[str, tuple[bool | None, str]]:
    """Each claim of :data:`LARGE_CLAIMS` measured under one reading: (holds, detail)."""
    me, mx = m["eqv"], m["xdot"]
    ratio = m["final_rate_ratio_eqv_over_xdot"]
    r_eta, r_x = m["final_rate_ratio_matched_eqv_over_xdot"], m["final_rate_ratio_eqv_over_matched_xdot"]
    oe, ox = m["eqv_effort_linear_onset_s"], m["xdot_effort_linear_onset_s"]
    names = [c[0] for c in LARGE_CLAIMS]
    values = [
        _exact_outcome(m["eqv_exponential"], dt, EXP_TOL),
        (abs(me["s_per_decade_final"] / 1.5 - 1) < 0.15, f"{me['s_per_decade_final']:.3f} s per decade of T"),
        (abs(mx["s_per_decade_final"] / 5 - 1) < 0.3, f"{mx['s_per_decade_final']:.3f} s per decade of T"),
        (ratio > 2, f"final decay-rate ratio {ratio:.3f}"),
        (
            abs(me["max_effort"] / 3.5 - 1) < 0.15 and abs(mx["max_effort"] / 3.5 - 1) < 0.15,
            f"max |Q| EQV {me['max_effort']:.3f} (t = {me['t_max_effort']:.2f} s), xdot {mx['max_effort']:.3f} "
            f"N m (t = {mx['t_max_effort']:.2f} s)",
        ),
        (
            r_eta > 1 and r_x > 1,
            f"P_eta matched {m['match_P_eta_for_xdot_peak']['gain']:.4f}: ratio {r_eta:.3f}; "
            f"P_xdot matched {m['match_P_xdot_for_eqv_peak']['gain']:.4f}: ratio {r_x:.3f}",
        ),
        (_about(oe, 1.0), f"EQV |Q| log-linear from t = {fmt(oe)} s"),
        (_about(ox, 6.0), f"xdot |Q| log-linear from t = {fmt(ox)} s"),
    ]
    return dict(zip(names, values))


_WHY_EFFORT = (
    "neither reading of Table 3.3's x-dot(t0) gives the table's gains equal efforts near 3.5 N m: with the minus "
    "signs the EQV law's |Q| is 6.92 N m at t0 and the xdot law's peak 5.47; with dashes 3.73 at t0 and 2.82"
)
#: Table 3.3 / Fig 3.9's claims: (statement, where, expected status over the readings, why). The tolerances are
#: those fixed before the sign readings were run; 'about' is within 30 %.
LARGE_CLAIMS: tuple[tuple[str, str, str, str], ...] = (
    (EXACT_CLAIM, "(3.86), (3.98), Figs 3.9-3.11", "reproduced", ""),
    ("EQV: one decade of T per ~1.5 s (within 15%)", "3.6.3.1, Fig 3.9", "reproduced", ""),
    ("xdot: one decade of T per ~5 s at the end (within 30%)", "3.6.3.1, Fig 3.9", "reproduced", ""),
    ("EQV final decay ~3x faster than xdot (ratio > 2)", "3.6.3.1, Fig 3.9", "reproduced", ""),
    ("both laws reach a maximum control effort of about 3.5 N m", "3.6.3.1, Table 3.3", "not reproduced", _WHY_EFFORT),
    (
        "for a given maximum control effort the EQV law has the larger final decay rate (both matchings)",
        "3.6.3.1, Fig 3.9",
        "reproduced",
        "",
    ),
    (
        "the EQV law's |Q| decays log-linearly after only about 1 s",
        "3.6.3.1, Fig 3.9(i)",
        "not reproduced",
        "the onset (local log rate of |Q| within 10 % of P^eta) is 1.35 s with the minus signs and 0.42 s with "
        "dashes: both outside 'about 1 s'",
    ),
    (
        "the xdot law's |Q| decays log-linearly only after about 6 s",
        "3.6.3.1, Fig 3.9(i)",
        "not evaluable",
        "it hangs on the lost signs of x-dot(t0): the onset is 9.84 s with the minus signs, 6.24 s with dashes",
    ),
)


def _per_reading_row(
    quantity: str,
    per: dict[str, dict[str, Any]],
    get: Callable[[dict[str, Any]], Any],
    dissertation: Any,
    note: str = "",
) -> Row:
    """One side-by-side row holding a quantity under every reading, ``a / b`` in the readings' order."""
    return Row(quantity, " / ".join(fmt(get(m)) for m in per.values()), dissertation, note)


def _large_rows(per: dict[str, dict[str, Any]], Pe: float, late: float) -> list[Row]:
    labels = " / ".join(per)
    g: dict[str, tuple[Callable[[dict[str, Any]], Any], Any, str]] = {
        "EQV fitted T decay rate (1/s)": (lambda m: m["eqv_exponential"]["fitted_rate"], 2 * Pe, "(3.98): 2 P^eta"),
        "EQV max |ln T - (ln T0 - 2Pt)|": (lambda m: m["eqv_exponential"]["max_ln_deviation"], 0.0, "RK4 error"),
        "EQV s per decade of T": (lambda m: m["eqv"]["s_per_decade_final"], 1.5, "ln10/(2*0.7) = 1.645"),
        "xdot s per decade of T (final)": (lambda m: m["xdot"]["s_per_decade_final"], 5.0, f"fit over t >= {late} s"),
        "xdot T linear (log) after (s)": (lambda m: m["xdot_T_linear_onset_s"], "a few", "local rate within 10%"),
        "xdot |Q| linear (log) after (s)": (lambda m: m["xdot_effort_linear_onset_s"], 6.0, ""),
        "EQV |Q| linear (log) after (s)": (lambda m: m["eqv_effort_linear_onset_s"], 1.0, "local rate vs P^eta"),
        "EQV |Q(t0)| (N m)": (lambda m: m["eqv"]["effort_t0"], None, "table gains"),
        "EQV max |Q| (N m)": (lambda m: m["eqv"]["max_effort"], 3.5, ""),
        "xdot max |Q| (N m)": (lambda m: m["xdot"]["max_effort"], 3.5, ""),
        "t of xdot max |Q| (s)": (lambda m: m["xdot"]["t_max_effort"], None, ""),
        "KE fraction removed when EQV |Q| < xdot |Q| for good": (
            lambda m: m["ke_fraction_removed_at_crossing"],
            0.9,
            "",
        ),
        "t of that crossing (s)": (lambda m: m["t_eqv_effort_below_xdot"], None, ""),
        "KE fraction removed when EQV |Q| turns log-linear": (
            lambda m: m["ke_fraction_removed_at_eqv_effort_linear_onset"],
            0.9,
            "",
        ),
        "P_eta matched to xdot peak": (lambda m: m["match_P_eta_for_xdot_peak"]["gain"], Pe, ""),
        "P_xdot matched to EQV peak": (lambda m: m["match_P_xdot_for_eqv_peak"]["gain"], 1.0, ""),
        "final decay ratio EQV/xdot (table gains)": (lambda m: m["final_rate_ratio_eqv_over_xdot"], 3.0, ""),
        "final decay ratio, P_eta matched": (lambda m: m["final_rate_ratio_matched_eqv_over_xdot"], None, ""),
        "final decay ratio, P_xdot matched": (lambda m: m["final_rate_ratio_eqv_over_matched_xdot"], None, ""),
    }
    rows = [Row("x-dot(t0) readings (deg/s)", labels.replace("xdot0 = ", ""), "[93 - 110 - 73]", "minus or dash")]
    return rows + [_per_reading_row(q, per, f, d, n) for q, (f, d, n) in g.items()]


def run_large(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.3 / Fig 3.9: large initial rotation, EQV (3.87) vs theta-dot feedback (3.89), under each reading
    of the table's x-dot(t0) signs (:data:`LARGE_READINGS`); the figure draws the first reading."""
    Pe, late = float(params["P_eta"]), float(params["late_from"])
    per: dict[str, dict[str, Any]] = {}
    matched: dict[str, tuple[Trajectory, Trajectory]] = {}
    runs = _large_reading_runs(params, ctx)
    for label, sys_, eqv, xd in runs:
        per[label], *pair = _large_measure(sys_, eqv, xd, params)
        matched[label] = (pair[0], pair[1])
    outcomes = {label: _large_outcomes(m, float(params["dt"])) for label, m in per.items()}
    dev = {label: m["eqv"]["max_rel_diff_3_87_vs_3_88"] for label, m in per.items()}
    checks = [
        Check(
            "(3.87) with eigenfactors equals (3.88) for scalar P^eta (every reading)",
            max(dev.values()) < 1e-10,
            "; ".join(f"{label}: max relative difference {d:.1e}" for label, d in dev.items()),
        )
    ]
    checks += [
        claim_over(name, {label: o[name] for label, o in outcomes.items()}, ref=ref, expected=exp, why=why)
        for name, ref, exp, why in LARGE_CLAIMS
    ]
    reference = {
        "thetadot0_deg_printed": "[93 - 110 - 73]",
        "eqv_s_per_decade": 1.5,
        "xdot_s_per_decade": 5.0,
        "max_effort_both": 3.5,
        "eqv_effort_linear_onset_s": 1.0,
        "xdot_effort_linear_onset_s": 6.0,
        "speedup": 3.0,
        "ke_fraction_removed_at_crossing": 0.9,
        "P_eta": Pe,
        "P_xdot": float(params["P_xdot"]),
    }
    first, _, eqv, xd = runs[0]
    eqv_m, xd_m = matched[first]
    traj = _trajectory({"eqv": eqv, "xdot": xd})
    traj.update(
        {
            "eqv_matched_T": eqv_m["T"],
            "eqv_matched_effort": eqv_m["effort"],
            "xdot_matched_T": xd_m["T"],
            "xdot_matched_effort": xd_m["effort"],
        }
    )
    metrics = {"readings": list(per), "by_reading": per}
    return StudyResult(_f(metrics), reference, checks, traj, _large_rows(per, Pe, late))


def run_isolated(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.4 / Fig 3.10: only link 3 moves; the EQV law's link-wise decoupling."""
    sys_, eqv, xd, me, mx, exact = _table_gain_runs(params, ctx)
    Pe, Px = float(params["P_eta"]), float(params["P_xdot"])
    m_eta = match_gain(chain_peak_effort(sys_, "eqv", params), mx["max_effort"], bracket=(0.5, 1.0))

    def decoupling(tr: Trajectory) -> dict[str, float]:
        w, Q = np.abs(tr["thetadot"]).max(axis=0), np.abs(tr["Q"]).max(axis=0)
        return {
            "peak_thetadot1_over_3": float(w[0] / w[2]),
            "peak_thetadot2_over_3": float(w[1] / w[2]),
            "peak_Q1_over_Q3": float(Q[0] / Q[2]),
            "peak_Q2_over_Q3": float(Q[1] / Q[2]),
        }

    de, dx = decoupling(eqv), decoupling(xd)
    t = eqv.t
    cross = first_crossing(t, eqv["effort"], xd["effort"])
    frac = None if cross is None else 1.0 - float(np.interp(cross, t, eqv["T"])) / float(eqv["T"][0])
    # Q_2 / Q_3 of the EQV law decay at one rate (Fig 3.10(iii)): the ratio's spread over the run
    q23 = eqv["Q"][:, 1] / eqv["Q"][:, 2]
    metrics = {
        "eqv": me,
        "xdot": mx,
        "eqv_exponential": exact,
        "eqv_decoupling": de,
        "xdot_decoupling": dx,
        "match_P_eta_for_xdot_peak": {
            "gain": m_eta.gain,
            "target": m_eta.target,
            "peak": m_eta.peak,
            "evaluations": m_eta.evaluations,
        },
        "peak_effort_ratio_eqv_over_xdot": me["max_effort"] / mx["max_effort"],
        "eqv_Q2_over_Q3_range": [float(q23.min()), float(q23.max())],
        "t_eqv_effort_below_xdot": cross,
        "ke_fraction_removed_at_crossing": frac,
        "final_rate_ratio_eqv_over_xdot": me["decades_per_s_final"] / mx["decades_per_s_final"],
    }
    reference = {
        "P_eta": Pe,
        "P_xdot": Px,
        "equal_max_effort": True,
        "eqv_links_1_2_near_rest": True,
        "eqv_Q1_near_zero": True,
        "ke_fraction_removed_at_crossing": 0.9,
    }
    ratio_ok = max(de["peak_thetadot1_over_3"], de["peak_thetadot2_over_3"]) < 0.05
    checks = [
        _exact_check(exact, params["dt"], EXP_TOL),
        claim(
            "EQV keeps links 1-2 near rest (peak |thetadot_1,2| < 5% of link 3's)",
            ratio_ok,
            f"EQV {de['peak_thetadot1_over_3']:.4f}, {de['peak_thetadot2_over_3']:.4f}; "
            f"xdot {dx['peak_thetadot1_over_3']:.4f}, {dx['peak_thetadot2_over_3']:.4f}",
            ref="3.6.3.1, Table 3.4, Fig 3.10",
        ),
        claim(
            "xdot law sets all links moving (peak |thetadot_1,2| > 5% of link 3's)",
            min(dx["peak_thetadot1_over_3"], dx["peak_thetadot2_over_3"]) > 0.05,
            f"xdot {dx['peak_thetadot1_over_3']:.4f}, {dx['peak_thetadot2_over_3']:.4f}",
            ref="3.6.3.1, Fig 3.10",
        ),
        claim(
            "EQV Q_1 near zero (peak |Q_1| < 5% of peak |Q_3|), xdot Q_1 active",
            de["peak_Q1_over_Q3"] < 0.05 and dx["peak_Q1_over_Q3"] > 10 * de["peak_Q1_over_Q3"],
            f"EQV {de['peak_Q1_over_Q3']:.4f}, xdot {dx['peak_Q1_over_Q3']:.4f}",
            ref="3.6.3.1, Fig 3.10",
        ),
        claim(
            "table gains give equal maximum effort (within 5%)",
            abs(metrics["peak_effort_ratio_eqv_over_xdot"] - 1) < 0.05,
            f"EQV {me['max_effort']:.5f} N m, xdot {mx['max_effort']:.5f} N m; matched P_eta = {m_eta.gain:.4f}",
            ref="3.6.3.1, Table 3.4",
        ),
    ]
    rows = [
        Row("EQV fitted T decay rate (1/s)", exact["fitted_rate"], 2 * Pe, "(3.98)"),
        Row("EQV max |ln T - (ln T0 - 2Pt)|", exact["max_ln_deviation"], 0.0, "RK4 integration error"),
        Row("EQV peak |thetadot_1| / |thetadot_3|", de["peak_thetadot1_over_3"], "~0", ""),
        Row("EQV peak |thetadot_2| / |thetadot_3|", de["peak_thetadot2_over_3"], "~0", ""),
        Row("xdot peak |thetadot_1| / |thetadot_3|", dx["peak_thetadot1_over_3"], "all links move", ""),
        Row("xdot peak |thetadot_2| / |thetadot_3|", dx["peak_thetadot2_over_3"], "all links move", ""),
        Row("EQV peak |Q_1| / |Q_3|", de["peak_Q1_over_Q3"], "~0", ""),
        Row("xdot peak |Q_1| / |Q_3|", dx["peak_Q1_over_Q3"], "active", ""),
        Row("max |Q| EQV / xdot (N m)", f"{me['max_effort']:.4f} / {mx['max_effort']:.4f}", "equal", ""),
        Row("P_eta matched to xdot peak", m_eta.gain, Pe, ""),
        Row("KE fraction removed when EQV |Q| < xdot |Q|", frac, 0.9, f"t = {cross}"),
        Row(
            "EQV s per decade / xdot s per decade",
            f"{me['s_per_decade_final']:.3f} / {mx['s_per_decade_final']:.3f}",
            None,
            "",
        ),
    ]
    return StudyResult(_f(metrics), reference, checks, _trajectory({"eqv": eqv, "xdot": xd}), rows)


# ----------------------------------------------------------------------------- rigid body


#: Limit on max |ln T - ln T0 + 2 P t| for the rigid body at dt = 0.1 (measured: see results).
RIGID_EXP_TOL = 1e-4


def rigid_body_system(params: dict[str, Any]) -> System:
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


def _rigid_measure(
    params: dict[str, Any], ctx: Context
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Trajectory], list[dict[str, Any]]]:
    """The MuJoCo runs of Table 3.5 / Fig 3.11 for the chosen inertia: (metrics, reference, the runs ``eqv``,
    ``rate``, ``rate_matched``, the coupling sweep)."""
    sys_ = rigid_body_system(params)
    Pe, Px, late = float(params["P_eta"]), float(params["P_x"]), float(params["late_from"])
    I = np.asarray(params["inertia"], float)
    q0, v0 = sys_.initial_state()
    I_mj = sys_.mass_matrix(q0)[3:6, 3:6]
    eqv = run_rigid(sys_, "eqv", Pe, params, ctx, "eqv")
    rate = run_rigid(sys_, "rate", Px, params, ctx, "rate")

    def peak(kind: str) -> Callable[[float], float]:
        return lambda g: float(run_rigid(sys_, kind, g, params, None, "match")["effort"].max())

    m_x = match_gain(peak("rate"), float(eqv["effort"].max()), bracket=(1.0, 3.0))
    rate_m = run_rigid(sys_, "rate", m_x.gain, params, None, "rate_matched")
    t = eqv.t
    exact = _eqv_exactness(
        eqv, Pe, lambda: run_rigid(sys_, "eqv", Pe, {**params, "dt": params["dt"] / 2}, None, "half")
    )
    se, sr, srm = (_decay_summary(t, tr["T"], late) for tr in (eqv, rate, rate_m))
    ref_w = euler_rate_feedback(I, np.radians(params["omega0_deg"]), Px, t)
    mj_vs_euler = float(np.abs(rate["omega"] - ref_w).max() / np.abs(ref_w).max())
    w_cross = first_crossing(t, eqv["omega_norm"], rate["omega_norm"])
    onset = onset_of_linear_decay(t, rate["T"], sr["decades_per_s_final"] * LN10)
    ev = np.linalg.eigvalsh(I)
    endgame = 2 * Px / ev[-1]  # linearised (3.73) with u = -P omega: slowest omega mode P / lam_max(I)
    endgame_measured = sr["decades_per_s_final"] * LN10
    sweep = _coupling_sweep(params)
    metrics = {
        "inertia": I.tolist(),
        "inertia_eigenvalues": ev.tolist(),
        "inertia_mujoco_max_abs_diff": float(np.abs(I_mj - I).max()),
        "eqv_exponential": exact,
        "eqv": se,
        "rate": sr,
        "rate_matched": srm,
        "max_rel_diff_3_87_vs_3_107": float(eqv["dev_87_107"].max()),
        "max_effort_eqv": float(eqv["effort"].max()),
        "max_effort_rate": float(rate["effort"].max()),
        "effort_t0_eqv": float(eqv["effort"][0]),
        "effort_t0_rate": float(rate["effort"][0]),
        "match_P_x_for_eqv_peak": {
            "gain": m_x.gain,
            "target": m_x.target,
            "peak": m_x.peak,
            "evaluations": m_x.evaluations,
        },
        "residual_T_ratio_rate_over_eqv": sr["T_final"] / se["T_final"],
        "residual_T_ratio_matched_rate_over_eqv": srm["T_final"] / se["T_final"],
        "rate_T_linear_onset_s": onset,
        "t_eqv_omega_below_rate": w_cross,
        "rate_mujoco_vs_euler_scipy_max_rel": mj_vs_euler,
        "rate_endgame_T_rate_predicted_2Px_over_lam_max": endgame,
        "rate_endgame_T_rate_measured": endgame_measured,
        "coupling_sweep": sweep,
    }
    reference = {
        "P_eta": Pe,
        "P_x": Px,
        "inertia": "lost in OCR (digits 5 7 4 3 4 5)",
        "residual_T_ratio_rate_over_eqv": "> 100",
        "rate_T_linear_onset_s": 2.0,
        "t_eqv_omega_below_rate": 6.0,
        "equal_max_effort_at_t0": True,
    }
    return metrics, reference, {"eqv": eqv, "rate": rate, "rate_matched": rate_m}, sweep


def _coupling_sweep(params: dict[str, Any]) -> list[dict[str, Any]]:
    """I_c = diag(I) + c (I - diag(I)) for the sweep's c, the rate gain matched: how the ratio hangs on coupling."""
    I = np.asarray(params["inertia"], float)
    Pe = float(params["P_eta"])
    sweep = []
    D = np.diag(np.diag(I))
    for c in params["coupling_sweep"]:  # I_c = diag(I) + c (I - diag(I)): how the claim depends on coupling
        Ic = D + float(c) * (I - D)
        pc = {**params, "inertia": Ic.tolist()}
        sc = rigid_body_system(pc)
        e_c = run_rigid(sc, "eqv", Pe, pc, None, "sweep")
        mc = match_gain(
            lambda g: float(run_rigid(sc, "rate", g, pc, None, "match")["effort"].max()),
            float(e_c["effort"].max()),
            bracket=(0.5, 4.0),
        )
        r_c = run_rigid(sc, "rate", mc.gain, pc, None, "sweep")
        sweep.append(
            {
                "coupling": float(c),
                "inertia": Ic.tolist(),
                "inertia_eigenvalues": np.linalg.eigvalsh(Ic).tolist(),
                "P_x_matched": mc.gain,
                "residual_T_ratio_rate_over_eqv": float(r_c["T"][-1] / e_c["T"][-1]),
                "max_T_factor_between_laws": _T_factor(r_c["T"], e_c["T"]),
            }
        )
    return sweep


def _T_factor(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """exp(max_t |ln(T_a(t) / T_b(t))|): the largest factor between two runs' kinetic energies along the motion."""
    return float(np.exp(np.max(np.abs(np.log(T_a / T_b)), axis=-1)))


#: "Almost identically" read as: the two laws' kinetic energies within this factor at every instant (gains
#: matched by the equal-effort rule), fixed before any run.
NEAR_DIAGONAL_T_FACTOR = 2.0
#: The coupling sweep's entries up to this scaling of the off-diagonal terms count as near-diagonal.
NEAR_DIAGONAL_COUPLING = 0.1


def _near_diagonal_search(params: dict[str, Any], chosen: np.ndarray) -> dict[str, np.ndarray]:
    """The two laws on diagonal inertias (:mod:`eqv.inertia`'s principal moments, unturned), the rate gain
    matched by the equal-effort rule: per inertia the largest factor between their kinetic energies along the
    motion (NaN where the matching bracket misses the target). Run 0 is ``chosen`` (the coupling sweep's most
    nearly diagonal inertia, to hold the batch to its MuJoCo runs)."""
    n = int(params["near_diagonal_samples"])
    J = np.linalg.eigvalsh(
        physical_inertias(n, moments=tuple(params["search_moments"]), seed=int(params["search_seed"]) + 1)
    )
    I = np.concatenate([chosen[None], np.einsum("ki,ij->kij", J, np.eye(3))])
    w0 = np.radians(np.asarray(params["omega0_deg"], float))
    step = {"dt": float(params["dt"]), "t_final": float(params["t_final"])}
    e = euler_feedback_runs(I, w0, kind="momentum", gain=float(params["P_eta"]), **step)
    gains, _, T_rate = _search_matching(I, w0, e.effort.max(axis=1), e.T[:, -1], step)
    factor = np.full(len(I), math.nan)
    ok = np.isfinite(gains)
    if ok.any():
        factor[ok] = np.exp(np.max(np.abs(np.log(T_rate[ok] / e.T[ok])), axis=1))
    spread = np.linalg.eigvalsh(I)
    return {"factor": factor, "P_x_matched": gains, "moment_spread": spread[:, 2] / spread[:, 0]}


#: Bracket of the rate gain for the batched matching of the search (RK4 at 0.1 s stays stable for the
#: smallest principal moment 0.5: P_x dt / J_min <= 1.6 < 2.8).
SEARCH_RATE_GAINS = (0.1, 8.0)


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _rigid_search(params: dict[str, Any], chosen: np.ndarray) -> dict[str, Any]:
    """The constrained physical search for Table 3.5's lost inertia (:mod:`eqv.inertia`).

    Run 0 is the chosen inertia (to hold the batched integration to the MuJoCo runs), runs 1..n are
    ``search_samples`` physical inertias (positive principal moments in ``search_moments`` kg m^2 meeting the
    triangle inequality, randomly turned: fully populated). Euler's equations (3.73), RK4 at the table's step,
    both laws at the table's gains. The *features* the text states about the motion select the found set:
    residual-T ratio > 100 at t_f and the |omega| crossing at about 6 s (within 30 %). On the found set (and
    run 0) the equal-effort rule is applied too (:func:`eqv.tuning.match_gains`)."""
    I = np.concatenate(
        [
            chosen[None],
            physical_inertias(
                int(params["search_samples"]), moments=tuple(params["search_moments"]), seed=int(params["search_seed"])
            ),
        ]
    )
    w0 = np.radians(np.asarray(params["omega0_deg"], float))
    Pe, Px, late = float(params["P_eta"]), float(params["P_x"]), float(params["late_from"])
    step = {"dt": float(params["dt"]), "t_final": float(params["t_final"])}
    e = euler_feedback_runs(I, w0, kind="momentum", gain=Pe, **step)
    r = euler_feedback_runs(I, w0, kind="rate", gain=Px, **step)
    w_e, w_r = np.linalg.norm(e.omega, axis=2), np.linalg.norm(r.omega, axis=2)
    ratio = r.T[:, -1] / e.T[:, -1]
    cross = np.array([_nan(first_crossing(e.t, a, b)) for a, b in zip(w_e, w_r)])
    found = (ratio > 100) & (np.abs(cross / 6.0 - 1) <= 0.3)
    found[0] = False  # the chosen inertia is reported apart
    idx = np.concatenate([[0], np.nonzero(found)[0]])
    onset = np.array([onset_of_linear_decay(r.t, r.T[k], log_rate(r.t, r.T[k], late)) for k in idx])
    gains, matched_ratio, _ = _search_matching(I[idx], w0, e.effort[idx].max(axis=1), e.T[idx, -1], step)
    return {
        "inertia": I,
        "eigenvalues": np.linalg.eigvalsh(I),
        "omega_eqv": e.omega[0],
        "omega_rate": r.omega[0],
        "ratio": ratio,
        "cross": cross,
        "found": found,
        "found_index": idx[1:],
        "effort_t0_ratio": e.effort[idx, 0] / r.effort[idx, 0],
        "onset": onset,
        "P_x_matched": gains,
        "matched_ratio": matched_ratio,
    }


def _search_matching(
    I: np.ndarray, w0: np.ndarray, target: np.ndarray, T_eqv_final: np.ndarray, step: dict[str, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The equal-effort rule on the search's runs: P_x whose peak |u| is the momentum law's, the residual-T
    ratio then and the matched runs' T histories; NaN for a run whose target lies outside the efforts at
    :data:`SEARCH_RATE_GAINS`' ends."""

    def peaks(sel: np.ndarray, g: Any) -> np.ndarray:
        return euler_feedback_runs(I[sel], w0, kind="rate", gain=g, **step).effort.max(axis=1)

    every = np.arange(len(I))
    lo, hi = (peaks(every, g) for g in SEARCH_RATE_GAINS)
    ok = np.nonzero((lo <= target) & (hi >= target))[0]
    gains, ratio = np.full(len(I), math.nan), np.full(len(I), math.nan)
    T = np.full((len(I), int(round(step["t_final"] / step["dt"])) + 1), math.nan)
    if ok.size:
        gains[ok] = match_gains(lambda g: peaks(ok, g), target[ok], bracket=SEARCH_RATE_GAINS)
        r_m = euler_feedback_runs(I[ok], w0, kind="rate", gain=gains[ok], **step)
        ratio[ok] = r_m.T[:, -1] / T_eqv_final[ok]
        T[ok] = r_m.T
    return gains, ratio, T


def _range(x: np.ndarray, f: str = ".3g") -> str:
    x = x[np.isfinite(x)]
    return "none" if x.size == 0 else f"{x.min():{f}} .. {x.max():{f}}"


def _searched_claim(
    name: str, chosen: tuple[bool | None, str], over: np.ndarray, detail: str, *, ref: str, why: str
) -> Check:
    """A claim that hangs on Table 3.5's lost inertia: its outcome for the chosen inertia and over the inertias
    of the search (``over``: one outcome each). Reproduced (not reproduced) only if every one of them and the
    chosen inertia agree; otherwise not evaluable, with the range of outcomes in the detail."""
    outcomes = {bool(chosen[0]) if chosen[0] is not None else None, *(bool(o) for o in over)}
    holds = outcomes.pop() if len(outcomes) == 1 and over.size else None
    text = f"chosen inertia: {chosen[1]}; {detail}: {int(np.sum(over))} of {over.size} meet it"
    return claim(name, holds, text, ref=ref, expected="not evaluable", why=why, evidence=T35_EVIDENCE)


T35_EVIDENCE = "sweeps/table35-readings.json, docs/table-3.5-readings.md"
_WHY_INERTIA = (
    "Table 3.5's inertia is lost in the OCR; [[7,3,1],[3,4,-2],[1,-2,7]] is our choice, and over physical "
    "inertias (principal moments in the searched range, triangle inequality) the outcome goes both ways"
)


def _rigid_claims(m: dict[str, Any], s: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """The claims of 3.6.3.2 that hang on the lost inertia, each for the chosen inertia and over the search."""
    n, fi = len(s["ratio"]) - 1, s["found_index"]
    lo, hi = params["search_moments"]
    space = f"{n} physical inertias (principal moments {lo:g}-{hi:g} kg m^2)"
    found = f"the {len(fi)} of them with both stated features (T ratio > 100, |omega| crossing 4.2-7.8 s)"
    on, mr, er = s["onset"], s["matched_ratio"], s["effort_t0_ratio"]
    ref11 = "3.6.3.2, Fig 3.11"
    rows = (
        (
            "residual T of rate feedback > 100x momentum feedback's (table gains)",
            (s["ratio"][0] > 100, f"ratio {s['ratio'][0]:.4g}"),
            s["ratio"][1:] > 100,
            f"{space}, ratio {_range(s['ratio'][1:])}",
        ),
        (
            "|omega| under the momentum law is smaller only after about 6 s",
            (_about(_none(s["cross"][0]), 6.0), f"crossing at t = {fmt(_none(s['cross'][0]))} s"),
            np.abs(s["cross"][1:] / 6.0 - 1) <= 0.3,
            f"{space}, crossing {_range(s['cross'][1:])} s",
        ),
        (
            "equal maximum effort at t0 with the table's gains (within 1%)",
            (abs(er[0] - 1) < 0.01, f"|u_eqv(t0)| / |u_rate(t0)| = {er[0]:.4f}"),
            np.abs(er[1:] - 1) < 0.01,
            f"{found}, ratio {_range(er[1:])}",
        ),
        (
            "the rate law's T becomes exponential only after about 2 s",
            (_about(float(on[0]), 2.0), f"log-linear from t = {on[0]:.3g} s"),
            np.abs(on[1:] / 2.0 - 1) <= 0.3,
            f"{found}, onset {_range(on[1:])} s",
        ),
        (
            "residual T ratio > 100 with the rate gain matched by the equal-effort rule",
            (
                mr[0] > 100,
                f"P_x matched {m['match_P_x_for_eqv_peak']['gain']:.4f}: ratio {m['residual_T_ratio_matched_rate_over_eqv']:.4g}",
            ),
            mr[1:][np.isfinite(mr[1:])] > 100,
            f"{found} and matched in P_x {SEARCH_RATE_GAINS} ({int(np.isfinite(mr[1:]).sum())}), "
            f"P_x matched {_range(s['P_x_matched'][1:])}, ratio {_range(mr[1:])}",
        ),
    )
    ref = {0: ref11, 1: ref11, 2: "3.6.3.2, Table 3.5", 3: ref11, 4: ref11}
    return [_searched_claim(nm, ch, ov, d, ref=ref[i], why=_WHY_INERTIA) for i, (nm, ch, ov, d) in enumerate(rows)]


def _nearest_diagonal(sweep: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The coupling sweep's most nearly diagonal entry and its most coupled one."""
    by = sorted(sweep, key=lambda d: d["coupling"])
    return by[0], by[-1]


def _near_diagonal_checks(
    sweep: list[dict[str, Any]], nd: dict[str, np.ndarray], params: dict[str, Any]
) -> list[Check]:
    """The end of 3.6.3.2: with [I] near-diagonal "the eta and x-dot control laws perform almost identically".
    Measured on the coupling sweep's MuJoCo runs (the two laws' kinetic energies along the motion, gains matched)
    and over diagonal physical inertias (:func:`_near_diagonal_search`)."""
    near, full = _nearest_diagonal(sweep)
    f0, fb = near["max_T_factor_between_laws"], float(nd["factor"][0])
    over, spread = nd["factor"][1:], nd["moment_spread"][1:]
    met = over[np.isfinite(over)] <= NEAR_DIAGONAL_T_FACTOR
    lo, hi = params["search_moments"]
    eig = np.round(near["inertia_eigenvalues"], 3).tolist()
    chosen = (
        f0 <= NEAR_DIAGONAL_T_FACTOR if near["coupling"] <= NEAR_DIAGONAL_COUPLING else None,
        ("" if near["coupling"] <= NEAR_DIAGONAL_COUPLING else "not near-diagonal (no sweep entry <= x0.1), ")
        + f"diag(I) + {near['coupling']:g} (I - diag(I)) (moments {eig}), P_x matched {near['P_x_matched']:.4f}: the "
        f"two laws' T differ by up to x{f0:.3g} along the MuJoCo runs (x{full['max_T_factor_between_laws']:.3g} at "
        f"coupling x{full['coupling']:g})",
    )
    small = np.isfinite(over) & (spread <= 1.2)
    detail = (
        f"{over.size} diagonal physical inertias (moments {lo:g}-{hi:g} kg m^2, {int(np.isfinite(over).sum())} matched "
        f"in P_x {SEARCH_RATE_GAINS}), factor {_range(over)}; with moment spread lambda_max / lambda_min <= 1.2: "
        f"{_range(over[small])} ({int(small.sum())}); 'almost identically' read as T within x{NEAR_DIAGONAL_T_FACTOR:g}"
    )
    why = (
        "Table 3.5's inertia is lost and the text gives no near-diagonal one; for a diagonal [I] the laws still differ "
        "per axis (momentum: omega_i decays at P_eta; rate: at P_x / I_i), so the outcome hangs on the spread of the "
        "principal moments, not only on the coupling"
    )
    return [
        Check(
            "the near-diagonal search's batched Euler RK4 and matching give the MuJoCo sweep's T factor (to 1e-6)",
            bool(abs(fb / f0 - 1) < 1e-6),
            f"batched x{fb:.9g}, MuJoCo x{f0:.9g} (coupling x{near['coupling']:g})",
        ),
        _searched_claim(
            "near-diagonal [I]: the eta (momentum) and x-dot (rate) laws perform almost identically",
            chosen,
            met,
            detail,
            ref="3.6.3.2, end",
            why=why,
        ),
    ]


def _none(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _rigid_verifications(m: dict[str, Any], s: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """The checks of our code in the rigid-body study: (3.98), MuJoCo against scipy and against the search's
    batched integration, the endgame rate, the batched matching against the MuJoCo one."""
    endgame, measured = m["rate_endgame_T_rate_predicted_2Px_over_lam_max"], m["rate_endgame_T_rate_measured"]
    g_mj, g_batch = m["match_P_x_for_eqv_peak"]["gain"], float(s["P_x_matched"][0])
    Pe = float(params["P_eta"])
    return [
        _exact_check(m["eqv_exponential"], params["dt"], RIGID_EXP_TOL),
        Check(
            "rate law's endgame T decay rate is 2 P_x / lam_max(I) (linearised Euler equations, within 1%)",
            bool(abs(measured / endgame - 1) < 0.01),
            f"measured {measured:.5f} 1/s vs {endgame:.5f}; momentum feedback: 2 P_eta = {2 * Pe}. "
            f"The residual ratio at t_f is about exp(t_f (2 P_eta - 2 P_x / lam_max)) times the transient",
        ),
        Check(
            "MuJoCo's rate-feedback run matches Euler's equations (3.73) (scipy) to RK4 accuracy",
            m["rate_mujoco_vs_euler_scipy_max_rel"] < 1e-4,
            f"max relative omega difference {m['rate_mujoco_vs_euler_scipy_max_rel']:.2e} (RK4 dt = {params['dt']} s; "
            "limit 1e-4)",
        ),
        Check(
            "the search's batched Euler RK4 (eqv.inertia) is MuJoCo's run for the chosen inertia (omega to 1e-12 rad/s)",
            max(m["search_vs_mujoco_omega_max_abs"].values()) < 1e-12,
            ", ".join(f"{k}: {v:.1e}" for k, v in m["search_vs_mujoco_omega_max_abs"].items()),
        ),
        Check(
            "the search's batched matching (eqv.tuning.match_gains) gives MuJoCo's matched P_x (to 1e-8 relative)",
            abs(g_batch / g_mj - 1) < 1e-8,
            f"match_gains {g_batch:.12f}, match_gain on MuJoCo {g_mj:.12f}",
        ),
    ]


def _rigid_rows(m: dict[str, Any], s: dict[str, Any], sweep: list[dict[str, Any]], params: dict[str, Any]) -> list[Row]:
    Pe, I = float(params["P_eta"]), np.asarray(params["inertia"], float)
    fi = s["found_index"]
    ev_found = s["eigenvalues"][fi]
    return [
        Row("momentum fitted T decay rate (1/s)", m["eqv_exponential"]["fitted_rate"], 2 * Pe, "(3.108)"),
        Row("momentum max |ln T - (ln T0 - 2Pt)|", m["eqv_exponential"]["max_ln_deviation"], 0.0, "RK4 dt = 0.1"),
        Row("residual T ratio rate/momentum", m["residual_T_ratio_rate_over_eqv"], "> 100", "chosen inertia"),
        Row(
            "residual T ratio, P_x matched",
            m["residual_T_ratio_matched_rate_over_eqv"],
            "> 100",
            f"P_x = {m['match_P_x_for_eqv_peak']['gain']:.4f}",
        ),
        Row("rate-law T linear (log) after (s)", m["rate_T_linear_onset_s"], 2.0, "chosen inertia"),
        Row("|omega| momentum < rate after (s)", m["t_eqv_omega_below_rate"], 6.0, "chosen inertia"),
        Row(
            "max |u| momentum / rate (N m)",
            f"{m['max_effort_eqv']:.4f} / {m['max_effort_rate']:.4f}",
            "equal",
            "",
        ),
        Row("rate-law endgame T rate (1/s)", m["rate_endgame_T_rate_measured"], None, "2 P_x / lam_max"),
        *[
            Row(
                f"residual T ratio, coupling x{d['coupling']:g}",
                d["residual_T_ratio_rate_over_eqv"],
                "> 100 (x1)",
                f"P_x matched {d['P_x_matched']:.3f}, eig {np.round(d['inertia_eigenvalues'], 2).tolist()}",
            )
            for d in sweep
        ],
        *[
            Row(
                f"largest T factor between the laws, coupling x{d['coupling']:g}",
                d["max_T_factor_between_laws"],
                f"~1 (near-diagonal, x{NEAR_DIAGONAL_T_FACTOR:g})" if d is _nearest_diagonal(sweep)[0] else None,
                "along the MuJoCo runs, P_x matched",
            )
            for d in sweep
        ],
        Row("inertia (kg m^2)", I.tolist(), "lost", f"eigenvalues {np.round(m['inertia_eigenvalues'], 3).tolist()}"),
        Row("physical inertias searched", len(s["ratio"]) - 1, None, f"moments {params['search_moments']} kg m^2"),
        Row("... with T ratio > 100", int(np.sum(s["ratio"][1:] > 100)), None, f"ratio {_range(s['ratio'][1:])}"),
        Row("... with both stated features", len(fi), "exists", "T ratio > 100, |omega| crossing 4.2-7.8 s"),
        Row("their principal moments, smallest", _range(ev_found[:, 0]), None, "kg m^2"),
        Row("their principal moments, largest", _range(ev_found[:, 2]), None, "kg m^2"),
        Row("their |u_eqv(t0)| / |u_rate(t0)|", _range(s["effort_t0_ratio"][1:]), 1.0, "table gains"),
        Row("their rate-law T log-linear after (s)", _range(s["onset"][1:]), 2.0, ""),
        Row("their residual T ratio, P_x matched", _range(s["matched_ratio"][1:]), "> 100", ""),
    ]


def run_rigid_body(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.5 / Fig 3.11: momentum feedback (3.107) vs rate feedback (3.76) for the chosen inertia (MuJoCo),
    and the claims that hang on the lost inertia over a constrained physical search (:func:`_rigid_search`)."""
    metrics, reference, runs, sweep = _rigid_measure(params, ctx)
    s = _rigid_search(params, np.asarray(params["inertia"], float))
    metrics["search_vs_mujoco_omega_max_abs"] = {
        "momentum": float(np.abs(s["omega_eqv"] - runs["eqv"]["omega"]).max()),
        "rate": float(np.abs(s["omega_rate"] - runs["rate"]["omega"]).max()),
    }
    fi = s["found_index"]
    metrics["search"] = {
        "samples": len(s["ratio"]) - 1,
        "moments_kg_m2": list(params["search_moments"]),
        "with_T_ratio_over_100": int(np.sum(s["ratio"][1:] > 100)),
        "with_omega_crossing_about_6_s": int(np.sum(np.abs(s["cross"][1:] / 6.0 - 1) <= 0.3)),
        "found": [
            {
                "inertia": s["inertia"][k].tolist(),
                "principal_moments": s["eigenvalues"][k].tolist(),
                "residual_T_ratio": float(s["ratio"][k]),
                "omega_crossing_s": float(s["cross"][k]),
                "effort_t0_ratio_eqv_over_rate": float(s["effort_t0_ratio"][j + 1]),
                "rate_T_linear_onset_s": float(s["onset"][j + 1]),
                "P_x_matched": float(s["P_x_matched"][j + 1]),
                "residual_T_ratio_matched": float(s["matched_ratio"][j + 1]),
            }
            for j, k in enumerate(fi)
        ],
    }
    nd = _near_diagonal_search(params, np.asarray(_nearest_diagonal(sweep)[0]["inertia"], float))
    metrics["near_diagonal"] = {
        "samples": len(nd["factor"]) - 1,
        "max_T_factor_range": [float(np.nanmin(nd["factor"][1:])), float(np.nanmax(nd["factor"][1:]))],
        "with_T_within_factor": int(np.sum(nd["factor"][1:] <= NEAR_DIAGONAL_T_FACTOR)),
        "matched": int(np.isfinite(nd["factor"][1:]).sum()),
        "batched_T_factor_nearest_sweep_inertia": float(nd["factor"][0]),
    }
    checks = (
        _rigid_verifications(metrics, s, params)
        + _rigid_claims(metrics, s, params)
        + _near_diagonal_checks(sweep, nd, params)
    )
    traj = _trajectory({"eqv": runs["eqv"], "rate": runs["rate"]})
    traj.update({"rate_matched_T": runs["rate_matched"]["T"], "rate_matched_effort": runs["rate_matched"]["effort"]})
    return StudyResult(_f(metrics), reference, checks, traj, _rigid_rows(metrics, s, sweep, params))


# ----------------------------------------------------------------------------- registration
_CHAIN = {
    "l": [1.0, 1.0, 1.0],
    "m": [1.0, 1.0, 1.0],
    "theta0_deg": [-90.0, 30.0, 0.0],
    "dt": 0.005,
    "t_final": 15.0,
    "P_xdot": 1.0,
    "late_from": 10.0,
}


# ----------------------------------------------------------------------------- figures
# The dissertation's figures this module's studies redraw: panels name the recorded signals
# (a run's signals are ``<run>_<name>`` in the study's trajectory; see viz.figures.Panel).
FIGURES_EQV_THREE_LINK_LARGE: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.9",
        "Large Initial Rotation Stabilization",
        (
            Panel("control magnitude |Q|", run_signals("effort", "eqv", "xdot"), "log10 |Q| (N m)", "log10"),
            Panel("kinetic energy T", run_signals("T", "eqv", "xdot"), "log10 T (J)", "log10"),
        ),
    ),
)
FIGURES_EQV_THREE_LINK_ISOLATED: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.10",
        "Isolated Initial Rotation Stabilization",
        (
            Panel("joint rates xdot", ("thetadot", "eqv_xdot", "xdot_xdot"), "xdot (deg/s)", "deg"),
            Panel("control magnitude |Q|", run_signals("effort", "eqv", "xdot"), "log10 |Q| (N m)", "log10"),
            Panel("control components Q_i", run_signals("Q", "eqv", "xdot"), "Q_i (N m)"),
        ),
    ),
)
FIGURES_EQV_RIGID_BODY: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.11",
        "Rigid Body Stabilization",
        (
            Panel("control magnitude |u|", run_signals("effort", "eqv", "rate"), "log10 |u| (N m)", "log10"),
            Panel("kinetic energy T", run_signals("T", "eqv", "rate"), "log10 T (J)", "log10"),
            Panel(
                "body rate magnitude |omega|",
                run_signals("omega_norm", "eqv", "rate"),
                "log10 |omega| (rad/s)",
                "log10",
            ),
        ),
    ),
)


register(
    Study(
        name="eqv-three-link-large",
        cost=12.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 2.0, "late_from": 1.0},
        ref="3.6.3.1, Table 3.3, Fig 3.9",
        summary="three-link, large initial rates: EQV feedback (3.87) vs theta-dot feedback (3.89)",
        params={
            **_CHAIN,
            "thetadot0_deg": [93.0, -110.0, -73.0],
            "thetadot0_alt_deg": [93.0, 110.0, 73.0],
            "P_eta": 0.7,
        },
        run=run_large,
        figures=FIGURES_EQV_THREE_LINK_LARGE,
        requires=later_window("late_from"),
    )
)

register(
    Study(
        name="eqv-three-link-isolated",
        cost=4.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 2.0, "late_from": 1.0},
        ref="3.6.3.1, Table 3.4, Fig 3.10",
        summary="three-link, only link 3 moving: EQV feedback decouples the links",
        params={**_CHAIN, "thetadot0_deg": [0.0, 0.0, 10.0], "P_eta": 0.72},
        run=run_isolated,
        figures=FIGURES_EQV_THREE_LINK_ISOLATED,
        requires=later_window("late_from"),
    )
)

register(
    Study(
        name="eqv-rigid-body",
        cost=10.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 5.0, "late_from": 3.0, "search_samples": 200, "near_diagonal_samples": 50},
        ref="3.6.3.2, Table 3.5, Fig 3.11",
        summary="tumbling rigid body, full inertia: momentum feedback (3.107) vs rate feedback (3.76)",
        params={
            "inertia": RIGID_BODY_INERTIA,
            **TABLE_3_5,
            "coupling_sweep": [0.0, 0.5, 1.0],
            "search_samples": 2000,
            "near_diagonal_samples": 200,
            "search_moments": [0.5, 20.0],
            "search_seed": 0,
        },
        run=run_rigid_body,
        figures=FIGURES_EQV_RIGID_BODY,
        requires=later_window("late_from"),
    )
)


# ----------------------------------------------------------------------------- Table 3.5 on Euler's equations
#: The digits that survive of Table 3.5's inertia in the OCR'd text, in their printed order.
TABLE_3_5_DIGITS = (5.0, 7.0, 4.0, 3.0, 4.0, 5.0)


def table35_readings() -> list[dict[str, Any]]:
    """Every reading of the surviving digits as the six independent entries of a symmetric [I].

    The entries are taken in the order (I11, I22, I33, I12, I13, I23); every distinct assignment of the
    six digits to them (permutations, duplicates removed: 6! / (2! 2!) = 180). Signs are not read
    (the OCR keeps no minus sign). Returns rows ``{"inertia": 3x3 list}`` for ``eqv sweep --from``.
    """
    import itertools

    seen: set[tuple[float, ...]] = set()
    rows = []
    for perm in itertools.permutations(TABLE_3_5_DIGITS):
        if perm in seen:
            continue
        seen.add(perm)
        a, b, c, d, e, f = perm
        rows.append({"inertia": [[a, d, e], [d, b, f], [e, f, c]]})
    return rows


def inertia_kind(I: np.ndarray) -> tuple[bool, bool]:
    """(positive definite, physical): a rigid body's principal moments also meet the triangle inequality."""
    lam = np.linalg.eigvalsh(I)
    pd = bool(lam[0] > 0)
    return pd, bool(pd and lam[0] + lam[1] >= lam[2] * (1 - 1e-12))


def run_rigid_body_euler(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.5's claims on Euler's equations (3.73), RK4 at the dissertation's 0.1 s, for one inertia."""
    I = np.asarray(params["inertia"], float)
    Pe, Px, tf, dt = float(params["P_eta"]), float(params["P_x"]), float(params["t_final"]), float(params["dt"])
    w0 = np.radians(np.asarray(params["omega0_deg"], float))
    symmetric = bool(np.allclose(I, I.T))
    pd, physical = inertia_kind(0.5 * (I + I.T)) if symmetric else (False, False)
    metrics: dict[str, Any] = {
        "positive_definite": pd,
        "physical": physical,
        "symmetric": symmetric,
        "eigenvalues": np.linalg.eigvalsh(0.5 * (I + I.T)).tolist(),
    }
    traj: dict[str, np.ndarray] = {"t": np.array([0.0, tf])}
    why_pd = "the reading is not positive definite: no kinetic energy, no claim to evaluate"
    if not pd:
        checks = [claim(name, None, why_pd, ref=ref, expected="not evaluable", why=why_pd) for name, ref in _T35_CLAIMS]
        return StudyResult(metrics, _T35_REFERENCE, checks, traj, [Row("positive definite", False, "yes")])

    def integrate(kind: str, step: float) -> Trajectory:
        law = (lambda w: momentum_feedback(I, w, gain=Pe)) if kind == "eqv" else (lambda w: rate_feedback(w, gain=Px))
        model = EulerEquations(I, law)

        def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, y: Any) -> dict[str, Any]:
            return {"T": model.kinetic(y), "omega_norm": float(np.linalg.norm(y)), "effort": float(np.linalg.norm(tau))}

        return simulate(
            model,
            q0=np.zeros(0),
            y0=w0,
            dt=step,
            t_final=tf,
            label=kind,
            sinks=ctx.sinks_for(kind) if step == dt else (),
            signals=signals,
        )

    runs = {}
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            runs = {kind: integrate(kind, dt) for kind in ("eqv", "rate")}
    except PartialRunError as exc:  # RK4 at the dissertation's step diverges for a stiff reading
        stiff = Px * dt / float(np.linalg.eigvalsh(I)[0])
        why = (
            f"RK4 at dt = {dt:g} s diverges for this reading (P_x dt / lambda_min = {stiff:.3g}; RK4 is stable "
            f"below ~2.8): {exc}"
        )
        metrics["diverges_at_dt"] = True
        checks = [
            claim(name, None, why, ref=ref, expected="not evaluable", why="the reading is stiff at dt")
            for name, ref in _T35_CLAIMS
        ]
        return StudyResult(_f(metrics), _T35_REFERENCE, checks, traj, [Row("RK4 stable at dt", False, "yes")])
    metrics["diverges_at_dt"] = False
    half, quarter = integrate("eqv", dt / 2), integrate("eqv", dt / 4)
    t = runs["eqv"].t
    Te, Tr = runs["eqv"]["T"], runs["rate"]["T"]
    exp_err = exponential_error(t, Te, 2 * Pe)  # (3.98): T = T0 exp(-2 P t) exactly, up to RK4 error
    exp_err_half = exponential_error(half.t, half["T"], 2 * Pe)
    exp_err_quarter = exponential_error(quarter.t, quarter["T"], 2 * Pe)
    order_ratio = exp_err_half / max(exp_err_quarter, 1e-300)  # dt/2 -> dt/4: nearer the asymptotic regime
    ratio = float(Tr[-1] / Te[-1])
    effort_ratio = float(runs["eqv"]["effort"].max() / runs["rate"]["effort"].max())
    sr = _decay_summary(t, Tr, min(float(params["late_from"]), 0.7 * tf))
    onset = onset_of_linear_decay(t, Tr, sr["decades_per_s_final"] * LN10)
    w_cross = first_crossing(t, runs["eqv"]["omega_norm"], runs["rate"]["omega_norm"])
    metrics.update(
        residual_T_ratio_rate_over_eqv=ratio,
        max_effort_ratio_eqv_over_rate=effort_ratio,
        max_effort_eqv=float(runs["eqv"]["effort"].max()),
        max_effort_rate=float(runs["rate"]["effort"].max()),
        rate_T_log_linear_after_s=onset,
        omega_eqv_below_rate_after_s=w_cross,
        eqv_max_ln_deviation=exp_err,
        eqv_max_ln_deviation_half_dt=exp_err_half,
        eqv_max_ln_deviation_quarter_dt=exp_err_quarter,
    )
    expected = T35_EXPECTED if np.allclose(I, np.asarray(T35_DEFAULT_INERTIA)) else {}
    holds = {
        "equal maximum effort with the table's gains (within 5 %)": abs(effort_ratio - 1) <= 0.05,
        "residual T of rate feedback > 100x momentum feedback's at 15 s": ratio > 100,
        "|omega| under the momentum law smaller only after about 6 s": None
        if w_cross is None
        else abs(w_cross / 6 - 1) <= 0.3,
        "the rate law's T exponential only after about 2 s": None if onset is None else abs(onset / 2 - 1) <= 0.3,
    }
    detail = {
        "equal maximum effort with the table's gains (within 5 %)": f"max |u| momentum / rate = {effort_ratio:.4f}",
        "residual T of rate feedback > 100x momentum feedback's at 15 s": f"T_rate / T_momentum at {tf:g} s = {ratio:.4g}",
        "|omega| under the momentum law smaller only after about 6 s": f"from t = {fmt(w_cross)} s ('about': within 30 %)",
        "the rate law's T exponential only after about 2 s": f"log-linear from t = {fmt(onset)} s ('about': within 30 %)",
    }
    # the deviation from (3.98) is integration error: it falls with dt (RK4: ~16x per halving once asymptotic;
    # stiff readings, lambda_min ~ 0.1, are not there yet at 0.1 s: their claims at dt carry that error)
    converged = exp_err_quarter < 1e-12 or exp_err_quarter < exp_err_half < exp_err
    checks = [
        Check(
            "momentum feedback: T = T0 exp(-2 P^eta t) (3.98) up to integration error (falls with dt)",
            converged,
            f"max |ln T - ln T0 + 2 P t| = {exp_err:.2e} at dt = {dt:g} s, {exp_err_half:.2e} at dt/2, "
            f"{exp_err_quarter:.2e} at dt/4 (x{order_ratio:.1f} from dt/2 to dt/4; RK4: ~16)",
        )
    ]
    for name, ref in _T35_CLAIMS:
        exp_status, why = expected.get(name, ("reproduced", ""))
        checks.append(
            claim(
                name,
                holds[name],
                detail[name],
                ref=ref,
                expected=exp_status,
                why=why,
                evidence="sweeps/table35-readings.json, docs/table-3.5-readings.md",
            )
        )
    for kind, tr in runs.items():
        for k in ("T", "omega_norm", "effort"):
            traj[f"{kind}_{k}"] = tr[k]
    traj["t"] = t
    rows = [
        Row("inertia eigenvalues", np.round(metrics["eigenvalues"], 4).tolist(), "lost (digits 5 7 4 3 4 5)"),
        Row("physical (triangle inequality)", physical, "yes"),
        Row("residual T ratio rate/momentum", ratio, "> 100"),
        Row("max |u| ratio", effort_ratio, 1.0),
        Row("|omega| momentum < rate after (s)", w_cross, 6.0),
        Row("rate-law T log-linear after (s)", onset, 2.0),
    ]
    return StudyResult(_f(metrics), _T35_REFERENCE, checks, traj, rows)


#: The default reading of Table 3.5 and the statuses its claims are expected to have (with why).
#: Chosen from the sweep ``sweeps/table35-readings.json`` (docs/table-3.5-readings.md): of the 180 readings
#: 27 are positive definite, none is physical, and this one reproduces the most claims (3 of 4, the only one
#: with equal efforts at t0). The earlier choice, the physical [[7,3,1],[3,4,-2],[1,-2,7]] that the MuJoCo
#: study ``eqv-rigid-body`` keeps, is the named alternative ``--set inertia=[[7,3,1],[3,4,-2],[1,-2,7]]``.
T35_DEFAULT_INERTIA = [[5.0, 3.0, 5.0], [3.0, 4.0, 4.0], [5.0, 4.0, 7.0]]
T35_ALTERNATIVES = {"table-3.5-best-reading": T35_DEFAULT_INERTIA, "physical-choice": RIGID_BODY_INERTIA}
T35_EXPECTED: dict[str, tuple[str, str]] = {
    "the rate law's T exponential only after about 2 s": (
        "not reproduced",
        "with the best reading of the lost inertia the rate law's T is log-linear from 0.9 s; no positive-definite "
        "reading meets all four claims (docs/table-3.5-readings.md)",
    ),
}

_T35_CLAIMS = (
    ("equal maximum effort with the table's gains (within 5 %)", "3.6.3.2, Table 3.5"),
    ("residual T of rate feedback > 100x momentum feedback's at 15 s", "3.6.3.2, Fig 3.11"),
    ("|omega| under the momentum law smaller only after about 6 s", "3.6.3.2, Fig 3.11"),
    ("the rate law's T exponential only after about 2 s", "3.6.3.2, Fig 3.11"),
)
_T35_REFERENCE = {
    "inertia": "lost in the OCR (digits 5 7 4 3 4 5)",
    "P_eta": 0.33,
    "P_x": 2.0,
    "dt": 0.1,
    "residual_T_ratio": "> 100",
    "omega_crossing_s": "about 6",
    "rate_T_exponential_after_s": "about 2",
}

#: Fig 3.11's panels, here drawn from Euler's equations (3.73) integrated with RK4 at 0.1 s.
FIGURES_EQV_RIGID_BODY_EULER: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.11",
        "Rigid Body Stabilization (Euler's equations (3.73), RK4 at 0.1 s)",
        FIGURES_EQV_RIGID_BODY[0].panels,
    ),
)


register(
    Study(
        name="eqv-rigid-body-euler",
        quick={"t_final": 5.0, "late_from": 3.0},
        ref="3.6.3.2, Table 3.5, Fig 3.11 (Euler's equations)",
        summary="Table 3.5's claims for one reading of the lost inertia, on Euler's equations (3.73) with RK4 at 0.1 s",
        params={"inertia": T35_DEFAULT_INERTIA, **TABLE_3_5},
        run=run_rigid_body_euler,
        figures=FIGURES_EQV_RIGID_BODY_EULER,
        requires=later_window("late_from"),
        param_kinds={"inertia": "matrix3"},  # every reading, definite or not: the study classifies them
    )
)


# ----------------------------------------------------------------------------- the comparison, for sweeps
def _compare_result(eqv: Trajectory, xd: Trajectory, params: dict[str, Any]) -> StudyResult:
    """Metrics, checks and rows of one comparison run from its two trajectories."""
    Pe, late = float(params["P_eta"]), float(params["late_from"])
    me, mx = _chain_law_metrics(eqv, late), _chain_law_metrics(xd, late)
    exp_err = exponential_error(eqv.t, eqv["T"], 2 * Pe)
    ratio = me["decades_per_s_final"] / mx["decades_per_s_final"]
    metrics = {
        "eqv": me,
        "xdot": mx,
        "final_rate_ratio_eqv_over_xdot": ratio,
        "eqv_max_ln_deviation": exp_err,
        "eqv_faster": bool(ratio > 1),
    }
    checks = [
        Check(
            "EQV kinetic energy T0 exp(-2 P^eta t) (3.86) to 1e-6 at dt (RK4)",
            exp_err < EXP_TOL,
            f"max |ln T - ln T0 + 2 P t| = {exp_err:.2e}",
        ),
        claim(
            "EQV feedback decays T faster than theta-dot feedback at the end (table gains)",
            ratio > 1,
            f"final decades/s EQV {me['decades_per_s_final']:.3g}, theta-dot {mx['decades_per_s_final']:.3g}",
            ref="3.6.3.1, Fig 3.9",
        ),
    ]
    rows = [
        Row(
            "s per decade EQV / theta-dot",
            f"{me['s_per_decade_final']:.3g} / {mx['s_per_decade_final']:.3g}",
            "1.5 / 5",
        ),
        Row("max |Q| EQV / theta-dot (N m)", f"{me['max_effort']:.3g} / {mx['max_effort']:.3g}", "3.5 / 3.5"),
    ]
    return StudyResult(
        _f(metrics),
        {"eqv_s_per_decade": 1.5, "xdot_s_per_decade": 5.0},
        checks,
        _trajectory({"eqv": eqv, "xdot": xd}),
        rows,
    )


def run_compare_batch(runs: list[dict[str, Any]], ctx: Context) -> list[StudyResult | Exception]:
    """EQV feedback (3.87) against theta-dot feedback (3.89), table gains, no matching, for runs that
    differ only in their initial state (:attr:`Study.batch_over`): each law's runs in one batch.

    Returns one result per run, or the exception that ended that run (a run that fails does not end
    the others)."""
    systems = [three_link_system(p) for p in runs]
    states = [s.initial_state() for s in systems]
    q0 = np.array([q for q, _ in states])
    v0 = np.array([v for _, v in states])
    p0 = runs[0]
    eqv = run_chains(systems[0], "eqv", float(p0["P_eta"]), q0, v0, p0, ctx, "eqv")
    xd = run_chains(systems[0], "xdot", float(p0["P_xdot"]), q0, v0, p0, ctx, "xdot")
    outcomes = [
        next((failed_run(tr) for tr in pair if not tr.complete), pair) for pair in zip(eqv, xd)
    ]  # a run's two trajectories, or the error of the first that failed
    return results_per_run(runs, outcomes, lambda p, pair: _compare_result(pair[0], pair[1], p))


run_compare = single_run(run_compare_batch)


register(
    Study(
        name="eqv-three-link-compare",
        quick={"t_final": 2.0, "late_from": 1.0},
        ref="3.6.3.1, Table 3.3, Fig 3.9 (for sweeps)",
        summary="EQV (3.87) vs theta-dot (3.89) feedback from one initial state, table gains: the comparison to sweep",
        params={**_CHAIN, "thetadot0_deg": [93.0, -110.0, -73.0], "P_eta": 0.7},
        run=run_compare,
        run_batch=run_compare_batch,
        batch_over=("theta0_deg", "thetadot0_deg"),
        figures=FIGURES_EQV_THREE_LINK_LARGE,
        requires=later_window("late_from"),
    )
)
