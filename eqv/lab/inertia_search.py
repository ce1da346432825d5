"""The search for Table 3.5's lost inertia (3.6.3.2) and the coupling sweep of the chosen one.

The claims of 3.6.3.2 hang on an inertia the OCR lost, so ``eqv-rigid-body`` measures them for its chosen
inertia on MuJoCo and over physical inertias (:mod:`eqv.inertia`: positive principal moments meeting the
triangle inequality) integrated in batches of Euler's equations (3.73) with RK4 at the table's step: the
features the text states select the found set, the equal-effort rule (3.6.3) is applied to them
(:func:`eqv.tuning.match_gains`), and the near-diagonal claim is measured on diagonal inertias. A claim is
then reproduced only where every inertia agrees (:func:`searched_claim`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from eqv.inertia import euler_feedback_runs, physical_inertias
from eqv.lab.eqv_feedback import rigid_body_system, run_rigid
from eqv.lab.studies.registry import Check, claim
from eqv.metrics import first_crossing, log_rate, onset_of_linear_decay
from eqv.tuning import match_gain, match_gains

#: Where the search's claims and their readings are documented.
T35_EVIDENCE = "sweeps/table35-readings.json, docs/table-3.5-readings.md"

#: "Almost identically" read as: the two laws' kinetic energies within this factor at every instant (gains
#: matched by the equal-effort rule), fixed before any run.
NEAR_DIAGONAL_T_FACTOR = 2.0


#: The coupling sweep's entries up to this scaling of the off-diagonal terms count as near-diagonal.
NEAR_DIAGONAL_COUPLING = 0.1


def coupling_sweep(params: dict[str, Any]) -> list[dict[str, Any]]:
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
                "max_T_factor_between_laws": T_factor(r_c["T"], e_c["T"]),
            }
        )
    return sweep


def T_factor(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """exp(max_t |ln(T_a(t) / T_b(t))|): the largest factor between two runs' kinetic energies along the motion."""
    return float(np.exp(np.max(np.abs(np.log(T_a / T_b)), axis=-1)))


def nearest_diagonal(sweep: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The coupling sweep's most nearly diagonal entry and its most coupled one."""
    by = sorted(sweep, key=lambda d: d["coupling"])
    return by[0], by[-1]


def near_diagonal_search(params: dict[str, Any], chosen: np.ndarray) -> dict[str, np.ndarray]:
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
    gains, _, T_rate = search_matching(I, w0, e.effort.max(axis=1), e.T[:, -1], step)
    factor = np.full(len(I), math.nan)
    ok = np.isfinite(gains)
    if ok.any():
        factor[ok] = np.exp(np.max(np.abs(np.log(T_rate[ok] / e.T[ok])), axis=1))
    spread = np.linalg.eigvalsh(I)
    return {"factor": factor, "P_x_matched": gains, "moment_spread": spread[:, 2] / spread[:, 0]}


#: Bracket of the rate gain for the batched matching of the search (RK4 at 0.1 s stays stable for the
#: smallest principal moment 0.5: P_x dt / J_min <= 1.6 < 2.8).
SEARCH_RATE_GAINS = (0.1, 8.0)


def nan_if_none(x: float | None) -> float:
    """NaN for a measurement that is not there (None), else the float."""
    return math.nan if x is None else float(x)


def none_if_nan(x: float) -> float | None:
    """None for a measurement that is not there (NaN), else the float."""
    return None if not math.isfinite(x) else float(x)


def rigid_search(params: dict[str, Any], chosen: np.ndarray) -> dict[str, Any]:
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
    cross = np.array([nan_if_none(first_crossing(e.t, a, b)) for a, b in zip(w_e, w_r)])
    found = (ratio > 100) & (np.abs(cross / 6.0 - 1) <= 0.3)
    found[0] = False  # the chosen inertia is reported apart
    idx = np.concatenate([[0], np.nonzero(found)[0]])
    onset = np.array([onset_of_linear_decay(r.t, r.T[k], log_rate(r.t, r.T[k], late)) for k in idx])
    gains, matched_ratio, _ = search_matching(I[idx], w0, e.effort[idx].max(axis=1), e.T[idx, -1], step)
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


def search_matching(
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


def range_text(x: np.ndarray, f: str = ".3g") -> str:
    """The range ``min .. max`` of the finite entries of ``x`` (``"none"`` if there is none), for claim details."""
    x = x[np.isfinite(x)]
    return "none" if x.size == 0 else f"{x.min():{f}} .. {x.max():{f}}"


def searched_claim(
    name: str, chosen: tuple[bool | None, str], over: np.ndarray, detail: str, *, ref: str, why: str
) -> Check:
    """A claim that hangs on Table 3.5's lost inertia: its outcome for the chosen inertia and over the inertias
    of the search (``over``: one outcome each). Reproduced (not reproduced) only if every one of them and the
    chosen inertia agree; otherwise not evaluable, with the range of outcomes in the detail."""
    outcomes = {bool(chosen[0]) if chosen[0] is not None else None, *(bool(o) for o in over)}
    holds = outcomes.pop() if len(outcomes) == 1 and over.size else None
    text = f"chosen inertia: {chosen[1]}; {detail}: {int(np.sum(over))} of {over.size} meet it"
    return claim(name, holds, text, ref=ref, expected="not evaluable", why=why, evidence=T35_EVIDENCE)


def search_summary(s: dict[str, Any], params: dict[str, Any]) -> dict[str, Any]:
    """The metrics of a :func:`rigid_search`: how many inertias show each stated feature, and per found
    inertia its moments and measured outcomes."""
    fi = s["found_index"]
    return {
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


def near_diagonal_summary(nd: dict[str, np.ndarray]) -> dict[str, Any]:
    """The metrics of a :func:`near_diagonal_search` (run 0 apart: the sweep's inertia)."""
    return {
        "samples": len(nd["factor"]) - 1,
        "max_T_factor_range": [float(np.nanmin(nd["factor"][1:])), float(np.nanmax(nd["factor"][1:]))],
        "with_T_within_factor": int(np.sum(nd["factor"][1:] <= NEAR_DIAGONAL_T_FACTOR)),
        "matched": int(np.isfinite(nd["factor"][1:]).sum()),
        "batched_T_factor_nearest_sweep_inertia": float(nd["factor"][0]),
    }
