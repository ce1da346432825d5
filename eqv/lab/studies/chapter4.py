"""Chapter IV studies: VSCMG steering, null motion and the classical CMG baseline (4.3) on MuJoCo.

Every run drives the MuJoCo spacecraft ``spacecraft_vscmg`` (hub free joint, four gimbals, four
wheels, Table 4.1) through its joint motors with a law of :mod:`eqv.vscmg.closed_loop`: wheel
accelerations ``Omega_dot`` and either gimbal accelerations (acceleration law (4.83)) or gimbal rates
(velocity laws (4.69), (4.92), null motions (4.91)) realised by a gimbal-rate servo; the motor torques
come from :meth:`eqv.vscmg.SpacecraftVSCMG.mixed_dynamics` (MuJoCo's M and bias, = (4.26)/(4.29)).

``vscmg-velocity`` also integrates the dissertation's own velocity-level simulation of 4.3.1
(:mod:`eqv.vscmg.velocity_level`: (4.38) with the transverse and gimbal inertias neglected, gimbal
rates and wheel accelerations imposed, fixed-step RK4 on the same grid), so the two can be compared.

This module holds the studies' parameters, builds the laws' gains from them, runs and measures;
the physics, the laws and the runners are in :mod:`eqv.vscmg`. The studies' claims are the statements of
4.3.1-4.3.2 of :mod:`eqv.lab.studies.chapter4_text`, measured on the runs that show them
(:class:`TextRuns`: a study makes the other scenarios' runs a statement compares with, e.g. null-3 against
null-2, or the null motions' RW torques against the CMG run of 4.3.1). The pyramid is a reading of
:mod:`eqv.vscmg.pyramid` (Fig 4.3 is missing); the default is the one ``vscmg-pyramid-score`` favours. The recorded ``work_rate_abs`` is the
absolute work rate (4.96) (:func:`controllers.vscmg.absolute_work_rate`).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from controllers import vscmg as laws
from eqv.errors import InputError
from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.registry import (
    REGISTRY,
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim,
    later_window,
    limit,
    register,
)
from eqv.metrics import energy_used, settle_time
from eqv.vscmg import (
    Law,
    Plant,
    acceleration_law,
    cmg_law,
    make_plant,
    null_law,
    run_mujoco,
    run_velocity_level,
    start_state,
    total_inertia,
    velocity_law,
)
from eqv.vscmg.pyramid import reading
from viz.figures import FigureSpec, Panel

# ----------------------------------------------------------------------------- parameters
TABLE_4_1: dict[str, Any] = {
    "sigma0": [0.414, 0.3, 0.2],
    "omega0": [0.01, 0.05, -0.01],
    "gamma0_deg": [0.0, 0.0, 90.0, -90.0],
    "gamma_dot0": [0.0, 0.0, 0.0, 0.0],
    "Omega0": 14.4,
    "P": [13.13, 13.04, 15.08],
    "K": 1.70,
    "K_gd": 1.0,
    "Ws0": 2.0,
    "Wg": 1.0,
    "mu": 1e-9,
}

#: Numerical settings shared by the chapter's runs (not the dissertation's; chosen and checked here).
NUMERICS: dict[str, Any] = {
    "dt": 0.05,  # RK4 step (s); vs dt = 0.01 over 30 s of vscmg-velocity: |d sigma| 2e-7, |d gamma| 1e-4 rad, |d Omega| 3e-4 rad/s
    "record_every": 2,  # one row per 0.1 s
    "servo_gain": 20.0,  # gimbal-rate servo bandwidth (1/s); k dt = 1, inside RK4's stability region (2.78)
    "h_bar": 1.0,  # 1: dimensional delta (4.70) and O (4.73), as in Fig 4.4
    "wheel_speed_limit": 30.0,  # rad/s, |Omega_i| above it is reported as saturation (never clipped)
    "delta_tol": 1e-3,  # "delta near 0": delta / (J_s Omega0)^6 below this
    # Fig 4.3 (the pyramid) is missing from the text: the reading of eqv.vscmg.pyramid that scores best
    # against the statements of 4.3.1-4.3.2 (vscmg-pyramid-score, docs/pyramid.md)
    "pyramid": "axis-lh-++++",
}

#: Round-off floor (rad/s) added to the null-motion hub-rate bound (the symmetric null-1 keeps |omega| ~ 1e-17).
OMEGA_ROUNDOFF = 1e-12

CMG_BASELINE: dict[str, Any] = {"alpha0": 0.01, "O0": 0.01, "dP0": 0.1}


# ----------------------------------------------------------------------------- model, laws and runs from the params
def pyramid_model_params(pyramid: str) -> dict[str, Any]:
    """Builder parameters of a pyramid reading (:func:`eqv.vscmg.pyramid.reading`: a name or an alias)."""
    return reading(pyramid).model_params()


def _velocity_law(plant: Plant, p: dict[str, Any]) -> Law:
    return velocity_law(plant.params, K=p["K"], P=p["P"], Ws0=p["Ws0"], Wg=p["Wg"], mu=p["mu"], h_bar=p["h_bar"])


def _acceleration_law(plant: Plant, p: dict[str, Any]) -> Law:
    return acceleration_law(
        plant.params, K=p["K"], P=p["P"], K_gd=p["K_gd"], Ws0=p["Ws0"], Wg=p["Wg"], mu=p["mu"], h_bar=p["h_bar"]
    )


def _cmg_law(plant: Plant, p: dict[str, Any]) -> Law:
    return cmg_law(plant.params, K=p["K"], P=p["P"], alpha0=p["alpha0"], O0=p["O0"], dP0=p["dP0"], h_bar=p["h_bar"])


def _null_law(plant: Plant, p: dict[str, Any], Omega_f: np.ndarray, gamma_f: np.ndarray, kind: str) -> Law:
    return null_law(
        plant.params,
        kind=kind,
        Omega_f=Omega_f,
        gamma_f=gamma_f,
        Ws=p["Ws"],
        Wg=p["Wg"],
        k_e=p["k_e"],
        a_RW=p["a_RW"],
        a_CMG=p["a_CMG"],
        alpha0=p["alpha0"],
        h_bar=p["h_bar"],
    )


def _start(
    plant: Plant, law: Law, p: dict[str, Any], gamma0: np.ndarray, Omega0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    return start_state(plant, law, sigma0=p["sigma0"], omega0=p["omega0"], gamma0=gamma0, Omega0=Omega0)


def _run(
    plant: Plant, law: Law, q0: np.ndarray, v0: np.ndarray, p: dict[str, Any], ctx: Context, label: str | None
) -> dict[str, np.ndarray]:
    """Run ``law`` on MuJoCo; ``label`` names the live recording (None: no sinks, the run is not streamed)."""
    return run_mujoco(
        plant,
        law,
        q0,
        v0,
        t_final=p["t_final"],
        dt=p["dt"],
        record_every=p["record_every"],
        servo_gain=p["servo_gain"],
        sinks=ctx.sinks_for(label) if label is not None else (),
        progress=ctx.progress and label is not None,
        label=label or "aux",
    )


# ----------------------------------------------------------------------------- metrics helpers


def _rel_diff(a: np.ndarray, b: np.ndarray, floor: float = 1e-300) -> np.ndarray:
    return np.linalg.norm(a - b, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), floor)


def _prefixed(arrays: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {f"{prefix}{k}": v for k, v in arrays.items()}


def _saturation_check(name: str, rep: dict[str, Any]) -> Check:
    if rep["saturated"]:
        detail = (
            f"SATURATION: wheel(s) {rep['wheels_over']} exceeded |Omega| <= {rep['limit']:g} rad/s from "
            f"t = {rep['first_time']:.2f} s for {rep['time_over_limit']:.2f} s (max {rep['max_abs_Omega']:.3f}); "
            "not clipped"
        )
    else:
        detail = f"max |Omega| = {rep['max_abs_Omega']:.3f} rad/s <= limit {rep['limit']:g}"
    return limit(f"{name}: wheel speeds within the limit", not rep["saturated"], detail)


def _common(params: dict[str, Any]) -> dict[str, Any]:
    p = dict(params)
    for key in ("t_final", "dt", "servo_gain", "h_bar", "wheel_speed_limit"):
        if not (isinstance(p[key], (int, float)) and math.isfinite(p[key]) and p[key] > 0):
            raise InputError(f"parameter {key} must be a positive number, got {p[key]!r}")
    return p


# ----------------------------------------------------------------------------- the runs of the text's statements
#: The 4.3.1 studies share Table 4.1's parameters (and so their runs).
_SECTION_431 = ("vscmg-velocity", "vscmg-acceleration")


def _scenario_study(run: str) -> str:
    """The study whose parameters a run of :class:`eqv.lab.studies.chapter4_text.Runs` uses."""
    if run in ("vel", "cmg"):
        return "vscmg-velocity"
    if run == "acc":
        return "vscmg-acceleration"
    return f"vscmg-null-{run[4]}"


def _lyapunov(plant: Plant, p: dict[str, Any], r: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The regulator's Lyapunov function V (4.58) with the total inertia (4.36) and its design rate
    ``-omega^T [P] omega`` (4.49) along a recorded run."""
    s, w = r["sigma"], r["omega"]
    I_tot = total_inertia(plant.params, r["gamma"])
    V = 0.5 * np.einsum("ti,tij,tj->t", w, I_tot, w) + 2 * float(p["K"]) * np.log1p(np.sum(s * s, axis=1))
    return {"V": V, "Vdot_design": -np.sum(np.asarray(p["P"], float) * w * w, axis=1)}


