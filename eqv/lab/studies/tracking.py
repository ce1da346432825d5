"""mrp-tracking: the MRP tracking law (2.70) following a moving reference (2.3.4.1) on MuJoCo.

The dissertation derives (2.70) for a reference trajectory sigma_r(t), omega_r(t) but simulates only
the stationary case (Table 2.1: "the reference trajectory is set to be the zero attitude at rest").
Here the ``rigid_body`` model follows a slewing reference (:class:`eqv.trajectories.SlewingReference`,
each MRP of sigma_{R/N} a sinusoid: a choice of ours, its parameters ``ref_*`` sweepable) with
Table 2.1's inertia and gains. The initial state is given as the tracking error (sigma_{B/R}(0),
delta omega(0)), by default Table 2.1's sigma0 and omega0, so the error tumbles through 180 deg
relative to the moving reference and switches to the shadow set once (located by the loop,
:class:`eqv.laws.TrackingLoop`); the body's own state follows from the reference at t = 0.

Verifications: the generator (omega_r against the finite difference of the reference DCM, omega_r-dot
against the finite difference of omega_r), the Lyapunov identity (2.68) integrated along the run, and
MuJoCo's tracking error against the error dynamics (2.61) + (2.75) integrated independently (scipy,
no reference in them). Claims: V never increases (2.68); the closed loop is rigorously linear in
delta omega and sigma (2.75); the linear design's decay times (2.82) hold for the tracking error.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.mrp import linear_design, mrp_lyapunov
from eqv import attitude as att
from eqv.lab.mrp_feedback import Loop, Table21Params, inertia_matrix, pct, unmeasured, with_independent
from eqv.lab.studies.registry import (
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim,
    param,
    register,
    require,
    results_per_run,
    simulate_runs,
    single_run,
)
from eqv.laws import TrackingLoop
from eqv.metrics import identity_holds, measure_decay, rate_identity_errors, shadow_switch_count
from eqv.reference import rigid_body_mrp
from eqv.sim import Trajectory
from eqv.system import System
from eqv.trajectories import SlewingReference
from viz.figures import FigureSpec, Panel, of_runs

#: Generator tolerances: central differences with step h = 1e-4 s have truncation error ~h^2 |x'''| / 6
#: (< 1e-10 for these slow references) and round-off ~1e-16 / h = 1e-12.
GENERATOR_STEP = 1e-4
GENERATOR_TOL = 1e-8
#: The identity (2.68) on the recorded samples (between shadow switches) carries Simpson's quadrature error:
#: about 2e-7 of V(0) at the default 0.2 s sampling.
IDENTITY_TOL = 1e-5


@dataclass(frozen=True)
class Params(Table21Params):
    """mrp-tracking's parameters: Table 2.1's body and gains, its initial state read as the tracking error, the
    reference (ours) and the RK4 step and run (ours)."""

    sigma0: list = param(
        [0.6, -0.4, 0.2],
        "initial tracking error sigma_B/R(0) (2.60) (Table 2.1's sigma(0))",
        dissertation=[0.6, -0.4, 0.2],
    )
    omega0: list = param(
        [0.7, 0.2, -0.15],
        "rad/s: Table 2.1's omega(0), unused here: the body starts at delta omega(0) + omega_r(0) (2.60)",
        dissertation=[0.7, 0.2, -0.15],
    )
    delta_omega0: list = param(
        [0.7, 0.2, -0.15],
        "rad/s: initial rate error delta omega(0) = omega(0) - omega_r(0) (2.60), body components (Table 2.1's omega(0))",
        dissertation=[0.7, 0.2, -0.15],
    )
    ref_amplitude: list = param(
        [0.3, 0.2, 0.25],
        "amplitudes of the reference MRPs sigma_R/N,i(t) = offset_i + amplitude_i sin(frequency_i t + phase_i) (ours)",
    )
    ref_frequency: list = param([0.05, 0.08, 0.03], "rad/s: angular frequencies of the reference MRPs")
    ref_phase: list = param([0.0, 1.0, 2.0], "rad: phases of the reference MRPs")
    ref_offset: list = param([0.0, 0.0, 0.0], "offsets of the reference MRPs")
    dt: float = param(0.2, "s: fixed RK4 step")
    t_final: float = param(300.0, "s: simulated time")
    record_every: int = param(1, "steps between recorded states")
    independent_tolerance: float = param(
        1e-6, "rad, rad/s: agreement asked of MuJoCo's tracking errors against the independent (2.61) + (2.75)"
    )


def reference_of(params: dict[str, Any]) -> SlewingReference:
    """The study's reference trajectory from its ``ref_*`` parameters."""
    return SlewingReference(
        amplitude=params["ref_amplitude"],
        frequency=params["ref_frequency"],
        phase=params["ref_phase"],
        offset=params["ref_offset"],
    )


