"""eqv-rigid-body-euler: Table 3.5's claims (3.6.3.2) for one reading of the lost inertia, on Euler's
equations (3.73) integrated with RK4 at the dissertation's 0.1 s.

The OCR keeps only the digits 5 7 4 3 4 5 of Table 3.5's inertia; :func:`table35_readings` enumerates every
reading of them as a symmetric [I] (the rows of ``sweeps/table35-readings.json``), and this study classifies
a reading (positive definite, physical) and measures the four claims under momentum feedback (3.107) and
rate feedback (3.76) at the table's gains (docs/table-3.5-readings.md). The MuJoCo study of the same table,
with our physical choice of inertia, is ``eqv-rigid-body``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.velocity import momentum_feedback, rate_feedback
from eqv.dynamics import EulerEquations
from eqv.errors import PartialRunError
from eqv.lab.eqv_feedback import LN10, RIGID_BODY_INERTIA, RIGID_BODY_PANELS, RigidBodyParams, decay_summary, jsonable
from eqv.lab.format import fmt
from eqv.lab.inertia_search import T35_EVIDENCE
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
    runs_of,
)
from eqv.metrics import exponential_error, first_crossing, onset_of_linear_decay
from eqv.sim import Trajectory, simulate
from viz.figures import FigureSpec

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


@dataclass(frozen=True)
class Params(RigidBodyParams):
    """eqv-rigid-body-euler's parameters: Table 3.5 with its best reading of the lost inertia."""

    inertia: list = param(
        T35_DEFAULT_INERTIA,
        "kg m^2: body inertia [I], a reading of Table 3.5's surviving digits 5 7 4 3 4 5 (any 3x3 matrix: the study "
        "classifies it)",
    )


#: The digits that survive of Table 3.5's inertia in the OCR'd text, in their printed order.
TABLE_3_5_DIGITS = (5.0, 7.0, 4.0, 3.0, 4.0, 5.0)


def table35_readings() -> list[dict[str, Any]]:
    """Every reading of the surviving digits as the six independent entries of a symmetric [I].

    The entries are taken in the order (I11, I22, I33, I12, I13, I23); every distinct assignment of the
    six digits to them (permutations, duplicates removed: 6! / (2! 2!) = 180). Signs are not read
    (the OCR keeps no minus sign). Returns rows ``{"inertia": 3x3 list}`` for ``eqv sweep --from``.
    """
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


def _integrate(params: dict[str, Any], kind: str, step: float, ctx: Context) -> Trajectory:
    """Euler's equations (3.73) under momentum feedback (3.107) (``kind`` "eqv") or rate feedback (3.76)
    ("rate"), RK4 at ``step``; the run at the study's own step goes to ``ctx``'s sinks."""
    I = np.asarray(params["inertia"], float)
    Pe, Px, tf, dt = float(params["P_eta"]), float(params["P_x"]), float(params["t_final"]), float(params["dt"])
    law = (lambda w: momentum_feedback(I, w, gain=Pe)) if kind == "eqv" else (lambda w: rate_feedback(w, gain=Px))
    model = EulerEquations(I, law)

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, y: Any) -> dict[str, Any]:
        return {"T": model.kinetic(y), "omega_norm": float(np.linalg.norm(y)), "effort": float(np.linalg.norm(tau))}

    return simulate(
        model,
        q0=np.zeros(0),
        y0=np.radians(np.asarray(params["omega0_deg"], float)),
        dt=step,
        t_final=tf,
        label=kind,
        sinks=ctx.sinks_for(kind) if step == dt else (),
        signals=signals,
    )


def _classify(I: np.ndarray) -> dict[str, Any]:
    """Whether a reading is symmetric, positive definite and physical, and its eigenvalues."""
    symmetric = bool(np.allclose(I, I.T))
    pd, physical = inertia_kind(0.5 * (I + I.T)) if symmetric else (False, False)
    return {
        "positive_definite": pd,
        "physical": physical,
        "symmetric": symmetric,
        "eigenvalues": np.linalg.eigvalsh(0.5 * (I + I.T)).tolist(),
    }


def _not_evaluable(metrics: dict[str, Any], tf: float, detail: str, why: str, row: Row) -> StudyResult:
    """A reading whose claims cannot be evaluated: each claim ``not evaluable`` with ``detail``."""
    checks = [claim(name, None, detail, ref=ref, expected="not evaluable", why=why) for name, ref in _T35_CLAIMS]
    return StudyResult(
        jsonable(metrics), _T35_REFERENCE, checks, {"none": Trajectory.of("none", [0.0, tf])}, [row], main="none"
    )


def _euler_measure(params: dict[str, Any], runs: dict[str, Trajectory], ctx: Context) -> dict[str, Any]:
    """The claims' quantities on the two runs, and (3.98)'s deviation at dt, dt/2 and dt/4 (two more runs)."""
    Pe, tf, dt = float(params["P_eta"]), float(params["t_final"]), float(params["dt"])
    half, quarter = _integrate(params, "eqv", dt / 2, ctx), _integrate(params, "eqv", dt / 4, ctx)
    t = runs["eqv"].t
    Te, Tr = runs["eqv"]["T"], runs["rate"]["T"]
    sr = decay_summary(t, Tr, min(float(params["late_from"]), 0.7 * tf))
    return {
        "residual_T_ratio_rate_over_eqv": float(Tr[-1] / Te[-1]),
        "max_effort_ratio_eqv_over_rate": float(runs["eqv"]["effort"].max() / runs["rate"]["effort"].max()),
        "max_effort_eqv": float(runs["eqv"]["effort"].max()),
        "max_effort_rate": float(runs["rate"]["effort"].max()),
        "rate_T_log_linear_after_s": onset_of_linear_decay(t, Tr, sr["decades_per_s_final"] * LN10),
        "omega_eqv_below_rate_after_s": first_crossing(t, runs["eqv"]["omega_norm"], runs["rate"]["omega_norm"]),
        "eqv_max_ln_deviation": exponential_error(t, Te, 2 * Pe),  # (3.98): T = T0 exp(-2 P t), up to RK4 error
        "eqv_max_ln_deviation_half_dt": exponential_error(half.t, half["T"], 2 * Pe),
        "eqv_max_ln_deviation_quarter_dt": exponential_error(quarter.t, quarter["T"], 2 * Pe),
    }


