"""vscmg-null-1 ... vscmg-null-6: the VSCMG null motions (4.91) of 4.3.2, Figs 4.7-4.12, on MuJoCo.

Each study drives the gimbals (and, with a_RW = 1, the wheels) toward preferred values with no attitude
feedback (K = P = 0); the scenario (initial gimbal angles, weights, the compared CMG or RW null motion) is
:data:`eqv.lab.studies.chapter4.NULL_CASES`. Verifications: the commanded motion is in the null space of
[Q]; the hub rate stays within the bound of the terms the simplified [Q] ignores. Claims: the statements of
4.3.2 (:data:`eqv.lab.studies.chapter4_claims.NULL_CLAIMS`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, cast

import numpy as np

from controllers import vscmg as laws
from eqv.errors import InputError
from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.chapter4 import (
    GAMMA,
    GDOT,
    NULL_CASES,
    OMEGA_ROUNDOFF,
    US,
    WHEEL,
    TextRuns,
    common_params,
    pyramid_row,
    saturation_check,
)
from eqv.lab.studies.chapter4_batch import BATCH_OVER, batched
from eqv.lab.studies.chapter4_claims import NULL_CLAIMS, needs, text_claims
from eqv.lab.studies.chapter4_params import NullParams
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, param, register, runs_of
from eqv.metrics import energy_used
from eqv.vscmg.pyramid import reading
from viz.figures import FigureSpec, Panel, of_runs


def _run_metrics(
    res: dict[str, np.ndarray], p: dict[str, Any], Omega_f: np.ndarray, gamma_f: np.ndarray, I_inv_norm: float
) -> dict[str, Any]:
    """The metrics of one null-motion run (the VSCMG's or the compared CMG / RW run)."""
    H0 = res["H_N"][0]
    m = {
        "final_gamma_deg": np.degrees(res["gamma"][-1]).tolist(),
        "final_gamma_error_deg": float(np.degrees(np.max(np.abs(res["gamma"][-1] - gamma_f)))),
        "final_Omega_rad_s": res["Omega"][-1].tolist(),
        "final_Omega_error_rad_s": float(np.max(np.abs(res["Omega"][-1] - Omega_f))),
        "max_gimbal_rate_rad_s": float(np.max(np.abs(res["gamma_dot"]))),
        "max_wheel_torque_Nm": float(np.max(np.abs(res["u_s"]))),
        "max_hub_omega_rad_s": float(np.max(np.linalg.norm(res["omega"], axis=1))),
        "max_null_residual": float(np.max(res["null_residual"])),
        "max_model_torque_norm_Nm": float(np.max(np.linalg.norm(res["L_a"], axis=1))),
        "momentum_drift_rel": float(np.max(np.linalg.norm(res["H_N"] - H0, axis=1)) / max(np.linalg.norm(H0), 1e-12)),
        # hub-rate bound from momentum conservation, [I] omega = H_B - h_gimbal - h_spin: the null
        # motion of the simplified [Q] holds h_spin fixed only for the commanded rates (the servo lags)
        # and ignores the gimbal-frame momentum J_g gd g_g, so |omega| <= |[I]^-1| (|dh_gimbal| + |dh_spin|)
        "omega_bound_gimbal_term_rad_s": float(
            I_inv_norm * np.max(np.linalg.norm(res["h_gimbal"] - res["h_gimbal"][0], axis=1))
        ),
        "omega_bound_spin_drift_term_rad_s": float(
            I_inv_norm * np.max(np.linalg.norm(res["h_spin"] - res["h_spin"][0], axis=1))
        ),
        "max_hub_torque_Nm": float(np.max(np.linalg.norm(res["hub_torque"], axis=1))),
        "energy_used_J": energy_used(res["t"], res["work_rate_abs"]),
        "wheel_saturation": laws.wheel_speed_excursion(res["t"], res["Omega"], p["wheel_speed_limit"]),
    }
    m["omega_bound_rad_s"] = (
        m["omega_bound_gimbal_term_rad_s"] + m["omega_bound_spin_drift_term_rad_s"] + OMEGA_ROUNDOFF
    )
    return m


def _checks(m: dict[str, Any], R: text.Runs, p: dict[str, Any], case: int) -> list[Check]:
    v = m["vscmg"]
    return [
        Check(
            "commanded motion lies in the null space of [Q]",
            v["max_null_residual"] <= 1e-9,
            f"max |[Q] eta_dot| / (|[Q]| |eta_dot|) = {v['max_null_residual']:.2e} (bound 1e-9)",
        ),
        Check(
            "hub rate within the bound of the terms the simplified [Q] ignores",
            v["max_hub_omega_rad_s"] <= v["omega_bound_rad_s"],
            f"max |omega| = {v['max_hub_omega_rad_s']:.3e} rad/s <= |[I]^-1| (max|d h_gimbal| + max|d h_spin|) = "
            f"{v['omega_bound_gimbal_term_rad_s']:.3e} + {v['omega_bound_spin_drift_term_rad_s']:.3e} rad/s",
        ),
        *text_claims(NULL_CLAIMS[case], R, p["pyramid"]),
        saturation_check("VSCMG null motion", v["wheel_saturation"]),
    ]


def _rows(m: dict[str, Any], p: dict[str, Any], spec: dict[str, Any], Omega_f: np.ndarray) -> list[Row]:
    v = m["vscmg"]
    rows = [
        pyramid_row(m["pyramid"]),
        Row(
            "final gamma (deg) VSCMG",
            str(np.round(v["final_gamma_deg"], 2).tolist()),
            str(p["gamma_f_deg"]) if p["a_CMG"] else "free (a_CMG = 0)",
            spec["claim"],
        ),
        Row(
            "final Omega (rad/s) VSCMG",
            str(np.round(v["final_Omega_rad_s"], 3).tolist()),
            str(np.round(Omega_f, 3).tolist()) if p["a_RW"] else "free (a_RW = 0)",
        ),
        Row("max RW motor torque u_s (N m) VSCMG", f"{v['max_wheel_torque_Nm']:.3g}", "CMG RW feedback level"),
        Row("max hub |omega| (rad/s)", f"{v['max_hub_omega_rad_s']:.2e}", "0 (no torque on the hub)"),
    ]
    if spec["compare"]:
        o = spec["compare"]
        rows.append(Row(f"final gamma (deg) {o.upper()}", str(np.round(m[o]["final_gamma_deg"], 2).tolist()), None))
        rows.append(Row(f"final Omega (rad/s) {o.upper()}", str(np.round(m[o]["final_Omega_rad_s"], 3).tolist()), None))
    return rows


def _check(p: dict[str, Any]) -> None:
    """The null-motion switches a_RW, a_CMG of (4.91): 0 or 1."""
    for key in ("a_RW", "a_CMG"):
        if p[key] not in (0, 1):
            raise InputError(f"parameter {key} must be 0 or 1, got {p[key]!r}")


def _null_runs(case: int) -> list[str]:
    """The recorded runs ``vscmg-null-<case>`` and its statements need (:meth:`TextRuns.get`'s names)."""
    compare = NULL_CASES[case]["compare"]
    own = {f"null{case}"} | ({f"null{case}_{compare}"} if compare else set())
    return sorted(set(needs(NULL_CLAIMS[case])) | own)


def null_result(case: int) -> Callable[[TextRuns, dict[str, Any]], StudyResult]:
    """The result of ``vscmg-null-<case>`` from its runs in a :class:`TextRuns` and its checked parameters."""
    spec = NULL_CASES[case]

    def result(tr: TextRuns, p: dict[str, Any]) -> StudyResult:
        Omega_f, gamma_f = tr.targets(f"null{case}")
        results = {"vscmg": tr.get(f"null{case}", "vscmg")}
        if spec["compare"]:
            results[spec["compare"]] = tr.get(f"null{case}_{spec['compare']}", spec["compare"])
        R = tr.bundle(_null_runs(case))
        I_inv_norm = float(np.linalg.norm(np.linalg.inv(np.asarray(tr.plant.params.I_s)), 2))
        m: dict[str, Any] = {"pyramid": reading(p["pyramid"]).name}
        for label, res in results.items():
            m[label] = _run_metrics(res, p, Omega_f, gamma_f, I_inv_norm)
        return StudyResult(
            metrics=m,
            reference={"claim": spec["claim"], "figure": spec["figure"]},
            checks=_checks(m, R, p, case),
            runs=runs_of(results),
            rows=_rows(m, p, spec, Omega_f),
            main="vscmg",
        )

    return result


def run_null(case: int) -> Callable[[dict[str, Any], Context], StudyResult]:
    """The run of ``vscmg-null-<case>``."""
    result = null_result(case)

    def run(params: dict[str, Any], ctx: Context) -> StudyResult:
        p = common_params(params)
        _check(p)
        return result(TextRuns(p["pyramid"], ctx, own=(f"vscmg-null-{case}", p)), p)

    return run


FIGURES_VSCMG_NULL_1: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.7",
        "VSCMG Null Motion Simulation No. 1",
        (GAMMA, Panel("determinant delta", of_runs("delta", "vscmg", "cmg"), "delta")),
    ),
)
FIGURES_VSCMG_NULL_2: tuple[FigureSpec, ...] = (
    FigureSpec("4.8", "VSCMG Null Motion Simulation No. 2", (GAMMA, GDOT, WHEEL, US)),
)
FIGURES_VSCMG_NULL_3: tuple[FigureSpec, ...] = (
    FigureSpec("4.9", "VSCMG Null Motion Simulation No. 3", (GAMMA, WHEEL, US)),
)
FIGURES_VSCMG_NULL_4: tuple[FigureSpec, ...] = (
    FigureSpec("4.10", "VSCMG Null Motion Simulation No. 4", (GAMMA, GDOT, WHEEL, US)),
)
FIGURES_VSCMG_NULL_5: tuple[FigureSpec, ...] = (
    FigureSpec("4.11", "VSCMG Null Motion Simulation No. 5", (GAMMA, WHEEL)),
)
FIGURES_VSCMG_NULL_6: tuple[FigureSpec, ...] = (
    FigureSpec("4.12", "VSCMG Null Motion Simulation No. 6", (GAMMA, GDOT, WHEEL, US)),
)
NULL_FIGURES = {
    1: FIGURES_VSCMG_NULL_1,
    2: FIGURES_VSCMG_NULL_2,
    3: FIGURES_VSCMG_NULL_3,
    4: FIGURES_VSCMG_NULL_4,
    5: FIGURES_VSCMG_NULL_5,
    6: FIGURES_VSCMG_NULL_6,
}


