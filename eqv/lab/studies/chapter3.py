"""Chapter III studies of the EQV formulation itself: ``three-link-eigen``, ``two-link``, ``forked-chain``.

All three integrate the EQV state (q, eta, C, S) of :mod:`eqv.dynamics` (constrained by
:mod:`eqv.constraints` for the forked chain) in the dissertation's absolute link angles theta = T q,
on MuJoCo's M, Mdot and forces. Recorded signals are recomputed at the recorded states by one shared
function (:func:`eqv_signals`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from eqv import constraints as cs
from eqv import dynamics as dy
from eqv import eigenfactors as ef
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, claim, register
from eqv.metrics import energy_error_stats, local_minima, roughness
from eqv.sim import Trajectory, simulate
from eqv.system import System
from viz.figures import FigureSpec, Panel

# ----------------------------------------------------------------------------- shared helpers
#: Polyline through the point masses of the forked chain for the snapshots of Fig 3.6 ("" is the
#: shoulder at the origin); a serial chain goes shoulder -> each body's mass in order.
FORKED_PATH = ("link3", "", "stretch", "link2")


def chain_xy(system: System, q_hist: np.ndarray, path: tuple[str, ...] | None = None) -> np.ndarray:
    """Planar (x, y) points of a chain at each recorded q, shape (N, points, 2), for Figs 3.3/3.6."""
    model = system.model
    names = path or ("",) + tuple(model.body(i).name for i in range(1, model.nbody))
    ids = [None if name == "" else model.body(name).id for name in names]
    out = np.zeros((len(q_hist), len(names), 2))
    for k, q in enumerate(q_hist):
        com = system.body_com_positions(q)
        for j, b in enumerate(ids):
            out[k, j] = 0.0 if b is None else com[b, :2]
    return out


def eqv_signals(model: dy.EQVModel, sol: Trajectory) -> dict[str, np.ndarray]:
    """Signals at the recorded states of an EQV solution.

    Keys: t, q, theta, thetadot, eta, eta_dot, theta_ddot, lam (tracked order), lam_sorted (fresh eigh),
    omega (n, n), T (1/2 eta^T eta), V, E, factor_error (max |S_int - S_eigh| and |C_int - C_eigh|
    after matching order and sign).
    """
    mech = model.system
    out: dict[str, list[Any]] = {
        k: []
        for k in (
            "q",
            "theta",
            "thetadot",
            "eta",
            "eta_dot",
            "theta_ddot",
            "lam",
            "lam_sorted",
            "omega",
            "T",
            "V",
            "factor_error",
            "lam_multiplier",
        )
    }
    for t, q, y in zip(sol.t, sol["q"], sol["y"]):
        base = y[: mech.nv * (mech.nv + 2)]
        eta, F = model.layout.unpack(base)
        if isinstance(model, cs.ConstrainedEQVModel):
            cr, yd = model.crates(float(t), q, y)
            eta_dot, lam_c = cr.eta_dot, cr.lam
            n = mech.nv
            acc = yd[:n]
            wdot = cr.C_dot.T @ (eta / F.S) + F.C.T @ ((acc - cr.S_dot * eta / F.S) / F.S)
            omega = cr.omega
        else:
            r = model.rates(float(t), q, base)
            eta_dot, lam_c, omega = r.eta_dot, np.zeros(0), r.omega
            wdot = r.acceleration(F, eta)
        fresh = ef.eigenfactors(mech.mass(q))
        al = ef.align(fresh, F)
        out["q"].append(q)
        out["theta"].append(mech.to_x(q) if mech.nq == mech.nv else q)
        out["thetadot"].append(ef.velocity_from_eqv(F, eta))
        out["eta"].append(eta)
        out["eta_dot"].append(eta_dot)
        out["theta_ddot"].append(wdot)
        out["lam"].append(F.lam)
        out["lam_sorted"].append(fresh.lam)
        out["omega"].append(omega)
        out["T"].append(0.5 * float(eta @ eta))
        out["V"].append(mech.potential_energy(q))
        out["factor_error"].append(max(float(np.abs(al.S - F.S).max()), float(np.abs(al.C - F.C).max())))
        out["lam_multiplier"].append(lam_c)
    sig = {k: np.array(v) for k, v in out.items()}
    sig["t"] = sol.t
    sig["E"] = sig["T"] + sig["V"]
    return sig


def _deg(x: Any) -> np.ndarray:
    return np.radians(np.asarray(x, dtype=float))


# ----------------------------------------------------------------------------- three-link-eigen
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


def run_three_link_eigen(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Fig 3.1-3.2: eigenvalue near-misses of lambda_2, lambda_3 and spikes of Omega_23."""
    mech = System("three_link", coords="theta", K=float(params["K"]), theta0=list(_deg(params["theta0_deg"])))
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
    sig = eqv_signals(model, sol)
    ls = sig["lam_sorted"]
    # The dissertation numbers eigenvalues from the largest (its lambda_2, lambda_3 are the two smallest,
    # which near-miss); ours are ascending, so its (2, 3) pair is our (1, 2) (0-based (0, 1)).
    gap23 = ls[:, 1] - ls[:, 0]
    gap12 = ls[:, 2] - ls[:, 1]
    # the tracked (integrated) factors start in ascending order and keep their labels
    om23 = np.abs(sig["omega"][:, 0, 1])
    lam = sig["lam"]
    crossings = int(np.count_nonzero(np.diff(np.sign(lam[:, 1] - lam[:, 0])) != 0))
    minima = local_minima(gap23)
    near = [int(i) for i in minima if gap23[i] < 0.2 * np.median(gap23)]
    resolution = _gap_resolution(model, sol, gap23, minima)
    E = sig["E"]
    metrics: dict[str, Any] = {
        "min_gap_23": float(gap23.min()),
        "t_min_gap_23": float(sig["t"][int(np.argmin(gap23))]),
        "median_gap_23": float(np.median(gap23)),
        "near_misses_23": len(near),
        "near_miss_times": [float(sig["t"][i]) for i in near],
        "min_gap_12": float(gap12.min()),
        **resolution,
        "peak_abs_omega_23": float(om23.max()),
        "median_abs_omega_23": float(np.median(om23)),
        "tracked_crossings_23": crossings,
        "factor_tracking_error": float(sig["factor_error"].max()),
        "energy_error_rel": float(np.abs(E - E[0]).max() / max(abs(E[0]), 1e-300)),
        "ivp_evaluations": sol.evaluations,
    }
    reference = {
        "near_misses_23": "several in 20 s (Fig 3.2(i))",
        "min_gap_23": "> 0 (never exactly equal)",
        "min_gap_over_resolution": "> 1 (every near-miss resolved as a non-zero gap)",
        "omega_23": "clear spike at every near-miss (Fig 3.2(ii))",
    }
    checks = [
        claim(
            "eigenvalues never equal",
            metrics["min_gap_over_resolution"] > 1,
            f"at each of the {len(minima)} local minima of the sampled gap lambda3 - lambda2, the gap against the "
            "most it could fall between samples (dt/2 x max |lambdadot_3 - lambdadot_2| of (3.34) within 5 samples): "
            f"smallest ratio {metrics['min_gap_over_resolution']:.2f} (gap {metrics['gap_at_worst_minimum']:.3e} vs "
            f"bound {metrics['resolution_at_worst_minimum']:.3e} at t = {metrics['t_worst_minimum']:.3f} s); "
            f"min gap of the other pair = {metrics['min_gap_12']:.3e}",
            ref="3.3, Fig 3.2",
        ),
        claim(
            "near-misses of lambda_2, lambda_3",
            metrics["near_misses_23"] >= 1,
            f"{metrics['near_misses_23']} minima of the gap below 0.2 x its median at t = {metrics['near_miss_times']}",
            ref="3.3, Fig 3.2(i)",
        ),
        claim(
            "Omega_23 spikes",
            metrics["peak_abs_omega_23"] > 10 * metrics["median_abs_omega_23"],
            f"peak |Omega_23| = {metrics['peak_abs_omega_23']:.3g} vs median {metrics['median_abs_omega_23']:.3g}",
            ref="3.3, Fig 3.2(ii)",
        ),
        Check(
            "integrated eigenfactors track eig(M(q(t)))",
            metrics["factor_tracking_error"] < 1e-8,
            f"max |S - S_eig|, |C - C_eig| = {metrics['factor_tracking_error']:.2e} (tolerance 1e-8)",
        ),
        Check(
            "tracked lambda_2, lambda_3 do not cross", crossings == 0, f"{crossings} sign changes of lambda3-lambda2"
        ),
    ]
    rows = [
        Row("near-misses lambda2~lambda3 (count)", metrics["near_misses_23"], "several (Fig 3.2)"),
        Row("min lambda3 - lambda2", f"{metrics['min_gap_23']:.4g}", "> 0, 'never exactly equal'"),
        Row(
            "peak |Omega_23| (rad/s)", f"{metrics['peak_abs_omega_23']:.4g}", "spikes (Fig 3.2(ii), value not legible)"
        ),
        Row(
            "eigenfactor tracking error",
            f"{metrics['factor_tracking_error']:.2e}",
            "n/a",
            "integrated (3.31)/(3.36) vs eigh",
        ),
        Row("relative energy error", f"{metrics['energy_error_rel']:.2e}", "n/a", f"DOP853 rtol={params['rtol']}"),
    ]
    traj = {k: sig[k] for k in ("t", "theta", "thetadot", "eta", "lam", "lam_sorted", "omega", "E")}
    return StudyResult(metrics, reference, checks, traj, rows)