def _euler_checks(m: dict[str, Any], params: dict[str, Any]) -> list[Check]:
    """(3.98) up to integration error, and Table 3.5's claims with their expected statuses for this reading."""
    I, tf, dt = np.asarray(params["inertia"], float), float(params["t_final"]), float(params["dt"])
    ratio, effort_ratio = m["residual_T_ratio_rate_over_eqv"], m["max_effort_ratio_eqv_over_rate"]
    w_cross, onset = m["omega_eqv_below_rate_after_s"], m["rate_T_log_linear_after_s"]
    exp_err, exp_err_half = m["eqv_max_ln_deviation"], m["eqv_max_ln_deviation_half_dt"]
    exp_err_quarter = m["eqv_max_ln_deviation_quarter_dt"]
    order_ratio = exp_err_half / max(exp_err_quarter, 1e-300)  # dt/2 -> dt/4: nearer the asymptotic regime
    expected = T35_EXPECTED if np.allclose(I, np.asarray(T35_DEFAULT_INERTIA)) else {}
    names = [name for name, _ in _T35_CLAIMS]
    holds = dict(
        zip(
            names,
            (
                abs(effort_ratio - 1) <= 0.05,
                ratio > 100,
                None if w_cross is None else abs(w_cross / 6 - 1) <= 0.3,
                None if onset is None else abs(onset / 2 - 1) <= 0.3,
            ),
        )
    )
    detail = dict(
        zip(
            names,
            (
                f"max |u| momentum / rate = {effort_ratio:.4f}",
                f"T_rate / T_momentum at {tf:g} s = {ratio:.4g}",
                f"from t = {fmt(w_cross)} s ('about': within 30 %)",
                f"log-linear from t = {fmt(onset)} s ('about': within 30 %)",
            ),
        )
    )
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
            claim(name, holds[name], detail[name], ref=ref, expected=exp_status, why=why, evidence=T35_EVIDENCE)
        )
    return checks


def run_rigid_body_euler(params: dict[str, Any], ctx: Context) -> StudyResult:
    """Table 3.5's claims on Euler's equations (3.73), RK4 at the dissertation's 0.1 s, for one inertia."""
    I = np.asarray(params["inertia"], float)
    Px, tf, dt = float(params["P_x"]), float(params["t_final"]), float(params["dt"])
    metrics = _classify(I)
    if not metrics["positive_definite"]:
        why_pd = "the reading is not positive definite: no kinetic energy, no claim to evaluate"
        return _not_evaluable(metrics, tf, why_pd, why_pd, Row("positive definite", False, "yes"))
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            runs = {kind: _integrate(params, kind, dt, ctx) for kind in ("eqv", "rate")}
    except PartialRunError as exc:  # RK4 at the dissertation's step diverges for a stiff reading
        stiff = Px * dt / float(np.linalg.eigvalsh(I)[0])
        why = (
            f"RK4 at dt = {dt:g} s diverges for this reading (P_x dt / lambda_min = {stiff:.3g}; RK4 is stable "
            f"below ~2.8): {exc}"
        )
        metrics["diverges_at_dt"] = True
        return _not_evaluable(metrics, tf, why, "the reading is stiff at dt", Row("RK4 stable at dt", False, "yes"))
    metrics["diverges_at_dt"] = False
    metrics.update(_euler_measure(params, runs, ctx))
    out = runs_of(runs, ("T", "omega_norm", "effort"))
    rows = [
        Row("inertia eigenvalues", np.round(metrics["eigenvalues"], 4).tolist(), "lost (digits 5 7 4 3 4 5)"),
        Row("physical (triangle inequality)", metrics["physical"], "yes"),
        Row("residual T ratio rate/momentum", metrics["residual_T_ratio_rate_over_eqv"], "> 100"),
        Row("max |u| ratio", metrics["max_effort_ratio_eqv_over_rate"], 1.0),
        Row("|omega| momentum < rate after (s)", metrics["omega_eqv_below_rate_after_s"], 6.0),
        Row("rate-law T log-linear after (s)", metrics["rate_T_log_linear_after_s"], 2.0),
    ]
    return StudyResult(jsonable(metrics), _T35_REFERENCE, _euler_checks(metrics, params), out, rows)


#: Fig 3.11's panels, here drawn from Euler's equations (3.73) integrated with RK4 at 0.1 s.
FIGURES_EQV_RIGID_BODY_EULER: tuple[FigureSpec, ...] = (
    FigureSpec("3.11", "Rigid Body Stabilization (Euler's equations (3.73), RK4 at 0.1 s)", RIGID_BODY_PANELS),
)


register(
    Study(
        name="eqv-rigid-body-euler",
        quick={"t_final": 5.0, "late_from": 3.0},
        ref="3.6.3.2, Table 3.5, Fig 3.11 (Euler's equations)",
        summary="Table 3.5's claims for one reading of the lost inertia, on Euler's equations (3.73) with RK4 at 0.1 s",
        params=Params(),
        run=run_rigid_body_euler,
        figures=FIGURES_EQV_RIGID_BODY_EULER,
        requires=later_window("late_from"),
        param_kinds={"inertia": "matrix3"},  # every reading, definite or not: the study classifies them
    )
)