class TextRuns:
    """The runs of one pyramid reading that the statements of :mod:`~eqv.lab.studies.chapter4_text` are
    measured on, made on demand and kept.

    Parameters
    ----------
    pyramid : str
        A reading of :mod:`eqv.vscmg.pyramid`.
    ctx : Context
    own : (study name, params), optional
        The calling study and its parameters: its own runs (a 4.3.1 study: all of 4.3.1's) use them; the
        others use their study's registered parameters with this pyramid.
    t_final_scale : float
        Shortens the runs of the registered parameters (their ``t_final`` times this; 1: as registered).
    """

    def __init__(
        self, pyramid: str, ctx: Context, own: tuple[str, dict[str, Any]] | None = None, *, t_final_scale: float = 1.0
    ) -> None:
        self.pyramid, self.ctx, self.own, self.scale = pyramid, ctx, own, float(t_final_scale)
        self.plant = make_plant(pyramid_model_params(pyramid))
        self.done: dict[str, dict[str, np.ndarray]] = {}

    def params(self, study: str) -> dict[str, Any]:
        """The parameters a run of ``study``'s scenario uses."""
        if self.own is not None:
            name, p = self.own
            if study == name or (study in _SECTION_431 and name in _SECTION_431):
                return p
        p = REGISTRY[study].params
        return _common({**p, "pyramid": self.pyramid, "t_final": self.scale * float(p["t_final"])})

    def targets(self, run: str) -> tuple[np.ndarray, np.ndarray]:
        """Preferred wheel speeds (rad/s) and gimbal angles (rad) of a null-motion run."""
        p = self.params(_scenario_study(run))
        n = self.plant.params.N
        return np.full(n, float(p["Omega0"])) * float(p["Omega_f_factor"]), np.radians(
            np.asarray(p["gamma_f_deg"], float)
        )

    def get(self, run: str, label: str | None = None) -> dict[str, np.ndarray]:
        """The recorded run ``run`` (``vel``, ``cmg``, ``acc``, ``null<k>``, ``null<k>_cmg``, ``null6_rw``);
        ``label`` names its live recording (None: not streamed)."""
        if run not in self.done:
            self.done[run] = self._make(run, label)
        return self.done[run]

    def _make(self, run: str, label: str | None) -> dict[str, np.ndarray]:
        plant = self.plant
        p = self.params(_scenario_study(run))
        n = plant.params.N
        gamma0 = np.radians(np.asarray(p["gamma0_deg"], float))
        Omega0 = np.full(n, float(p["Omega0"]))
        if run == "acc":
            law = _acceleration_law(plant, p)
            q0, v0 = plant.sc.state_to_mujoco(
                np.asarray(p["sigma0"], float),
                np.asarray(p["omega0"], float),
                gamma0,
                np.asarray(p["gamma_dot0"], float),
                Omega0,
            )
        else:
            if run == "vel":
                law = _velocity_law(plant, p)
            elif run == "cmg":
                law = _cmg_law(plant, p)
            else:
                kind = run.split("_")[1] if "_" in run else "vscmg"
                law = _null_law(plant, p, *self.targets(run), kind)
            q0, v0 = _start(plant, law, p, gamma0, Omega0)
        r = _run(plant, law, q0, v0, p, self.ctx, label)
        if run in ("vel", "acc"):
            r.update(_lyapunov(plant, p, r))
        return r

    def bundle(self, runs: tuple[str, ...] | list[str]) -> text.Runs:
        """A :class:`~eqv.lab.studies.chapter4_text.Runs` of ``runs`` (made now if needed) with every scenario's
        angles and targets."""
        base = self.own[1] if self.own is not None else self.params("vscmg-velocity")
        R = text.Runs(
            params=self.plant.params,
            Omega0=float(base["Omega0"]),
            delta_tol=float(base["delta_tol"]),
            h_bar=float(base["h_bar"]),
            runs={k: self.get(k) for k in runs},
        )
        R.gamma0["vel"] = np.radians(np.asarray(self.params("vscmg-velocity")["gamma0_deg"], float))
        for k in NULL_CASES:
            key = f"null{k}"
            R.gamma0[key] = np.radians(np.asarray(self.params(f"vscmg-null-{k}")["gamma0_deg"], float))
            R.Omega_f[key], R.gamma_f[key] = self.targets(key)
        return R


