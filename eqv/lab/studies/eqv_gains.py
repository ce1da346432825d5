"""eqv-matrix-gains: EQV velocity feedback (3.87) with matrix gains, and the bounds (3.99)-(3.106) (3.6.1-3.6.2).

The dissertation simulates (3.87) only with a scalar gain (Tables 3.3-3.5) and states, without a
simulation: with a per-mode gain [P^eta] one can "assign separate weights to each mode of the dynamical
response and have them decay at different, well defined rates"; with a fully populated [P^eta] the kinetic
energy obeys T-dot <= -2 lambda_min T (3.99)-(3.101), T(t) <= T(0) exp(-2 lambda_min t) (3.102), its rate
approaching that of lambda_min "as time t grows sufficiently large"; the classical law (3.89) has
T-dot <= -2 T (3.106) when lambda_min(P^xdot) >= lambda_max(M) (3.104), a condition "very conservative":
(3.89) "is found to be exponentially stabilizing in the endgame even if the condition in Eq. (3.104) is
violated".

Four runs of the spring-free three-link of 3.6.3 (Table 3.3's chain and initial state): (3.87) with per-mode
gains, (3.87) with a fully populated gain (both chosen by us: eigenvalues 0.4, 0.7, 1.0 1/s), (3.89) with
Table 3.3's P^xdot = 1 (violating (3.104)) and with a P^xdot meeting (3.104) (chosen). The runs are
``eqv_feedback.run_chain``'s (MuJoCo, RK4, eigenfactors of M_theta warm-started; eta recorded from a separate
factorisation of MuJoCo's M). Every bound is checked between consecutive samples in its integrated form
(T_k+1 / T_k against exp(-2 lambda h)), so no finite difference enters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv.eigenfactors import eigenfactors
from eqv.lab.eqv_feedback import ChainParams, run_chain, study_runs, three_link_system
from eqv.lab.studies.registry import (
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim,
    later_window,
    param,
    register,
    require,
)
from eqv.laws import ChainLaw
from eqv.metrics import identity_holds, log_rate, rate_identity_errors
from eqv.sim import Trajectory
from viz.figures import FigureSpec, Panel, of_runs

#: Slack of the stepwise bounds: ln(T_k+1 / T_k) is RK4's to ~1e-10 over a sample interval at dt = 0.01 (the chain
#: studies measure max |ln T - ln T0 + 2 P t| = 1.2e-7 over 3000 steps at dt = 0.005).
BOUND_SLACK = 1e-9
#: The identity (3.86) on the recorded samples carries the quadrature error of Simpson's rule (the integrand
#: eta^T P eta turns fast where eigenvalues nearly meet): 3.5e-5 of T(0) at the default 0.02 s sampling, 25x
#: more on every other sample; RK4's own error in T is far below (1.2e-7 in ln T at dt = 0.005, Table 3.3).
IDENTITY_TOL = 1e-4
#: The quadrature error must shrink at least this much from every other sample to every sample.
IDENTITY_CONVERGENCE = 4.0
#: The late window is the "endgame" (t grown "sufficiently large") when T has fallen below this fraction of
#: T(0) at its start: the quadratic coupling H is then small against the linear feedback.
ENDGAME = 1e-3
#: A mode's late decay rate "is" p_i within this fraction (the fits' own spread over the window is < 1 %).
RATE_TOL = 0.05


@dataclass(frozen=True)
class Params(ChainParams):
    """eqv-matrix-gains' parameters: Table 3.3's chain and initial state, the gains of the four runs (ours but
    Table 3.3's P^xdot), and a longer run than the table's (ours) so the late window is the endgame."""

    dt: float = param(0.01, "s: fixed RK4 step (Table 3.3's is 0.005)")
    t_final: float = param(30.0, "s: simulated time (Table 3.3's run is 15 s)")
    late_from: float = param(20.0, "s: start of the late window of the decay-rate fits (ours)")
    thetadot0_deg: list = param(
        [93.0, -110.0, -73.0],
        "deg/s: initial link rates x-dot(t0), Table 3.3's dashes read as minus signs",
        dissertation="[93 - 110 - 73]",
    )
    P_eta_modes: list = param([0.4, 0.7, 1.0], "1/s: per-mode EQV gains p_i of (3.87), [P^eta] = diag(p_i) on eta_i")
    P_eta_matrix: list = param(
        [[0.6, -0.1, -0.2], [-0.1, 0.9, 0.1], [-0.2, 0.1, 0.6]],
        "1/s: fully populated symmetric positive-definite EQV gain [P^eta] of (3.87) (eigenvalues 0.4, 0.7, 1.0: "
        "those of the per-mode gains)",
    )
    P_xdot_large: float = param(
        6.0, "N m s: rate gain of the theta-dot law (3.89) chosen to meet lambda_min(P^xdot) >= lambda_max(M) (3.104)"
    )
    record_every: int = param(2, "steps between recorded states")


def _gains(params: dict[str, Any]) -> dict[str, tuple[str, Any]]:
    """The runs: label -> (kind of ChainLaw, gain)."""
    return {
        "modes": ("eqv", np.asarray(params["P_eta_modes"], float)),
        "matrix": ("eqv", np.asarray(params["P_eta_matrix"], float)),
        "xdot": ("xdot", float(params["P_xdot"])),
        "xdot_large": ("xdot", float(params["P_xdot_large"])),
    }


def _matrix(gain: Any, n: int) -> np.ndarray:
    g = np.asarray(gain, float)
    return g * np.eye(n) if g.ndim == 0 else (np.diag(g) if g.ndim == 1 else g)


def step_rates(t: np.ndarray, T: np.ndarray) -> np.ndarray:
    """-ln(T_k+1 / T_k) / (2 h_k): the mean of -T-dot / (2 T) over each sample interval."""
    return -np.diff(np.log(T)) / (2 * np.diff(t))


def _identity_errors(tr: Trajectory, P: np.ndarray) -> tuple[float, float]:
    """max |T(t) - T(0) + int_0^t eta^T [P] eta dt| / T(0) (3.86), Simpson's rule on the samples, and the same
    on every other sample (to show the difference is the quadrature's)."""
    eta = tr["eta"]
    return rate_identity_errors(tr.t, tr["T"], -np.einsum("ki,ij,kj->k", eta, P, eta))  # (3.86)


def _modal_forcing_error(system: Any, tr: Trajectory, P: np.ndarray) -> float:
    """max |eps + [P] eta| / max |[P] eta| with eps = S^-1 C Q_theta (3.72) from factors of MuJoCo's M_theta
    at the recorded states (warm-started along the run; their own order and signs, checked against the
    recorded eta): the law applies -p_i eta_i to mode i (3.85)."""
    tracker = ChainLaw(system, "eqv", 1.0)
    prev = None
    worst, scale = 0.0, 0.0
    for q, td, Q, eta in zip(tr["q"], tr["thetadot"], tr["Q"], tr["eta"]):
        f = eigenfactors(tracker.mass_matrix_theta(q), prev)
        prev = f
        if not np.allclose(f.S * (f.C @ td), eta, rtol=1e-9, atol=1e-12):
            return float("inf")  # a different modal basis than the recorded one
        eps = (f.C @ Q) / f.S  # (3.72), V_x = 0
        worst = max(worst, float(np.max(np.abs(eps + P @ eta))))
        scale = max(scale, float(np.max(np.abs(P @ eta))))
    return worst / scale


def _mode_rates(tr: Trajectory, late_from: float) -> list[float]:
    """Late decay rate of each |eta_i|: minus the slope of ln|eta_i| over t >= late_from (NaN if eta_i
    changes sign there)."""
    sel = tr.t >= late_from
    out = []
    for i in range(tr["eta"].shape[1]):
        e = tr["eta"][sel, i]
        ok = np.all(e > 0) or np.all(e < 0)
        out.append(float(-np.polyfit(tr.t[sel], np.log(np.abs(e)), 1)[0]) if ok else float("nan"))
    return out


def _endgame(tr: Trajectory, late_from: float) -> bool:
    """Whether T has fallen below ENDGAME T(0) by the start of the late window."""
    T = tr["T"]
    return bool(T[np.searchsorted(tr.t, late_from - 1e-12)] <= ENDGAME * T[0])


def _eqv_metrics(system: Any, tr: Trajectory, gain: Any, late_from: float) -> dict[str, Any]:
    P = _matrix(gain, tr["eta"].shape[1])
    lam = np.linalg.eigvalsh(0.5 * (P + P.T))
    r = step_rates(tr.t, tr["T"])
    return {
        "lambda_min_P": float(lam[0]),
        "lambda_max_P": float(lam[-1]),
        "min_step_rate": float(r.min()),
        "max_step_rate": float(r.max()),
        "late_rate_half": log_rate(tr.t, tr["T"], late_from) / 2,
        "endgame": _endgame(tr, late_from),
        **dict(zip(("identity_error", "identity_error_every_other"), _identity_errors(tr, P))),
        "modal_forcing_error": _modal_forcing_error(system, tr, P),
        "mode_rates": _mode_rates(tr, late_from),
    }


def _xdot_metrics(system: Any, tr: Trajectory, gain: float, late_from: float) -> dict[str, Any]:
    law = ChainLaw(system, "xdot", gain)
    Mf = law.mass_matrix_theta(tr["q"][-1])
    endgame = float(np.min(np.linalg.eigvals(np.linalg.solve(Mf, gain * np.eye(len(Mf)))).real))
    r = step_rates(tr.t, tr["T"])
    return {
        "P_xdot": gain,
        "lambda_max_M_along_run": float(tr["lam"].max()),
        "min_step_rate": float(r.min()),
        "late_rate_half": log_rate(tr.t, tr["T"], late_from) / 2,
        "endgame": _endgame(tr, late_from),
        "endgame_rate_half": endgame,  # lambda_min(M_f^-1 P^xdot): M frozen at the final configuration
    }


def _short(*runs: dict[str, Any]) -> str:
    if all(r["endgame"] for r in runs):
        return ""
    return f" (not evaluable: T has not fallen below {ENDGAME:g} T(0) by late_from; raise t_final and late_from)"


def _eqv_checks(m: dict[str, dict[str, Any]], p_modes: np.ndarray) -> list[Check]:
    a, b = m["modes"], m["matrix"]
    pmin = float(p_modes.min())
    rates = np.asarray(a["mode_rates"])
    dev = np.abs(rates / p_modes - 1)
    expected = np.minimum(p_modes, 2 * pmin)
    return [
        Check(
            f"T(t) - T(0) equals -int eta^T [P^eta] eta dt (3.86) in both EQV runs, to {IDENTITY_TOL:g} of T(0) and "
            f"converging with the sampling (>= {IDENTITY_CONVERGENCE:g}x from every other sample to every sample)",
            all(
                identity_holds(
                    (r["identity_error"], r["identity_error_every_other"]),
                    IDENTITY_TOL,
                    convergence=IDENTITY_CONVERGENCE,
                )
                for r in (a, b)
            ),
            "; ".join(
                f"{k}: {r['identity_error']:.1e} ({r['identity_error_every_other']:.1e} on every other sample)"
                for k, r in (("per-mode", a), ("matrix", b))
            )
            + " (T MuJoCo's, eta from factors of its M; Simpson's rule)",
        ),
        Check(
            "per-mode forcing eps = S^-1 C Q equals -[P^eta] eta (3.85) to 1e-10 in both EQV runs",
            max(a["modal_forcing_error"], b["modal_forcing_error"]) <= 1e-10,
            f"per-mode {a['modal_forcing_error']:.1e}, matrix {b['modal_forcing_error']:.1e} of max |P eta| "
            "(factors recomputed from MuJoCo's M at the recorded states)",
        ),
        claim(
            "-2 lambda_max T <= T-dot <= -2 lambda_min T along the EQV motion (3.99)-(3.101), so T(t) <= T(0) "
            "exp(-2 lambda_min t) (3.102)",
            all(
                r["min_step_rate"] >= r["lambda_min_P"] * (1 - BOUND_SLACK)
                and r["max_step_rate"] <= r["lambda_max_P"] * (1 + BOUND_SLACK)
                for r in (a, b)
            ),
            "; ".join(
                f"{k}: -ln(T_k+1/T_k)/(2h) in [{r['min_step_rate']:.6f}, {r['max_step_rate']:.6f}], lambda(P) in "
                f"[{r['lambda_min_P']:.3g}, {r['lambda_max_P']:.3g}]"
                for k, r in (("per-mode", a), ("matrix", b))
            ),
            ref="3.6.2, (3.99)-(3.102)",
        ),
        claim(
            "as t grows the decay rate of T approaches 2 lambda_min (3.102)",
            None
            if not (a["endgame"] and b["endgame"])
            else all(abs(r["late_rate_half"] / r["lambda_min_P"] - 1) <= 0.01 for r in (a, b)),
            f"late rate / 2: per-mode {a['late_rate_half']:.5f}, matrix {b['late_rate_half']:.5f} vs lambda_min "
            f"{a['lambda_min_P']:.3g}, {b['lambda_min_P']:.3g} (needs 1 %)" + _short(a, b),
            ref="3.6.2, after (3.102)",
        ),
        claim(
            "per-mode gains make each mode decay at its own rate p_i (3.87)",
            None if not (a["endgame"] and np.all(np.isfinite(rates))) else bool(np.all(dev <= RATE_TOL)),
            f"late rates of |eta_i| {np.round(rates, 4).tolist()} vs p_i {p_modes.tolist()} (needs {RATE_TOL:.0%}); "
            f"min(p_i, 2 p_min) = {expected.tolist()}" + _short(a),
            ref="3.6.1, after (3.88)",
            expected="not reproduced" if np.any(p_modes > 2 * pmin * (1 + RATE_TOL)) else "reproduced",
            why="H(x, eta) of (3.70) is quadratic in eta: the slowest mode drives every other one through it at "
            "twice its own rate, so a mode with p_i > 2 p_min decays at about 2 p_min (measured), not at p_i",
        ),
    ]


def _xdot_checks(m: dict[str, dict[str, Any]]) -> list[Check]:
    big, small = m["xdot_large"], m["xdot"]
    meets = big["P_xdot"] >= big["lambda_max_M_along_run"]
    violated = small["P_xdot"] < small["lambda_max_M_along_run"]
    return [
        claim(
            "lambda_min(P^xdot) >= lambda_max(M) (3.104) gives T-dot <= -2 T (3.106) along the (3.89) motion",
            None if not meets else big["min_step_rate"] >= 1 - BOUND_SLACK,
            f"P^xdot = {big['P_xdot']:g} vs lambda_max(M_theta) up to {big['lambda_max_M_along_run']:.4f} along the run; "
            f"min -ln(T_k+1/T_k)/(2h) = {big['min_step_rate']:.4f} (bound 1; the condition is conservative by that "
            "factor)" + ("" if meets else " (not evaluable: (3.104) does not hold along this run)"),
            ref="3.6.2, (3.103)-(3.106)",
        ),
        claim(
            "(3.89) is exponentially stabilising in the endgame even where (3.104) is violated",
            None
            if not (violated and small["endgame"])
            else abs(small["late_rate_half"] / small["endgame_rate_half"] - 1) <= 0.02,
            f"P^xdot = {small['P_xdot']:g} < lambda_max(M) = {small['lambda_max_M_along_run']:.3f}; late rate of T / 2 "
            f"= {small['late_rate_half']:.5f} vs lambda_min(M_f^-1 P^xdot) = {small['endgame_rate_half']:.5f} of the "
            "final configuration's linearised motion (needs 2 %)"
            + ("" if violated else " (not evaluable: (3.104) holds, nothing violated)")
            + _short(small),
            ref="3.6.2, after (3.106)",
        ),
    ]


def run(params: dict[str, Any], ctx: Context) -> StudyResult:
    """eqv-matrix-gains: the four runs, their metrics, checks and rows."""
    system = three_link_system(params)
    late = float(params["late_from"])
    runs = {label: run_chain(system, kind, g, params, ctx, label) for label, (kind, g) in _gains(params).items()}
    gains = _gains(params)
    m: dict[str, dict[str, Any]] = {}
    for label, tr in runs.items():
        kind, g = gains[label]
        m[label] = _eqv_metrics(system, tr, g, late) if kind == "eqv" else _xdot_metrics(system, tr, g, late)
    p_modes = np.asarray(params["P_eta_modes"], float)
    checks = _eqv_checks(m, p_modes) + _xdot_checks(m)
    rows = [
        Row(f"late rate of |eta_{i + 1}| (1/s)", m["modes"]["mode_rates"][i], f"p_{i + 1} = {p:g}")
        for i, p in enumerate(p_modes)
    ]
    rows += [
        Row("per-mode run: late rate of T / 2", m["modes"]["late_rate_half"], f"lambda_min = {p_modes.min():g}"),
        Row(
            "matrix run: late rate of T / 2",
            m["matrix"]["late_rate_half"],
            f"lambda_min = {m['matrix']['lambda_min_P']:.3g}",
        ),
        Row("(3.104) run: min -T-dot / 2T", m["xdot_large"]["min_step_rate"], ">= 1 (3.106)"),
        Row("P^xdot = 1 run: late rate of T / 2", m["xdot"]["late_rate_half"], "exponential in the endgame"),
    ]
    out = study_runs(runs)
    out["modes"].signals["abs_eta"] = np.abs(runs["modes"]["eta"])
    for tr in out.values():
        tr.signals["step_rate"] = np.r_[step_rates(tr.t, tr["T"]), np.nan]
    ref = {
        "modes": "each mode decays at its own rate p_i (3.87)",
        "bounds": "-2 lambda_max T <= T-dot <= -2 lambda_min T (3.99)-(3.101)",
        "classical": "T-dot <= -2T if lambda_min(P^xdot) >= lambda_max(M) (3.104)-(3.106)",
    }
    return StudyResult(m, ref, checks, out, rows)


def _requires(params: dict[str, Any]) -> None:
    later_window("late_from")(params)
    p = np.asarray(params["P_eta_modes"], float)
    require(bool(np.all(p > 0)), f"P_eta_modes = {p.tolist()} must be positive (one gain per mode)")
    P = np.asarray(params["P_eta_matrix"], float)
    require(
        bool(np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)),
        f"P_eta_matrix = {P.tolist()} must be symmetric positive definite",
    )
    for key in ("P_xdot", "P_xdot_large"):
        require(float(params[key]) > 0, f"{key} = {params[key]} must be positive")


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "matrix-gains",
        "EQV feedback (3.87) with matrix gains and the bounds (3.99)-(3.106) (no figure in the dissertation)",
        (
            Panel("kinetic energy T of each run", (("*", "T"),), "log10 T (J)", "log10"),
            Panel("per-mode run: |eta_i| (slopes p_i, or 2 p_min)", (("modes", "abs_eta"),), "log10 |eta_i|", "log10"),
            Panel("-T-dot / 2T over each step", (("*", "step_rate"),), "1/s"),
            Panel(
                "control magnitude |Q|",
                of_runs("effort", "modes", "matrix", "xdot", "xdot_large"),
                "log10 |Q|",
                "log10",
            ),
        ),
    ),
)

register(
    Study(
        name="eqv-matrix-gains",
        cost=3.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 3.0, "late_from": 2.0},
        ref="3.6.1-3.6.2, (3.85)-(3.87), (3.99)-(3.106)",
        summary="three-link: EQV feedback (3.87) with per-mode and matrix gains, bounds (3.99)-(3.106)",
        params=Params(),
        run=run,
        figures=FIGURES,
        requires=_requires,
    )
)