def generator_errors(ref: SlewingReference, t: np.ndarray, h: float = GENERATOR_STEP) -> dict[str, float]:
    """Largest differences of the generator's omega_r and omega_r-dot from finite differences.

    omega_r (R components) against [omega~] = -C-dot C^T with C = [RN](t) of (2.35) differenced
    centrally (independent of (2.48)); omega_r-dot against the central difference of omega_r.
    """
    C, Cp, Cm = ref.dcm(t), ref.dcm(t + h), ref.dcm(t - h)
    W = -np.einsum("...ij,...kj->...ik", (Cp - Cm) / (2 * h), C)  # [omega~] = -C-dot C^T
    w_fd = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)
    _, w, wd = ref.omega(t)
    wd_fd = (ref.omega(t + h)[1] - ref.omega(t - h)[1]) / (2 * h)
    return {
        "omega_r_max_difference": float(np.max(np.abs(w - w_fd))),
        "omega_r_dot_max_difference": float(np.max(np.abs(wd - wd_fd))),
        "omega_r_max": float(np.max(np.abs(w))),
    }


def _initial_body_state(params: dict[str, Any], ref: SlewingReference) -> tuple[np.ndarray, np.ndarray]:
    """The body's sigma_{B/N}(0) and omega(0) from the tracking error (sigma_{B/R}(0), delta omega(0))."""
    s_BR = np.asarray(params["sigma0"], float)
    q_BN = att.quat_multiply(att.quat_from_mrp(s_BR), ref.quat(0.0))  # [BN] = [BR][RN]
    _, w_R, _ = ref.omega(0.0)
    omega0 = np.asarray(params["delta_omega0"], float) + att.dcm_from_mrp(s_BR) @ w_R  # (2.60)
    return att.mrp_from_quat(q_BN), omega0


def _run_loops(runs: list[dict[str, Any]], ctx: Context) -> list[Loop | Exception]:
    """The tracking loops of runs differing only in their initial errors, in one batch, each with the
    independent integration of its error dynamics (2.61) + (2.75)."""
    p0 = runs[0]
    I = inertia_matrix(p0)
    ref = reference_of(p0)
    K, P = float(p0["K"]), np.asarray(p0["P"], float)
    states = [_initial_body_state(p, ref) for p in runs]
    systems = [
        System("rigid_body", inertia=p["inertia"], sigma0=s.tolist(), omega0=w.tolist(), timestep=p["dt"])
        for p, (s, w) in zip(runs, states)
    ]
    law = TrackingLoop(systems[0], ref, K=K, P=P, inertia=I)
    Pm = law.P

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, data: Any) -> dict[str, Any]:
        sigma, w_r, _, dw = law.errors(np.full(len(q), t), q, v)
        return {
            "sigma": sigma,
            "delta_omega": dw,
            "omega": v[:, 3:6],
            "omega_r": w_r,
            "u": tau[:, 3:6],
            "sigma_r": ref.sigma(np.full(len(q), t)),
            "V": mrp_lyapunov(sigma, dw, K=K, inertia=I),  # (2.62)
            "Vdot_closed_form": -np.einsum("ki,ij,kj->k", dw, Pm, dw),  # (2.68)
        }

    q0 = np.array([s.initial_state()[0] for s in systems])
    v0 = np.array([s.initial_state()[1] for s in systems])
    runs_out = simulate_runs(
        systems[0],
        law,
        q0,
        v0,
        p0,
        ctx,
        signals=signals,
        keys=("sigma", "delta_omega", "omega", "omega_r", "u", "sigma_r", "V", "Vdot_closed_form"),
    )

    def error_law(s: np.ndarray, w: np.ndarray) -> np.ndarray:
        return -K * s - Pm @ w  # (2.75): [I] delta omega-dot = -[P] delta omega - K sigma

    def independent(p: dict[str, Any], t: np.ndarray) -> dict[str, np.ndarray]:
        s0, w0 = np.asarray(p["sigma0"], float), np.asarray(p["delta_omega0"], float)
        return rigid_body_mrp(I, error_law, s0, w0, t, gyroscopic=False)

    return with_independent(runs, runs_out, independent)


