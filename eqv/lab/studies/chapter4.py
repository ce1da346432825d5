"""Chapter IV studies: VSCMG steering, null motion and the classical CMG baseline (4.3) on MuJoCo.

Every run drives the MuJoCo spacecraft ``spacecraft_vscmg`` (hub free joint, four gimbals, four
wheels, Table 4.1) through its joint motors with a law of :mod:`eqv.vscmg.closed_loop`: wheel
accelerations ``Omega_dot`` and either gimbal accelerations (acceleration law (4.83)) or gimbal rates
(velocity laws (4.69), (4.92), null motions (4.91)) realised by a gimbal-rate servo; the motor torques
come from :meth:`eqv.vscmg.SpacecraftVSCMG.mixed_dynamics` (MuJoCo's M and bias, = (4.26)/(4.29)).

``vscmg-velocity`` also integrates the dissertation's own velocity-level simulation of 4.3.1
(:mod:`eqv.vscmg.velocity_level`: (4.38) with the transverse and gimbal inertias neglected, gimbal
rates and wheel accelerations imposed, fixed-step RK4 on the same grid), so the two can be compared.

This module holds what the chapter's studies share: the defaults of their parameter dataclasses
(:mod:`eqv.lab.studies.chapter4_params`) as dicts, the null-motion cases, the laws' gains, the runs (:class:`TextRuns`: a study makes the other scenarios' runs a statement
compares with, e.g. null-3 against null-2, or the null motions' RW torques against the CMG run of 4.3.1) and
the panels of the figures. The studies are ``vscmg_velocity``, ``vscmg_acceleration`` and ``vscmg_null``; their
claims are the statements of 4.3.1-4.3.2 of :mod:`eqv.lab.studies.chapter4_text`, declared per study in
:mod:`eqv.lab.studies.chapter4_claims`. The physics, the laws and the runners are in :mod:`eqv.vscmg`. The
pyramid is a reading of :mod:`eqv.vscmg.pyramid` (Fig 4.3 is missing); the default is the one
``vscmg-pyramid-score`` favours. The recorded ``work_rate_abs`` is the absolute work rate (4.96)
(:func:`controllers.vscmg.absolute_work_rate`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np

from eqv.errors import InputError
from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.chapter4_params import Chapter4Numerics, CMGBaselineParams, Section431Params, Table41Params
from eqv.lab.studies.registry import Check, Context, Row, get, limit
from eqv.vscmg import (
    Law,
    Plant,
    acceleration_law,
    cmg_law,
    make_plant,
    null_law,
    run_mujoco,
    start_state,
    total_inertia,
    velocity_law,
)
from eqv.vscmg.pyramid import reading
from viz.figures import Panel, of_runs

# ----------------------------------------------------------------------------- parameters
#: The defaults of :mod:`eqv.lab.studies.chapter4_params`' dataclasses as dicts: Table 4.1, the chapter's
#: numerics (ours) and the classical CMG baseline.
TABLE_4_1: dict[str, Any] = dataclasses.asdict(Table41Params())
NUMERICS: dict[str, Any] = dataclasses.asdict(Chapter4Numerics())
CMG_BASELINE: dict[str, Any] = dataclasses.asdict(CMGBaselineParams())

#: Round-off floor (rad/s) added to the null-motion hub-rate bound (the symmetric null-1 keeps |omega| ~ 1e-17).
OMEGA_ROUNDOFF = 1e-12


# ----------------------------------------------------------------------------- model, laws and runs from the params
def pyramid_model_params(pyramid: str) -> dict[str, Any]:
    """Builder parameters of a pyramid reading (:func:`eqv.vscmg.pyramid.reading`: a name or an alias)."""
    return reading(pyramid).model_params()


def velocity_law_from(plant: Plant, p: dict[str, Any]) -> Law:
    """The velocity law (4.69) with a study's gains ``p``."""
    return velocity_law(plant.params, K=p["K"], P=p["P"], Ws0=p["Ws0"], Wg=p["Wg"], mu=p["mu"], h_bar=p["h_bar"])


def _acceleration_law(plant: Plant, p: dict[str, Any]) -> Law:
    return acceleration_law(
        plant.params, K=p["K"], P=p["P"], K_gd=p["K_gd"], Ws0=p["Ws0"], Wg=p["Wg"], mu=p["mu"], h_bar=p["h_bar"]
    )


def cmg_law_from(plant: Plant, p: dict[str, Any]) -> Law:
    """The classical CMG law (4.92)-(4.95) with a study's gains ``p``."""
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