# ----------------------------------------------------------------------------- two-link


def _two_link_gap(theta: np.ndarray) -> np.ndarray:
    """lambda_2 - lambda_1 of the mass matrix (3.59) with Table 3.1's links at each row of ``theta`` (N, 2),
    in closed form: sqrt((a - d)^2 + 4 b^2), a = (m1 + m2) l1^2, d = m2 l2^2, b = m2 l1 l2 cos(theta1 - theta2)."""
    m1, m2, l1, l2 = 1.0, 1.0, 0.5, 1 / math.sqrt(2)  # Table 3.1
    a, d = (m1 + m2) * l1**2, m2 * l2**2
    b = m2 * l1 * l2 * np.cos(theta[:, 0] - theta[:, 1])
    return np.sqrt((a - d) ** 2 + 4 * b**2)


def run_two_link(params: dict[str, Any], ctx: Context) -> StudyResult:
    """3.5.1, Table 3.1, Figs 3.3-3.4: snap-through, smoothness of eta-dot, energy error of three methods."""
    mech = System("two_link", coords="theta", K=float(params["K"]), theta0=list(_deg(params["theta0_deg"])))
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
    th = sig["theta"]
    snap = np.abs(np.angle(np.exp(1j * (th[:, 1] - th[:, 0]))))
    lam = sig["lam"]
    cross = int(np.count_nonzero(np.diff(np.sign(lam[:, 1] - lam[:, 0])) != 0))
    gap = sig["lam_sorted"][:, 1] - sig["lam_sorted"][:, 0]  # eig(M(q(t))) of MuJoCo's M along the motion
    metrics: dict[str, Any] = {
        "energy_error": energy,
        "roughness_eta_dot": roughness(sig["t"], sig["eta_dot"]),
        "roughness_theta_ddot": roughness(sig["t"], sig["theta_ddot"]),
        "snap_throughs": int(len([i for i in local_minima(snap) if snap[i] < math.radians(10)])),
        "min_abs_theta2_minus_theta1_deg": float(np.degrees(snap.min())),
        "eigenvalue_crossings": cross,
        "max_abs_theta2_minus_theta1_deg": float(np.degrees(snap.max())),
        "gap_at_90deg": float(np.ptp(np.linalg.eigvalsh(mech.mass(mech.from_theta(np.radians([0.0, 90.0])))))),
        "min_eigenvalue_gap_along_motion": float(gap.min()),
        "t_min_eigenvalue_gap": float(sig["t"][int(np.argmin(gap))]),
        "eigenvalue_gap_formula_error": float(np.abs(gap - _two_link_gap(th)).max()),
        "max_abs_omega_12": float(np.abs(sig["omega"][:, 0, 1]).max()),
        "factor_tracking_error": float(sig["factor_error"].max()),
    }
    order = sorted(energy, key=lambda k: energy[k]["max_abs"])
    lu_over_spectral = energy["lu"]["max_abs"] / max(energy["spectral"]["max_abs"], 1e-300)
    metrics["ranking_by_max_energy_error"] = order
    reference = {
        "ranking": ["eqv", "spectral", "lu"],
        "lu": "non-zero offset (drift) after snap-throughs",
        "eta_dot": "smoother than theta-ddot through snap-through",
        "omega_12": 0.0,
        "eigenvalues": "equal at |theta2 - theta1| = 90 deg; the case illustrates crossing eigenvalues",
    }
    checks = [
        claim(
            "eta-dot smoother than theta-ddot",
            metrics["roughness_eta_dot"] < metrics["roughness_theta_ddot"],
            f"max|d/dt|/rms: eta-dot {metrics['roughness_eta_dot']:.3g}, theta-ddot {metrics['roughness_theta_ddot']:.3g}",
            ref="3.5.1, Fig 3.4",
        ),
        claim(
            "snap-through occurs",
            metrics["snap_throughs"] >= 1,
            f"{metrics['snap_throughs']} passes with |theta2-theta1| < 10 deg",
            ref="3.5.1, Fig 3.3",
        ),
        claim(
            "Omega_12 = 0 along the motion",
            metrics["max_abs_omega_12"] < 1e-9,
            f"max |Omega_12| = {metrics['max_abs_omega_12']:.2e}",
            ref="3.5.1, (3.60)-(3.62)",
        ),
        claim(
            "geometric condition: lambda_1 = lambda_2 at |theta2 - theta1| = 90 deg",
            metrics["gap_at_90deg"] < 1e-10,
            f"|lambda_2 - lambda_1| of MuJoCo's M at theta = (0, 90) deg = {metrics['gap_at_90deg']:.1e}",
            ref="3.5.1",
        ),
        Check(
            "eigenvalue gap of MuJoCo's M along the motion equals that of (3.59)",
            metrics["eigenvalue_gap_formula_error"] < 1e-9,
            f"max |(lambda_2 - lambda_1) - gap of (3.59)| = {metrics['eigenvalue_gap_formula_error']:.1e} (tolerance 1e-9)",
        ),
        claim(
            "lambda_1 = lambda_2 along the motion (the case illustrates crossing eigenvalues)",
            cross >= 1 or metrics["min_eigenvalue_gap_along_motion"] < 1e-6,
            f"along the simulated motion: max |theta2 - theta1| = {metrics['max_abs_theta2_minus_theta1_deg']:.1f} "
            f"deg, min lambda_2 - lambda_1 of eig(M(q(t))) = {metrics['min_eigenvalue_gap_along_motion']:.3f} at "
            f"t = {metrics['t_min_eigenvalue_gap']:.2f} s, {cross} sign changes of the tracked lambda_2 - lambda_1",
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
            metrics["factor_tracking_error"] < 1e-8,
            f"{metrics['factor_tracking_error']:.2e} (tolerance 1e-8)",
        ),
    ]
    rows = [
        Row(
            f"max |dE| {k}",
            f"{energy[k]['max_abs']:.3e}",
            {"eqv": "best", "spectral": "middle", "lu": "worst"}[k],
            f"final {energy[k]['final']:.2e}, drift {energy[k]['drift_per_s']:.1e}/s",
        )
        for k in ("eqv", "spectral", "lu")
    ]
    rows += [
        Row(
            "roughness eta-dot / theta-ddot",
            f"{metrics['roughness_eta_dot']:.3g} / {metrics['roughness_theta_ddot']:.3g}",
            "eta-dot smoother",
        ),
        Row("eigenvalue crossings, max|Omega_12|", f"{cross}, {metrics['max_abs_omega_12']:.1e}", "cross, 0"),
        Row(
            "min lambda_2 - lambda_1 along the motion, max |theta2 - theta1|",
            f"{metrics['min_eigenvalue_gap_along_motion']:.3f}, {metrics['max_abs_theta2_minus_theta1_deg']:.1f} deg",
            "0 at 90 deg (crossing)",
        ),
    ]
    traj = {
        "t": sig["t"],
        "theta": th,
        "thetadot": sig["thetadot"],
        "theta_ddot": sig["theta_ddot"],
        "eta": sig["eta"],
        "eta_dot": sig["eta_dot"],
        "lam": lam,
        "omega": sig["omega"],
        "chain_xy": chain_xy(eq.system, sig["q"]),
        **{f"energy_error_{k}": v for k, v in hist.items()},
    }
    checks.append(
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
        )
    )
    return StudyResult(metrics, reference, checks, traj, rows)