# ----------------------------------------------------------------------------- claims: the text's statements
#: The statements of chapter4_text each study declares as its claims.
VELOCITY_CLAIMS = (
    "delta-zero-at-gamma0",
    "vscmg-delta-zero-until-18s",
    "rw-mode-twice",
    "wheels-constant-away",
    "cmg-delta-zero-from-5s",
    "cmg-O-zero-vscmg-O-not",
    "cmg-rates-zero-after-6s",
    "cmg-approaches-slowly",
    "vscmg-decays-as-designed",
    "cmg-torque-short",
    "vscmg-torque-equals-Lr",
)
ACCELERATION_CLAIMS = (
    "acc-rates-differ-initially",
    "acc-approaches-vel",
    "rw-energy-large-near-singular",
    "energy-comparable-to-cmg-away",
)
NULL_CLAIMS: dict[int, tuple[str, ...]] = {
    1: ("momentum-zero-null-1", "null-1-delta-zero-11s", "null-1-reaches", "null-1-identical-to-cmg"),
    2: (
        "momentum-nonzero-null-2",
        "null-2-close-cmg-short",
        "null-2-rates-small",
        "null-2-wheels-minimal",
        "null-2-torques-cmg-level",
    ),
    3: ("null-3-close-not-as-close", "null-3-wheels-return", "null-3-torques-same-order"),
    4: (
        "null-4-close-cmg-not",
        "null-4-rates-small",
        "null-4-wheels-more",
        "null-4-wheels-effective",
        "null-4-torques-cmg-level",
    ),
    5: ("momentum-change-null-5", "null-5-stall-far", "null-5-wheels-close"),
    6: (
        "null-6-reversed-60s",
        "null-6-rw-cannot",
        "null-6-end-angles",
        "null-6-rates-feasible",
        "null-6-torques-stronger",
    ),
}

#: Why a statement is not reproduced under the default pyramid (measured: vscmg-pyramid-score, docs/pyramid.md).
NOT_REPRODUCED: dict[str, str] = {
    "cmg-rates-zero-after-6s": "the CMG's gimbal rates stay below 0.03 rad/s (1 % of their 2.9 rad/s peak) from 6 to "
    "20 s and below 0.12 rad/s to 100 s, as the text says, but the SRSL with the variable [P] (4.94)-(4.95) makes "
    "bursts of up to 0.31 rad/s at 100-200 s of the 500 s run (alpha0 = 0.01; the text gives no alpha0 and no time "
    "axis for Fig 4.5)",
    "vscmg-torque-equals-Lr": "on MuJoCo the gimbal rates are the servo's (k = 20/s), which lag the commanded ones: "
    "the realised [D0] Omega_dot + [D1] gammadot is off L_r by 4.5 % of max |L_r| (2.3 % with k = 40/s, 0.95 % with "
    "k = 100/s and dt = 0.01 s); the text's velocity-level simulation imposes the rates, where L_a = L_r is the "
    "identity of the weighted pseudo-inverse (a verification here)",
    "energy-comparable-to-cmg-away": "mu delta < 1e-7 keeps W_s = W_s0 = 2 (4.72), so the RW modes keep working away "
    "from the singularity: from 16.6 to 100 s the acceleration law uses 9.7 J (9.6 J in the wheels) against the "
    "CMG's 0.30 J (32x); over 16.6-500 s the trapped CMG's gimbal bursts at 100-200 s (40 J) make the ratio 0.23",
    "null-4-close-cmg-not": "from gamma = (0, 0, 0, 20) deg with a_RW = 0 the VSCMG's gimbals end 12.2 deg from the "
    "target at 60 s (9.8 deg at 100 s, 8.7 deg at 200 s; the CMG 50.2 deg): closer than the CMG, as the text says, "
    "but not 'very close' (< 5 deg); the cause is not identified",
}