def initial_gimbals_wheels(plant: Plant, p: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """gamma(0) (rad) and Omega(0) (rad/s, every wheel) of a run of ``p``."""
    return np.radians(np.asarray(p["gamma0_deg"], float)), np.full(plant.params.N, float(p["Omega0"]))


def start_of(plant: Plant, law: Law, p: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The MuJoCo initial state of a run of ``p`` (gimbal rates at the law's, :func:`eqv.vscmg.start_state`)."""
    gamma0, Omega0 = initial_gimbals_wheels(plant, p)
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


def rel_diff(a: np.ndarray, b: np.ndarray, floor: float = 1e-300) -> np.ndarray:
    """|a - b| / max(|b|, floor) over the last axis."""
    return np.linalg.norm(a - b, axis=-1) / np.maximum(np.linalg.norm(b, axis=-1), floor)


def saturation_check(name: str, rep: dict[str, Any]) -> Check:
    """The wheel-speed limit of a run (:func:`controllers.vscmg.wheel_speed_excursion`'s report) as a limit."""
    if rep["saturated"]:
        detail = (
            f"SATURATION: wheel(s) {rep['wheels_over']} exceeded |Omega| <= {rep['limit']:g} rad/s from "
            f"t = {rep['first_time']:.2f} s for {rep['time_over_limit']:.2f} s (max {rep['max_abs_Omega']:.3f}); "
            "not clipped"
        )
    else:
        detail = f"max |Omega| = {rep['max_abs_Omega']:.3f} rad/s <= limit {rep['limit']:g}"
    return limit(f"{name}: wheel speeds within the limit", not rep["saturated"], detail)


def pyramid_row(name: str) -> Row:
    """The report row naming the pyramid reading a study ran (Fig 4.3 is missing)."""
    return Row("pyramid reading", name, "Fig 4.3 missing", "docs/pyramid.md")


def common_params(params: dict[str, Any]) -> dict[str, Any]:
    """A copy of a Chapter IV study's parameters with the shared numerics checked positive."""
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
    plant : Plant, optional
        The pyramid's plant (made here if not given).
    shared : dict, optional
        Values computed once for several TextRuns (the sets of one batch, :meth:`once`).
    """

    def __init__(
        self,
        pyramid: str,
        ctx: Context,
        own: tuple[str, dict[str, Any]] | None = None,
        *,
        t_final_scale: float = 1.0,
        plant: Plant | None = None,
        shared: dict[Any, Any] | None = None,
    ) -> None:
        self.pyramid, self.ctx, self.own, self.scale = pyramid, ctx, own, float(t_final_scale)
        self.plant = make_plant(pyramid_model_params(pyramid)) if plant is None else plant
        self.done: dict[str, dict[str, np.ndarray]] = {}
        self._shared: dict[Any, Any] = {} if shared is None else shared

    def once(self, key: Any, make: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """``make()``, computed once for every TextRuns sharing this one's ``shared`` dict (the sets of a
        batch) and asking with an equal ``key`` (everything ``make`` depends on); each time a new dict over
        the same arrays (shared: not to be written in place)."""
        if key not in self._shared:
            self._shared[key] = make()
        return dict(self._shared[key])

    def params(self, study: str) -> dict[str, Any]:
        """The parameters a run of ``study``'s scenario uses."""
        if self.own is not None and self._owned(study):
            return self.own[1]
        p = get(study).params  # the registered study (discovered if not imported yet)
        return common_params({**p, "pyramid": self.pyramid, "t_final": self.scale * float(p["t_final"])})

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
        law, q0, v0 = self.start(run)
        return self.adopt(run, _run(self.plant, law, q0, v0, self.params(_scenario_study(run)), self.ctx, label))

    def start(self, run: str) -> tuple[Law, np.ndarray, np.ndarray]:
        """The law and the MuJoCo initial state (q0, v0) of the run ``run``."""
        plant = self.plant
        p = self.params(_scenario_study(run))
        if run == "acc":
            law = _acceleration_law(plant, p)
            gamma0, Omega0 = initial_gimbals_wheels(plant, p)
            q0, v0 = plant.sc.state_to_mujoco(
                np.asarray(p["sigma0"], float),
                np.asarray(p["omega0"], float),
                gamma0,
                np.asarray(p["gamma_dot0"], float),
                Omega0,
            )
        else:
            if run == "vel":
                law = velocity_law_from(plant, p)
            elif run == "cmg":
                law = cmg_law_from(plant, p)
            else:
                kind = run.split("_")[1] if "_" in run else "vscmg"
                law = _null_law(plant, p, *self.targets(run), kind)
            q0, v0 = start_of(plant, law, p)
        return law, q0, v0

    def owns(self, run: str) -> bool:
        """Whether the run ``run`` uses the calling study's own parameters (else its scenario's registered ones)."""
        return self._owned(_scenario_study(run))

    def _owned(self, study: str) -> bool:
        if self.own is None:
            return False
        name = self.own[0]
        return study == name or (study in _SECTION_431 and name in _SECTION_431)

    def adopt(self, run: str, r: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Keep ``r``, the recorded run ``run`` made elsewhere (e.g. in a batch), as :meth:`get` would have
        made it: the regulators' runs get their Lyapunov function (4.58) and its design rate (4.49)."""
        if run in ("vel", "acc"):
            r.update(_lyapunov(self.plant, self.params(_scenario_study(run)), r))
        self.done[run] = r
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


# ----------------------------------------------------------------------------- the null-motion scenarios of 4.3.2
#: Per case: the parameters it sets over :class:`~eqv.lab.studies.chapter4_params.NullParams`' (``gamma0_deg`` to
#: ``t_final``; ``stated``: those the text gives), the compared run, the figure and the claim.
NULL_CASES: dict[int, dict[str, Any]] = {
    1: {
        "gamma0_deg": [0, 0, 0, 0],
        "a_RW": 0,
        "a_CMG": 1,
        "Omega_f_factor": 1.0,
        "t_final": 60.0,
        "stated": ("gamma0_deg",),
        "compare": "cmg",
        "figure": "4.7",
        "claim": "identical to the CMG null motion; reaches (45, 45, -45, -45)",
    },
    2: {
        "gamma0_deg": [0, 0, 0, 2],
        "a_RW": 0,
        "a_CMG": 1,
        "Omega_f_factor": 1.0,
        "t_final": 60.0,
        "stated": ("gamma0_deg", "a_RW", "a_CMG"),
        "compare": "cmg",
        "figure": "4.8",
        "claim": "VSCMG reaches the target; CMG stops short",
    },
    3: {
        "gamma0_deg": [0, 0, 0, 2],
        "a_RW": 1,
        "a_CMG": 1,
        "Omega_f_factor": 1.0,
        "t_final": 60.0,
        "stated": ("gamma0_deg", "a_RW", "a_CMG", "Omega_f_factor"),
        "compare": None,
        "figure": "4.9",
        "claim": "close to the target, not as close as null-2; wheel speeds return toward Omega0",
    },
    4: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 0,
        "a_CMG": 1,
        "Omega_f_factor": 1.0,
        "t_final": 60.0,
        "stated": ("gamma0_deg", "a_RW"),
        "compare": "cmg",
        "figure": "4.10",
        "claim": "VSCMG reaches close to the target, CMG does not",
    },
    5: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 1,
        "a_CMG": 1,
        "Omega_f_factor": 1.0,
        "t_final": 60.0,
        "stated": ("gamma0_deg", "a_RW", "Omega_f_factor"),
        "compare": None,
        "figure": "4.11",
        "claim": "gimbals stall far from the target; wheel speeds stay near Omega0",
    },
    6: {
        "gamma0_deg": [0, 0, 0, 20],
        "a_RW": 1,
        "a_CMG": 0,
        "Omega_f_factor": -1.0,
        "t_final": 100.0,
        "stated": ("a_CMG", "Omega_f_factor"),
        "compare": "rw",
        "figure": "4.12",
        "claim": "all wheel speeds reversed after ~60 s; pure RW null motion cannot do it",
    },
}


#: The parameters of the 4.3.1 studies (vscmg-velocity, vscmg-acceleration): Table 4.1's, the CMG baseline's, the numerics.
VEL_PARAMS: dict[str, Any] = dataclasses.asdict(Section431Params())


# ----------------------------------------------------------------------------- figures
# Panels shared by the chapter's figures: the VSCMG run's signal and the compared runs' (see viz.figures.Panel).
CMP = ("vscmg", "cmg", "rw")
GAMMA = Panel("gimbal angles gamma", of_runs("gamma", *CMP), "gamma (deg)", "deg")
GDOT = Panel("gimbal rates gammadot", of_runs("gamma_dot", *CMP), "gammadot (rad/s)")
WHEEL = Panel("RW spin speeds Omega", of_runs("Omega", *CMP), "Omega (rad/s)")
US = Panel("RW motor torques u_s", of_runs("u_s", *CMP), "u_s (N m)")