# ----------------------------------------------------------------------------- forked chain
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


def run_forked_chain(params: dict[str, Any], ctx: Context) -> StudyResult:
    """3.5.2, Table 3.2, Figs 3.5-3.7: constrained EQV vs the brute-force DAE at equal step."""
    mech = System(
        "forked_chain",
        coords="theta",
        theta0=[*_deg(params["theta0_deg"][:2]), float(params["theta0_deg"][2]), *_deg(params["theta0_deg"][3:])],
    )
    con = cs.Pfaffian(mech)
    q0, v0 = mech.initial_state()
    dt, tf, rec = float(params["dt"]), float(params["t_final"]), int(params["record_every"])
    eq = cs.ConstrainedEQVModel(mech, con, delta=str(params["delta"]))
    sol = simulate(eq, q0=q0, v0=v0, dt=dt, t_final=tf, record_every=rec, sinks=ctx.sinks_for("eqv"), label="eqv")
    sig = eqv_signals(eq, sol)
    dae = cs.DAEModel(mech, con)
    s2 = simulate(dae, q0=q0, v0=v0, dt=dt, t_final=tf, record_every=rec, sinks=ctx.sinks_for("dae"), label="dae")
    E2 = _dae_energy(mech, s2)
    dy_eqv = np.array([abs(con.error(q)[0]) for q in sol["q"]])
    dy_dae = np.array([abs(con.error(q)[0]) for q in s2["q"]])
    t = sig["t"]
    iE_eqv = float(np.trapezoid(np.abs(sig["E"] - sig["E"][0]), t))  # (3.69)
    iE_dae = float(np.trapezoid(np.abs(E2 - E2[0]), s2.t))  # (3.69)
    rk23 = _forked_rk23(mech, con, q0, v0, params)
    # the separate link: the mode whose eigenvector is the theta_4 axis
    F0 = eq.layout.unpack(sol["y"][0][: mech.nv * (mech.nv + 2)])[1]
    k = int(np.argmax(np.abs(F0.C[:, 3])))
    lam = sig["lam"]
    others = [i for i in range(4) if i != k]
    om = sig["omega"]
    gaps = [np.abs(lam[:, i] - lam[:, j]).min() for a, i in enumerate(others) for j in others[a + 1 :]]
    # agreement with the DAE at a tight step over the first 10 s
    metrics: dict[str, Any] = {
        "separate_mode_index": k,
        "lambda_separate_variation": float(np.abs(lam[:, k] - lam[0, k]).max()),
        "lambda_separate": float(lam[0, k]),
        "max_abs_omega_separate": float(np.abs(om[:, k, :]).max()),
        "min_gap_two_link_modes": float(min(gaps)),
        "peak_abs_omega": float(np.abs(om).max()),
        "max_constraint_error_eqv": float(dy_eqv.max()),
        "max_constraint_error_dae": float(dy_dae.max()),
        "energy_integral_eqv": iE_eqv,
        "energy_integral_dae": iE_dae,
        "energy_integral_ratio": iE_eqv / iE_dae if iE_dae > 0 else float("inf"),
        "max_q_difference_eqv_dae": float(np.abs(sol["q"] - s2["q"]).max()),
        # both are integrated with RK4 at the same fixed step, so their difference is bounded by their
        # integration errors, which grow with time: the check uses the 10 s window
        "max_q_difference_eqv_dae_10s": float(np.abs(sol["q"] - s2["q"])[np.asarray(sol.t) <= 10.0 + 1e-9].max()),
        "agreement_window_s": float(min(10.0, sol.t[-1])),
        "dt": dt,
        "factor_tracking_error": float(sig["factor_error"].max()),
        "rk23": rk23,
    }
    reference = {
        "lambda_1": "constant",
        "omega_1j": 0.0,
        "near_misses": "among lambda_2..4",
        "constraint_error": "EQV ~ brute force at mean step 0.0027 s",
        "energy_integral_ratio": "about 10 (EQV one order less accurate)",
    }
    checks = [
        claim(
            "separate link eigenvalue constant",
            metrics["lambda_separate_variation"] < 1e-9,
            f"lambda = {metrics['lambda_separate']:.6f}, variation {metrics['lambda_separate_variation']:.1e}",
            ref="3.5.2, Fig 3.7",
        ),
        claim(
            "Omega_1j = 0",
            metrics["max_abs_omega_separate"] < 1e-9,
            f"max {metrics['max_abs_omega_separate']:.1e}",
            ref="3.5.2, Fig 3.7",
        ),
        Check(
            "constraint held",
            max(metrics["max_constraint_error_eqv"], metrics["max_constraint_error_dae"]) < 1e-4,
            f"max |dy| EQV {metrics['max_constraint_error_eqv']:.2e}, DAE {metrics['max_constraint_error_dae']:.2e}",
        ),
        Check(
            f"EQV and DAE trajectories agree over the first {metrics['agreement_window_s']:g} s (RK4, same step)",
            metrics["max_q_difference_eqv_dae_10s"] < 1e-4,
            f"max |q_EQV - q_DAE| = {metrics['max_q_difference_eqv_dae_10s']:.2e} over {metrics['agreement_window_s']:g} s, "
            f"{metrics['max_q_difference_eqv_dae']:.2e} over {tf:g} s, at dt = {dt}",
        ),
    ]
    rows = [
        Row(
            "lambda (separate link), variation",
            f"{metrics['lambda_separate']:.4f}, {metrics['lambda_separate_variation']:.1e}",
            "constant",
        ),
        Row("max |Omega_1j|", f"{metrics['max_abs_omega_separate']:.1e}", "0"),
        Row("min gap among two-link modes", f"{metrics['min_gap_two_link_modes']:.3g}", "near-misses"),
        Row(
            "max |dy| EQV / DAE",
            f"{metrics['max_constraint_error_eqv']:.2e} / {metrics['max_constraint_error_dae']:.2e}",
            "same magnitude",
            f"RK4, equal step {dt} s, no stabilisation",
        ),
        Row(
            "int |dE| dt EQV / DAE (3.69)",
            f"{iE_eqv:.2e} / {iE_dae:.2e} (ratio {metrics['energy_integral_ratio']:.2g})",
            "EQV ~10x worse",
            f"over {tf} s",
        ),
    ]
    traj = {
        "t": t,
        "theta": sig["theta"],
        "eta": sig["eta"],
        "lam": lam,
        "omega": om,
        "E": sig["E"],
        "chain_xy": chain_xy(eq.system, sig["q"], FORKED_PATH),
        "constraint_error_eqv": dy_eqv,
        "constraint_error_dae": dy_dae,
        "energy_error_dae": E2 - E2[0],
        "lambda_constraint": sig["lam_multiplier"],
    }
    rows += _forked_rk23_rows(rk23)
    checks += _forked_rk23_checks(rk23, params)
    checks += _forked_error_claims(metrics, rk23, dt)
    return StudyResult(metrics, reference, checks, traj, rows)