def _needs(keys: tuple[str, ...]) -> list[str]:
    return sorted({k for key in keys for k in text.statement(key).needs})


def text_claims(keys: tuple[str, ...], R: text.Runs, pyramid: str) -> list[Check]:
    """The claims of the statements ``keys`` measured on ``R``; under the default pyramid a statement of
    :data:`NOT_REPRODUCED` is declared ``not reproduced`` with its reason."""
    out = []
    for key in keys:
        st = text.statement(key)
        res = text.evaluate(st, R)
        holds, detail = (None, f"not evaluable: needs runs {st.needs}") if res is None else res
        why = NOT_REPRODUCED.get(key, "") if reading(pyramid) == reading(NUMERICS["pyramid"]) else ""
        out.append(
            claim(
                f'"{st.quote}"',
                holds,
                f"{detail} [criterion: {st.criterion}]",
                ref=st.ref,
                expected="not reproduced" if why else "reproduced",
                why=why,
                evidence="docs/pyramid.md" if why else "",
            )
        )
    return out


# ----------------------------------------------------------------------------- vscmg-velocity
def run_velocity(params: dict[str, Any], ctx: Context) -> StudyResult:
    p = _common(params)
    tr = TextRuns(p["pyramid"], ctx, own=("vscmg-velocity", p))
    plant = tr.plant
    n = plant.params.N
    gamma0 = np.radians(np.asarray(p["gamma0_deg"], float))
    Omega0 = np.full(n, float(p["Omega0"]))
    # MuJoCo runs of the velocity law (through the gimbal-rate servo, gimbal rates start at the law's) and
    # of the CMG law; the velocity-level simulation of the dissertation
    mj, cm = tr.get("vel", "vscmg"), tr.get("cmg", "cmg")
    R = tr.bundle(_needs(VELOCITY_CLAIMS))
    delta_scale = R.delta_scale
    ideal = run_velocity_level(
        plant.params,
        _velocity_law(plant, p),
        sigma0=p["sigma0"],
        omega0=p["omega0"],
        gamma0=gamma0,
        Omega0=Omega0,
        t_final=p["t_final"],
        dt=p["dt"],
        record_every=p["record_every"],
        K=p["K"],
        P=p["P"],
        label="ideal",
    )

    t = mj["t"]
    m: dict[str, Any] = {}
    for name, r in (("vscmg", mj), ("ideal", ideal), ("cmg", cm)):
        sn = np.linalg.norm(r["sigma"], axis=1)
        m[name] = {
            "final_sigma_norm": float(sn[-1]),
            "final_omega_norm_rad_s": float(np.linalg.norm(r["omega"][-1])),
            "settle_time_sigma_1e-2_s": settle_time(r["t"], sn, 1e-2),
            "settle_time_sigma_1e-3_s": settle_time(r["t"], sn, 1e-3),
            "max_abs_Lr_minus_La_Nm": float(np.max(np.linalg.norm(r["L_r"] - r["L_a"], axis=1))),
            "max_rel_Lr_minus_La": float(np.max(_rel_diff(r["L_a"], r["L_r"], 1e-12))),
            "delta_near_zero_intervals_s": text.rounded_intervals(r["t"], r["delta"] / delta_scale < p["delta_tol"]),
            "max_wheel_speed_excursion_rad_s": float(np.max(np.abs(r["Omega"] - Omega0))),
            "final_Omega_rad_s": r["Omega"][-1].tolist(),
            "energy_used_J": energy_used(r["t"], r["work_rate_abs"]),
            "max_work_rate_W": float(np.max(r["work_rate_abs"])),
            "max_gimbal_rate_rad_s": float(np.max(np.abs(r["gamma_dot"]))),
            "max_wheel_torque_Nm": float(np.max(np.abs(r["u_s"]))),
            "wheel_saturation": laws.wheel_speed_excursion(r["t"], r["Omega"], p["wheel_speed_limit"]),
        }
    # CMG: episodes where it cannot deliver the required torque (|L_r - L_a| > 10 % |L_r|)
    cm_gap = _rel_diff(cm["L_a"], cm["L_r"], 1e-12)
    m["cmg"]["torque_shortfall_intervals_s"] = text.rounded_intervals(cm["t"], cm_gap > 0.1)
    m["cmg"]["longest_torque_shortfall_s"] = max(
        (b - a for a, b in m["cmg"]["torque_shortfall_intervals_s"]), default=0.0
    )
    # VSCMG on MuJoCo: the torque realised with the servo's gimbal rates, and the torque on the hub, vs L_r
    peak = float(np.max(np.linalg.norm(mj["L_r"], axis=1)))
    m["vscmg"]["max_Lr_Nm"] = peak
    m["vscmg"]["max_abs_La_realised_minus_Lr_Nm"] = float(np.max(np.linalg.norm(mj["L_a_actual"] - mj["L_r"], axis=1)))
    m["vscmg"]["max_abs_hub_torque_plus_Lr_Nm"] = float(np.max(np.linalg.norm(mj["hub_torque"] + mj["L_r"], axis=1)))
    m["vscmg"]["lyapunov_balance_error"] = text.lyapunov_balance(mj)
    # RW mode: share of the wheel-speed activity spent while delta is near zero
    near = mj["delta"] / delta_scale < p["delta_tol"]
    act = np.sum(np.abs(mj["Omega_dot"]), axis=1)
    dtr = np.diff(t, append=t[-1])
    total_act = float(np.sum(act * dtr))
    m["vscmg"]["rw_activity_share_near_singular"] = (
        float(np.sum((act * dtr)[near]) / total_act) if total_act > 0 else 0.0
    )
    m["vscmg"]["wheel_speed_change_away_from_singular_rad_s"] = float(np.sum((act * dtr)[~near]))
    m["vscmg"]["wheel_speed_change_near_singular_rad_s"] = float(np.sum((act * dtr)[near]))
    m["vscmg"]["max_wheel_speed_deviation_after_last_singular_rad_s"] = _after_last(t, near, mj["Omega"])
    # ideal velocity-level simulation vs MuJoCo
    m["ideal_vs_mujoco"] = {
        "max_sigma_diff": float(np.max(np.linalg.norm(ideal["sigma"] - mj["sigma"], axis=1))),
        "max_omega_diff_rad_s": float(np.max(np.linalg.norm(ideal["omega"] - mj["omega"], axis=1))),
        "max_gamma_diff_deg": float(np.degrees(np.max(np.abs(ideal["gamma"] - mj["gamma"])))),
        "max_Omega_diff_rad_s": float(np.max(np.abs(ideal["Omega"] - mj["Omega"]))),
        "max_gamma_dot_servo_lag_rad_s": float(np.max(np.abs(mj["gamma_dot_cmd"] - mj["gamma_dot"]))),
    }
    m["ideal"]["lyapunov_balance_error"] = text.lyapunov_balance(ideal)
    for name, r in (("vscmg", mj), ("cmg", cm)):
        H = r["H_N"]
        m[name]["momentum_drift_rel"] = float(np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]))
    m["delta_scale_Nms6"] = delta_scale
    m["delta_at_t0_Nms6"] = float(mj["delta"][0])
    m["pyramid"] = reading(p["pyramid"]).name
    m["mujoco_params"] = {
        "J_s": plant.params.J_s.tolist(),
        "J_t": plant.params.J_t.tolist(),
        "J_g": plant.params.J_g.tolist(),
    }

    ref = {
        "vscmg_always_produces_Lr": True,
        "rw_mode_engagements": 2,
        "delta_zero_at_t0": True,
        "delta_nonzero_after_s": 18.0,
        "cmg_delta_zero_after_s": 5.0,
        "cmg_gimbals_stall_after_s": 6.0,
        "maneuver_s": 500.0,
    }
    checks = [
        Check(
            "weighted pseudo-inverse: the commanded [D0] Omega_dot + [D1] gammadot_cmd equals L_r (4.69)",
            m["vscmg"]["max_rel_Lr_minus_La"] <= 1e-9 and m["ideal"]["max_rel_Lr_minus_La"] <= 1e-9,
            f"max |L_a - L_r| / |L_r| = {m['vscmg']['max_rel_Lr_minus_La']:.2e} (MuJoCo commands), "
            f"{m['ideal']['max_rel_Lr_minus_La']:.2e} (velocity-level model) (bound 1e-9): an identity of the "
            "weighted pseudo-inverse, it proves our algebra",
        ),
        Check(
            "velocity-level model: V - V(0) = int -omega^T P omega dt (4.49)",
            m["ideal"]["lyapunov_balance_error"] <= 1e-4,
            f"max |V - V(0) - int Vdot_design dt| = {m['ideal']['lyapunov_balance_error']:.2e} V(0) (bound 1e-4: "
            "trapezoid on the 0.1 s record)",
        ),
        *text_claims(VELOCITY_CLAIMS, R, p["pyramid"]),
        _saturation_check("VSCMG", m["vscmg"]["wheel_saturation"]),
    ]
    v, c = m["vscmg"], m["cmg"]
    rows = [
        Row("pyramid reading", m["pyramid"], "Fig 4.3 missing", "docs/pyramid.md"),
        Row(
            "final |sigma| VSCMG / CMG",
            f"{v['final_sigma_norm']:.2e} / {c['final_sigma_norm']:.2e}",
            "VSCMG decays as designed; CMG slow",
        ),
        Row(
            "max |L_a - L_r| VSCMG realised / CMG (N m)",
            f"{v['max_abs_La_realised_minus_Lr_Nm']:.3g} / {c['max_abs_Lr_minus_La_Nm']:.3g}",
            "0 / several segments",
            f"max |L_r| = {peak:.3g} N m",
        ),
        Row("delta ~ 0 intervals, VSCMG (s)", str(v["delta_near_zero_intervals_s"][:4]), "0-~18 s, twice"),
        Row("delta ~ 0 intervals, CMG (s)", str(c["delta_near_zero_intervals_s"][:4]), "from 5 s on"),
        Row(
            "delta(0) ((N m s)^6)", f"{m['delta_at_t0_Nms6']:.2e}", "0", f"(J_s Omega0)^6 = {delta_scale:.3g} (N m s)^6"
        ),
        Row("wheel speed excursion (rad/s)", f"{v['max_wheel_speed_excursion_rad_s']:.3g}", "RW mode used twice"),
        Row(
            "max RW motor torque VSCMG / CMG (N m)",
            f"{v['max_wheel_torque_Nm']:.3g} / {c['max_wheel_torque_Nm']:.3g}",
            None,
        ),
        Row("energy used VSCMG / CMG (J)", f"{v['energy_used_J']:.3g} / {c['energy_used_J']:.3g}", None),
        Row(
            "ideal vs MuJoCo max |d sigma|",
            f"{m['ideal_vs_mujoco']['max_sigma_diff']:.2e}",
            None,
            "velocity-level model neglects J_t, J_g and the servo lag",
        ),
    ]
    traj = {**{k: v_ for k, v_ in mj.items()}, **_prefixed(ideal, "ideal_"), **_prefixed(cm, "cmg_")}
    return StudyResult(metrics=m, reference=ref, checks=checks, trajectory=traj, rows=rows)