def _lyapunov_identity(t: np.ndarray, sigma: np.ndarray, V: np.ndarray, Vdot: np.ndarray) -> tuple[float, float]:
    """:func:`eqv.metrics.rate_identity_errors` of V and its closed-form rate (2.68) on each stretch between
    shadow switches (V-dot kinks where sigma jumps, which a quadrature across the switch does not resolve),
    relative to V(0): the largest on every sample and on every other sample."""
    cuts = np.flatnonzero(np.linalg.norm(np.diff(sigma, axis=0), axis=1) > 1.0) + 1
    fine, coarse = 0.0, 0.0
    for seg in np.split(np.arange(len(t)), cuts):
        if len(seg) < 5:
            continue
        f, c = rate_identity_errors(t[seg], V[seg], Vdot[seg])  # (2.68)
        scale = float(V[seg[0]] / V[0])
        fine, coarse = max(fine, f * scale), max(coarse, c * scale)
    return fine, coarse


def _linearity_residual(
    t: np.ndarray, sigma: np.ndarray, dw: np.ndarray, I: np.ndarray, K: float, P: np.ndarray
) -> float:
    """max |[I] d/dt(delta omega) + [P] delta omega + K sigma| / max |[I] d/dt(delta omega)| (2.75), the
    derivative a central difference of the recorded delta omega (interior samples; not next to a shadow
    switch, where sigma jumps to -sigma and so does d/dt(delta omega))."""
    ddw = (dw[2:] - dw[:-2]) / (t[2:, None] - t[:-2, None])
    keep = np.abs(sigma[2:] - sigma[:-2]).max(axis=1) < 0.5
    lhs = ddw @ I.T
    res = lhs + dw[1:-1] @ P.T + K * sigma[1:-1]
    return float(np.max(np.abs(res[keep])) / np.max(np.abs(lhs[keep])))