# ----------------------------------------------------------------------------- figures
# The dissertation's figures this module's studies redraw: panels name the recorded signals
# (a run's signals are ``<run>_<name>`` in the study's trajectory; see viz.figures.Panel).
FIGURES_THREE_LINK_EIGEN: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.2",
        "Three-Link Manipulator Simulation",
        (
            Panel("eigenvalues of the system mass matrix", ("lam",), "lambda_i (kg m^2)", symbol="lambda"),
            Panel(
                "eigenvector axis angular velocity Omega_ij",
                ("omega",),
                "Omega_ij (rad/s)",
                offdiag=True,
                symbol="Omega",
            ),
        ),
    ),
)
FIGURES_TWO_LINK: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.3", "Initial Motion of Two-Link System", (Panel("link configurations", ("chain_xy",), kind="snapshots"),)
    ),
    FigureSpec(
        "3.4",
        "Unconstrained Two-Link Simulation Results",
        (
            Panel("configuration angles theta", ("theta",), "theta (deg)", "deg"),
            Panel("accelerations thetaddot and EQV rates etadot", ("theta_ddot", "eta_dot"), "thetaddot, etadot"),
            Panel("energy error dE of the three methods", ("energy_error_*",), "dE (J)"),
        ),
    ),
)
FIGURES_FORKED_CHAIN: tuple[FigureSpec, ...] = (
    FigureSpec(
        "3.6", "Constrained Multi-Link Motion", (Panel("link configurations", ("chain_xy",), kind="snapshots"),)
    ),
    FigureSpec(
        "3.7",
        "Constrained Multi-Link Simulation Results",
        (
            Panel("eigenvalues lambda_i", ("lam",), "lambda_i", symbol="lambda"),
            Panel(
                "eigenaxis angular velocities Omega_ij", ("omega",), "Omega_ij (rad/s)", offdiag=True, symbol="Omega"
            ),
            Panel("constraint error |y(t) - y(t0)|", ("constraint_error_*",), "dy (m)"),
        ),
    ),
)