def _after_last(t: np.ndarray, near: np.ndarray, Omega: np.ndarray) -> float:
    idx = np.flatnonzero(near)
    start = 0 if idx.size == 0 else min(idx[-1] + 1, len(t) - 1)
    return float(np.max(np.abs(Omega[start:] - Omega[start])))


# ----------------------------------------------------------------------------- vscmg-acceleration
def run_acceleration(params: dict[str, Any], ctx: Context) -> StudyResult:
    p = _common(params)
    tr = TextRuns(p["pyramid"], ctx, own=("vscmg-acceleration", p))
    acc, vel, cm = tr.get("acc", "vscmg_acc"), tr.get("vel", "vscmg_vel"), tr.get("cmg", "cmg")
    R = tr.bundle(_needs(ACCELERATION_CLAIMS))
    t = acc["t"]
    err = np.abs(acc["gamma_dot"] - acc["gamma_dot_d"])
    peak = float(np.max(np.abs(acc["gamma_dot_d"])))
    after = t >= float(p["track_after"])
    m: dict[str, Any] = {
        "pyramid": reading(p["pyramid"]).name,
        "peak_desired_gimbal_rate_rad_s": peak,
        "max_tracking_error_after_rad_s": float(np.max(err[after])),
        "max_tracking_error_after_rel_peak": float(np.max(err[after]) / peak),
        "tracking_error_at_rad_s": {
            f"{s:g}": float(np.max(err[np.argmin(np.abs(t - s))])) for s in (0.0, 5.0, 10.0, 20.0)
        },
        "acc_vs_vel": {
            "max_gamma_dot_diff_after_rad_s": float(np.max(np.abs(acc["gamma_dot"] - vel["gamma_dot"])[after])),
            "velocity_law_peak_gamma_dot_rad_s": float(np.max(np.abs(vel["gamma_dot"]))),
            "max_gamma_diff_deg": float(np.degrees(np.max(np.abs(acc["gamma"] - vel["gamma"])))),
            "max_sigma_diff": float(np.max(np.linalg.norm(acc["sigma"] - vel["sigma"], axis=1))),
            "max_Omega_diff_rad_s": float(np.max(np.abs(acc["Omega"] - vel["Omega"]))),
        },
        "final_sigma_norm": {
            k: float(np.linalg.norm(r["sigma"][-1])) for k, r in (("acc", acc), ("vel", vel), ("cmg", cm))
        },
        "max_rel_Lr_minus_La_acc": float(np.max(_rel_diff(acc["L_a"], acc["L_r"], 1e-12))),
        "energy_used_J": {k: energy_used(t, r["work_rate_abs"]) for k, r in (("acc", acc), ("vel", vel), ("cmg", cm))},
        "max_work_rate_W": {"acc": float(np.max(acc["work_rate_abs"])), "cmg": float(np.max(cm["work_rate_abs"]))},
        "max_wheel_torque_Nm": {k: float(np.max(np.abs(r["u_s"]))) for k, r in (("acc", acc), ("cmg", cm))},
        "wheel_saturation": laws.wheel_speed_excursion(t, acc["Omega"], p["wheel_speed_limit"]),
        "lyapunov_balance_error_acc": text.lyapunov_balance(acc),
    }
    early = t <= 30.0
    m["work_rate_mean_first_30s_W"] = {
        "acc": float(np.mean(acc["work_rate_abs"][early])),
        "cmg": float(np.mean(cm["work_rate_abs"][early])),
    }
    late = t >= 100.0  # empty for a run shorter than 100 s: not measured (None), not a NaN
    m["work_rate_mean_after_100s_W"] = {
        k: float(np.mean(r["work_rate_abs"][late])) if late.any() else None for k, r in (("acc", acc), ("cmg", cm))
    }
    m["delta_near_zero_intervals_s"] = {k: R.near_zero(k) for k in ("acc", "cmg")}
    ref = {"gimbal_rates_converge_after_s": "10-20", "K_gd": 1.0}
    checks = [
        Check(
            f"acceleration law: gimbal rates follow its own target (4.76) after {p['track_after']:g} s within 5 % of the peak",
            m["max_tracking_error_after_rel_peak"] <= 0.05,
            f"max |gd - gd_d| after {p['track_after']:g} s = {m['max_tracking_error_after_rad_s']:.3g} rad/s = "
            f"{100 * m['max_tracking_error_after_rel_peak']:.2f} % of peak {peak:.3g} rad/s (the design of (4.83): "
            "a check of our law, not the text's claim, which compares with the velocity-law run)",
        ),
        *text_claims(ACCELERATION_CLAIMS, R, p["pyramid"]),
        _saturation_check("acceleration law", m["wheel_saturation"]),
    ]
    rows = [
        Row("pyramid reading", m["pyramid"], "Fig 4.3 missing", "docs/pyramid.md"),
        Row(
            "max |gd_acc - gd_vel| after 20 s (rad/s)",
            f"{m['acc_vs_vel']['max_gamma_dot_diff_after_rad_s']:.3g}",
            "approaches after 10-20 s",
            f"velocity-law peak {m['acc_vs_vel']['velocity_law_peak_gamma_dot_rad_s']:.3g} rad/s",
        ),
        Row(
            "energy used acc / vel / CMG (J)",
            " / ".join(f"{m['energy_used_J'][k]:.3g}" for k in ("acc", "vel", "cmg")),
            "VSCMG large near singularity, CMG-like elsewhere",
        ),
        Row("delta ~ 0 intervals, acceleration law (s)", str(m["delta_near_zero_intervals_s"]["acc"][:4]), None),
    ]
    traj = {**acc, **_prefixed(vel, "vel_"), **_prefixed(cm, "cmg_")}
    return StudyResult(metrics=m, reference=ref, checks=checks, trajectory=traj, rows=rows)