def case_params(case: int) -> NullParams:
    """vscmg-null-<case>'s parameters: :class:`NullParams` with the case's start, weights, targets and run of
    :data:`~eqv.lab.studies.chapter4.NULL_CASES` (the dissertation's value where the text gives it)."""
    spec, base = NULL_CASES[case], {f.name: f for f in dataclasses.fields(NullParams)}
    keys = ("gamma0_deg", "Omega_f_factor", "a_RW", "a_CMG", "t_final")
    stated = {k: spec[k] if k in spec["stated"] else None for k in keys}
    fields = [(k, base[k].type, param(spec[k], base[k].metadata["doc"], dissertation=stated[k])) for k in keys]
    cls = dataclasses.make_dataclass(f"Null{case}Params", fields, bases=(NullParams,), frozen=True)
    return cast(NullParams, cls())


for _case, _spec in NULL_CASES.items():
    register(
        Study(
            name=f"vscmg-null-{_case}",
            # s on the 2-core development machine (scheduling only); 2, 4, 6 also run 4.3.1's CMG maneuver
            cost={1: 1.0, 2: 3.0, 3: 1.0, 4: 4.0, 5: 1.0, 6: 3.0}[_case],
            quick={"t_final": 4.0},
            ref=f"4.3.2, Fig {_spec['figure']}",
            summary=f"VSCMG null motion (4.91) no. {_case}: {_spec['claim']}",
            params=case_params(_case),
            run=run_null(_case),
            run_batch=batched(f"vscmg-null-{_case}", _null_runs(_case), null_result(_case), _check),
            batch_over=BATCH_OVER,
            figures=NULL_FIGURES[_case],
        )
    )