def tracking_result(params: dict[str, Any], loop: Loop) -> StudyResult:
    """mrp-tracking: the checks and rows of one tracking run."""
    arrays, ind = loop
    t, sigma, dw, V = arrays["t"], arrays["sigma"], arrays["delta_omega"], arrays["V"]
    I, K = inertia_matrix(params), float(params["K"])
    P = np.diag(np.asarray(params["P"], float)) if np.ndim(params["P"]) == 1 else np.asarray(params["P"], float)
    ref = reference_of(params)
    gen = generator_errors(ref, t)
    lyap = _lyapunov_identity(t, sigma, V, arrays["Vdot_closed_form"])
    dV = np.diff(V)
    V_rise = float(max(np.max(dV), 0.0) / V[0])
    lin_res = _linearity_residual(t, sigma, dw, I, K, P)
    err_sigma = float(np.max(np.abs(sigma - ind["sigma"])))
    err_dw = float(np.max(np.abs(dw - ind["omega"])))
    lin = linear_design(np.diag(I), K=K, P=np.diag(P))
    big = np.where(np.linalg.norm(sigma, axis=1) > 0.2)[0]
    start = float(t[big[-1]]) if len(big) else 0.0
    meas = measure_decay(t, sigma, dw, start=start)
    dev_T = [pct(a, b) for a, b in zip(meas["T"], lin.T)]
    n_sw = shadow_switch_count(sigma)
    tol = float(params["independent_tolerance"])
    metrics = {
        **gen,
        "lyapunov_identity_max_relative_error": lyap[0],
        "lyapunov_identity_every_other_sample": lyap[1],
        "lyapunov_identity_holds": identity_holds(lyap, IDENTITY_TOL),
        "V_largest_rise_relative": V_rise,
        "V_final_over_V0": float(V[-1] / V[0]),
        "linearity_residual_relative": lin_res,
        "max_sigma_difference_independent": err_sigma,
        "max_delta_omega_difference_independent": err_dw,
        "T_measured": meas["T"],
        "T_predicted": lin.T.tolist(),
        "T_percent_difference": dev_T,
        "fit_window_start_s": start,
        "shadow_switches": n_sw,
        "independent_switch_times_s": ind["switch_times"].tolist(),
        "max_tracking_error_deg": float(np.degrees(4 * np.arctan(np.linalg.norm(sigma, axis=1).max()))),
        "max_abs_u": float(np.abs(arrays["u"]).max()),
    }
    ref_d = {
        "Vdot": "-delta omega^T [P] delta omega (2.68): negative semi-definite",
        "closed_loop": "[I] delta omega-dot = -[P] delta omega - K sigma (2.75)",
        "T_predicted": "T_i = 2 I_i / P_i (2.82); Table 2.2 finds the regulator within 1-2 %",
    }
    checks = _tracking_checks(params, metrics, tol)
    rows = [
        Row("max |omega_r - FD of [RN]| (rad/s)", gen["omega_r_max_difference"], None, f"tolerance {GENERATOR_TOL:g}"),
        Row(
            "max |omega_r-dot - FD of omega_r|", gen["omega_r_dot_max_difference"], None, f"tolerance {GENERATOR_TOL:g}"
        ),
        Row("Lyapunov identity (2.68), relative", lyap, None),
        Row("largest rise of V, relative to V(0)", V_rise, "none (V-dot <= 0)"),
        Row("(2.75) residual, relative", lin_res, "0 (rigorously linear)"),
        Row("max |sigma - error dynamics|", err_sigma, None, f"tolerance {tol:g}"),
    ]
    for i in range(3):
        rows.append(Row(f"T_{i + 1} of the tracking error (s)", meas["T"][i], f"{lin.T[i]:.2f} (2.82)"))
    runs = {
        "mujoco": Trajectory.of("mujoco", **arrays),
        "ind": Trajectory.of("ind", arrays["t"], sigma=ind["sigma"], delta_omega=ind["omega"]),
    }
    return StudyResult(metrics, ref_d, checks, runs, rows, main="mujoco")