# ----------------------------------------------------------------------------- null motions
NULL_CASES: dict[int, dict[str, Any]] = {
    1: {
        "gamma0_deg": [0, 0, 0, 0],
        "a_RW": 0,
        "a_CMG": 1,
        "compare": "cmg",
        "figure": "4.7",
        "claim": "identical to the CMG null motion; reaches (45, 45, -45, -45)",
    },
    2: {
        "gamma0_deg": [0, 0, 0, 2],
        "a_RW": 0,
        "a_CMG": 1,
        "compare": "cmg",
        "figure": "4.8",
        "claim": "VSCMG reaches the target; CMG stops short",
    },
    3: {
        "gamma0_deg": [0, 0, 0, 2],
        "a_RW": 1,
        "a_CMG": 1,
        "compare": None,
        "figure": "4.9",
        "claim": "close to the target, not as close as null-2; wheel speeds return toward Omega0",
    },
    4: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 0,
        "a_CMG": 1,
        "compare": "cmg",
        "figure": "4.10",
        "claim": "VSCMG reaches close to the target, CMG does not",
    },
    5: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 1,
        "a_CMG": 1,
        "compare": None,
        "figure": "4.11",
        "claim": "gimbals stall far from the target; wheel speeds stay near Omega0",
    },
    6: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 1,
        "a_CMG": 0,
        "compare": "rw",
        "figure": "4.12",
        "claim": "all wheel speeds reversed after ~60 s; pure RW null motion cannot do it",
    },
}