register(
    Study(
        name="three-link-eigen",
        quick={"t_final": 2.0, "samples": 200},
        ref="3.3, Fig 3.1-3.2",
        summary="three-link eigenvalue near-misses of lambda_2, lambda_3 and Omega_23 spikes (EQV-integrated eigenfactors)",
        params={"K": 0.2, "theta0_deg": [-90.0, -30.0, 0.0], "t_final": 20.0, "rtol": 1e-10, "samples": 4000},
        run=run_three_link_eigen,
        figures=FIGURES_THREE_LINK_EIGEN,
    )
)

register(
    Study(
        name="two-link",
        cost=6.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 2.0},
        ref="3.5.1, Table 3.1, Figs 3.3-3.4",
        summary="two-link snap-through: eta-dot vs theta-ddot and energy error of EQV / spectral inverse / LU at fixed RK4 step",
        params={"K": 1.0, "theta0_deg": [0.0, 60.0], "t_final": 20.0, "dt": 0.005, "record_every": 2},
        run=run_two_link,
        figures=FIGURES_TWO_LINK,
    )
)

register(
    Study(
        name="forked-chain",
        cost=22.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 1.0},
        ref="3.5.2, Table 3.2, Figs 3.5-3.7",
        summary="constrained forked chain: lambda_1 constant, Omega_1j = 0, constraint and energy error of EQV vs brute-force DAE",
        params={
            "theta0_deg": [30.0, 60.0, 0.0, 135.0],
            "t_final": 100.0,
            "dt": 0.0027,
            "record_every": 10,
            "delta": "eigen",
            "rk23_rtol_eqv": 1.3e-9,
            "rk23_rtol_dae": 1.25e-9,
        },
        run=run_forked_chain,
        figures=FIGURES_FORKED_CHAIN,
    )
)