def _tracking_checks(params: dict[str, Any], m: dict[str, Any], tol: float) -> list[Check]:
    dev_T = m["T_percent_difference"]
    measured = bool(np.all(np.isfinite(dev_T)))
    return [
        Check(
            f"generator: omega_r and omega_r-dot match finite differences of [RN] and omega_r to {GENERATOR_TOL:g}",
            m["omega_r_max_difference"] <= GENERATOR_TOL and m["omega_r_dot_max_difference"] <= GENERATOR_TOL,
            f"omega_r {m['omega_r_max_difference']:.2e}, omega_r-dot {m['omega_r_dot_max_difference']:.2e} "
            f"(|omega_r| up to {m['omega_r_max']:.3g} rad/s)",
        ),
        Check(
            f"V(t) - V(0) equals the integral of the closed-form V-dot (2.68): to {IDENTITY_TOL:g} of V(0), shrinking "
            "with the sampling (Simpson's rule: >= 4x from every other sample to every sample)",
            m["lyapunov_identity_holds"],
            f"largest difference {m['lyapunov_identity_max_relative_error']:.2e} of V(0) "
            f"({m['lyapunov_identity_every_other_sample']:.2e} on every other sample)",
        ),
        Check(
            f"MuJoCo's tracking error equals the error dynamics (2.61) + (2.75) integrated independently to {tol:g}",
            m["max_sigma_difference_independent"] <= tol and m["max_delta_omega_difference_independent"] <= tol,
            f"sigma {m['max_sigma_difference_independent']:.2e}, delta omega "
            f"{m['max_delta_omega_difference_independent']:.2e} rad/s; shadow switches {m['shadow_switches']}",
        ),
        claim(
            "V-dot <= 0 along the tracking motion: V never increases (2.68)",
            m["V_largest_rise_relative"] <= 1e-12,
            f"largest rise between samples {m['V_largest_rise_relative']:.2e} of V(0) (V of (2.62) from the recorded "
            f"states and the reference, differenced); V(t_f)/V(0) = {m['V_final_over_V0']:.3g}",
            ref="2.3.4.1, (2.62), (2.68)",
        ),
        claim(
            "the closed loop is rigorously linear in delta omega and sigma (2.75)",
            m["linearity_residual_relative"] <= 1e-3,
            f"max |[I] d(delta omega)/dt + [P] delta omega + K sigma| = {m['linearity_residual_relative']:.2e} of "
            "max |[I] d(delta omega)/dt|, the derivative a central difference of MuJoCo's recorded delta omega "
            "(needs < 1e-3: the difference's truncation error)",
            ref="2.3.4.1, (2.75)",
        ),
        claim(
            "decay times of the tracking error within 4 % of the linear design T_i = 2 I_i / P_i (2.82)",
            None if not measured else bool(np.all(np.abs(dev_T) <= 4.0)),
            f"percent differences {np.round(dev_T, 2).tolist()}, fits of ln|sigma_i| at the extrema of MuJoCo's "
            "tracking error after |sigma| < 0.2" + unmeasured(dev_T),
            ref="2.3.4.1, (2.77)-(2.82), Table 2.2",
        ),
    ]


def _requires(params: dict[str, Any]) -> None:
    s = np.asarray(params["sigma0"], float)
    require(
        float(s @ s) <= 1.0,
        f"sigma0 = {s.tolist()} is the initial tracking error sigma_B/R: give the short set (|sigma0| <= 1)",
    )


def _run_batch(runs: list[dict[str, Any]], ctx: Context) -> list[StudyResult | Exception]:
    """mrp-tracking's batched run: the loops together, then each run's result."""
    return results_per_run(runs, _run_loops(runs, ctx), tracking_result)


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "tracking",
        "MRP tracking law (2.70) following a slewing reference (no figure in the dissertation)",
        (
            Panel("tracking error sigma_B/R", of_runs("sigma", "mujoco", "ind"), "sigma"),
            Panel("rate error delta omega", of_runs("delta_omega", "mujoco", "ind"), "delta omega (rad/s)"),
            Panel(
                "reference sigma_r and its rate omega_r (body)",
                of_runs("sigma_r", "mujoco") + of_runs("omega_r", "mujoco"),
                "sigma_r, omega_r",
            ),
            Panel("control torque u", (("mujoco", "u"),), "u (N m)"),
            Panel("Lyapunov function V (2.62)", (("mujoco", "V"),), "ln V", "ln"),
        ),
    ),
)

register(
    Study(
        name="mrp-tracking",
        cost=5.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 40.0},
        ref="2.3.4.1, (2.60)-(2.75), (2.82)",
        summary="MRP tracking law (2.70) follows a slewing reference: V-dot (2.68), linear closed loop (2.75)",
        params=Params(),
        run=single_run(_run_batch),
        run_batch=_run_batch,
        batch_over=("sigma0", "delta_omega0"),
        figures=FIGURES,
        requires=_requires,
    )
)