def run_null(case: int) -> Callable[[dict[str, Any], Context], StudyResult]:
    def run(params: dict[str, Any], ctx: Context) -> StudyResult:
        p = _common(params)
        for key in ("a_RW", "a_CMG"):
            if p[key] not in (0, 1):
                raise InputError(f"parameter {key} must be 0 or 1, got {p[key]!r}")
        spec = NULL_CASES[case]
        tr = TextRuns(p["pyramid"], ctx, own=(f"vscmg-null-{case}", p))
        plant = tr.plant
        Omega_f, gamma_f = tr.targets(f"null{case}")
        results = {"vscmg": tr.get(f"null{case}", "vscmg")}
        if spec["compare"]:
            results[spec["compare"]] = tr.get(f"null{case}_{spec['compare']}", spec["compare"])
        R = tr.bundle(sorted(set(_needs(NULL_CLAIMS[case])) | {f"null{case}"}))
        r = results["vscmg"]
        m: dict[str, Any] = {"pyramid": reading(p["pyramid"]).name}
        I_inv_norm = float(np.linalg.norm(np.linalg.inv(np.asarray(plant.params.I_s)), 2))
        for label, res in results.items():
            H0 = res["H_N"][0]
            m[label] = {
                "final_gamma_deg": np.degrees(res["gamma"][-1]).tolist(),
                "final_gamma_error_deg": float(np.degrees(np.max(np.abs(res["gamma"][-1] - gamma_f)))),
                "final_Omega_rad_s": res["Omega"][-1].tolist(),
                "final_Omega_error_rad_s": float(np.max(np.abs(res["Omega"][-1] - Omega_f))),
                "max_gimbal_rate_rad_s": float(np.max(np.abs(res["gamma_dot"]))),
                "max_wheel_torque_Nm": float(np.max(np.abs(res["u_s"]))),
                "max_hub_omega_rad_s": float(np.max(np.linalg.norm(res["omega"], axis=1))),
                "max_null_residual": float(np.max(res["null_residual"])),
                "max_model_torque_norm_Nm": float(np.max(np.linalg.norm(res["L_a"], axis=1))),
                "momentum_drift_rel": float(
                    np.max(np.linalg.norm(res["H_N"] - H0, axis=1)) / max(np.linalg.norm(H0), 1e-12)
                ),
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
            m[label]["omega_bound_rad_s"] = (
                m[label]["omega_bound_gimbal_term_rad_s"]
                + m[label]["omega_bound_spin_drift_term_rad_s"]
                + OMEGA_ROUNDOFF
            )
        v = m["vscmg"]
        checks = [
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
            _saturation_check("VSCMG null motion", v["wheel_saturation"]),
        ]
        rows = [
            Row("pyramid reading", m["pyramid"], "Fig 4.3 missing", "docs/pyramid.md"),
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
            rows.append(
                Row(f"final Omega (rad/s) {o.upper()}", str(np.round(m[o]["final_Omega_rad_s"], 3).tolist()), None)
            )
        traj = dict(r)
        for label, res in results.items():
            if label != "vscmg":
                traj.update(_prefixed(res, f"{label}_"))
        return StudyResult(
            metrics=m,
            reference={"claim": spec["claim"], "figure": spec["figure"]},
            checks=checks,
            trajectory=traj,
            rows=rows,
        )

    return run


# ----------------------------------------------------------------------------- registration
_VEL = {**TABLE_4_1, **CMG_BASELINE, **NUMERICS, "t_final": 500.0}


# ----------------------------------------------------------------------------- figures
# The dissertation's figures this module's studies redraw: panels name the recorded signals
# (a run's signals are ``<run>_<name>`` in the study's trajectory; see viz.figures.Panel).
_CMP = ("cmg_", "rw_")
_GAMMA = Panel("gimbal angles gamma", ("gamma",) + tuple(c + "gamma" for c in _CMP), "gamma (deg)", "deg")
_GDOT = Panel("gimbal rates gammadot", ("gamma_dot",) + tuple(c + "gamma_dot" for c in _CMP), "gammadot (rad/s)")
_WHEEL = Panel("RW spin speeds Omega", ("Omega",) + tuple(c + "Omega" for c in _CMP), "Omega (rad/s)")
_US = Panel("RW motor torques u_s", ("u_s",) + tuple(c + "u_s" for c in _CMP), "u_s (N m)")
FIGURES_VSCMG_VELOCITY: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.4",
        "Spacecraft Information of gammadot Based Steering Law",
        (
            Panel("determinant delta", ("delta", "cmg_delta"), "delta"),
            Panel("orthogonality index O", ("O", "cmg_O"), "O"),
            Panel("MRP attitude sigma", ("sigma", "cmg_sigma"), "sigma"),
            Panel("body angular velocity omega", ("omega", "cmg_omega"), "omega (rad/s)"),
        ),
    ),
    FigureSpec(
        "4.5",
        "VSCMG Information of gamma Based Steering Law",
        (_GAMMA, _GDOT, Panel("CMG law: required L_r and actual L_a", ("cmg_L_r", "cmg_L_a"), "L (N m)"), _WHEEL),
    ),
)
FIGURES_VSCMG_ACCELERATION: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.6",
        "Gimbal Acceleration Based Steering Law Simulation",
        (
            Panel("gimbal rates gammadot (start)", ("gamma_dot", "vel_gamma_dot"), "gammadot (rad/s)", xmax=20.0),
            Panel("gimbal rates gammadot (after 10 s)", ("gamma_dot", "vel_gamma_dot"), "gammadot (rad/s)", xmin=10.0),
            Panel("gimbal angles gamma", ("gamma", "vel_gamma"), "gamma (deg)", "deg"),
            Panel("absolute work rate Wdot (4.96)", ("work_rate_abs", "cmg_work_rate_abs"), "Wdot (W)"),
        ),
    ),
)
FIGURES_VSCMG_NULL_1: tuple[FigureSpec, ...] = (
    FigureSpec(
        "4.7",
        "VSCMG Null Motion Simulation No. 1",
        (_GAMMA, Panel("determinant delta", ("delta", "cmg_delta"), "delta")),
    ),
)
FIGURES_VSCMG_NULL_2: tuple[FigureSpec, ...] = (
    FigureSpec("4.8", "VSCMG Null Motion Simulation No. 2", (_GAMMA, _GDOT, _WHEEL, _US)),
)
FIGURES_VSCMG_NULL_3: tuple[FigureSpec, ...] = (
    FigureSpec("4.9", "VSCMG Null Motion Simulation No. 3", (_GAMMA, _WHEEL, _US)),
)
FIGURES_VSCMG_NULL_4: tuple[FigureSpec, ...] = (
    FigureSpec("4.10", "VSCMG Null Motion Simulation No. 4", (_GAMMA, _GDOT, _WHEEL, _US)),
)
FIGURES_VSCMG_NULL_5: tuple[FigureSpec, ...] = (
    FigureSpec("4.11", "VSCMG Null Motion Simulation No. 5", (_GAMMA, _WHEEL)),
)
FIGURES_VSCMG_NULL_6: tuple[FigureSpec, ...] = (
    FigureSpec("4.12", "VSCMG Null Motion Simulation No. 6", (_GAMMA, _GDOT, _WHEEL, _US)),
)
NULL_FIGURES = {
    1: FIGURES_VSCMG_NULL_1,
    2: FIGURES_VSCMG_NULL_2,
    3: FIGURES_VSCMG_NULL_3,
    4: FIGURES_VSCMG_NULL_4,
    5: FIGURES_VSCMG_NULL_5,
    6: FIGURES_VSCMG_NULL_6,
}


register(
    Study(
        name="vscmg-velocity",
        cost=9.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 5.0},
        ref="4.3.1, Table 4.1, Figs 4.4-4.5",
        summary="VSCMG velocity steering (4.69) vs classical CMG SRSL (4.92)-(4.95) on MuJoCo, plus the "
        "velocity-level simulation",
        params=_VEL,
        run=run_velocity,
        figures=FIGURES_VSCMG_VELOCITY,
    )
)
register(
    Study(
        name="vscmg-acceleration",
        cost=7.0,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 22.0},
        ref="4.2.4, 4.3.1, Fig 4.6",
        summary="VSCMG acceleration steering (4.83), K_gd = 1, full inertias, on MuJoCo",
        params={**_VEL, "track_after": 20.0},
        run=run_acceleration,
        figures=FIGURES_VSCMG_ACCELERATION,
        requires=later_window("track_after"),
    )
)
for _case, _spec in NULL_CASES.items():
    register(
        Study(
            name=f"vscmg-null-{_case}",
            # s on the 2-core development machine (scheduling only); 2, 4, 6 also run 4.3.1's CMG maneuver
            cost={1: 1.0, 2: 3.0, 3: 1.0, 4: 4.0, 5: 1.0, 6: 3.0}[_case],
            quick={"t_final": 4.0},
            ref=f"4.3.2, Fig {_spec['figure']}",
            summary=f"VSCMG null motion (4.91) no. {_case}: {_spec['claim']}",
            params={
                "sigma0": [0.0, 0.0, 0.0],
                "omega0": [0.0, 0.0, 0.0],
                "gamma0_deg": _spec["gamma0_deg"],
                "gamma_f_deg": [45.0, 45.0, -45.0, -45.0],
                "Omega0": 14.4,
                "Omega_f_factor": -1.0 if _case == 6 else 1.0,
                "a_RW": _spec["a_RW"],
                "a_CMG": _spec["a_CMG"],
                "k_e": 0.1,
                "Ws": 2.0,
                "Wg": 1.0,
                "K": 0.0,
                "P": [0.0, 0.0, 0.0],
                **CMG_BASELINE,
                **NUMERICS,
                "t_final": 100.0 if _case == 6 else 60.0,
            },
            run=run_null(_case),
            figures=NULL_FIGURES[_case],
        )
    )
