"""The study registry: a study is a named entry (dissertation reference, parameters, a run
function that measures metrics and checks), not a script.

A study's ``run(params, ctx)`` returns a :class:`StudyResult`. The runner (:func:`eqv.lab.runner.run_study`)
writes ``results.json`` and ``trajectory.npz`` and prints the side-by-side table.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from eqv.errors import InputError, PartialRunError
from viz.figures import FigureSpec

#: Statuses of a claim: the dissertation's statement holds in our measurement, does not, or cannot be
#: measured with these parameters (the run does not reach what the claim is about).
CLAIM_STATUSES = ("reproduced", "not reproduced", "not evaluable")


@dataclass(frozen=True)
class Check:
    """A verification, a claim or a limit, measured by the program.

    A *verification* (``kind="verification"``) proves our implementation (an identity, MuJoCo against
    an independent integration, a bound, a convergence order): it must pass. A *claim*
    (``kind="claim"``, made with :func:`claim`) is a statement of the dissertation, measured: its
    ``status`` is ``reproduced``, ``not reproduced`` or ``not evaluable``, and the study declares the
    status it ``expected`` (with ``why`` when that is not ``reproduced``), like a strict expected failure.
    A *limit* (``kind="limit"``, made with :func:`limit`) reports whether a run stayed within a physical
    limit that is an assumption of ours, not of the dissertation (the wheel-speed limit): status
    ``within`` or ``exceeded``; it says something about the run, not about our code, so it never fails one.
    """

    name: str
    passed: bool | None
    detail: str
    kind: str = "verification"
    ref: str = ""
    expected: str = "reproduced"
    why: str = ""
    evidence: str = ""  # the sweep (and its summary) that supports the verdict, e.g. "sweeps/x.json, docs/x.md"

    @property
    def status(self) -> str:
        """``passed`` / ``failed`` for a verification; the claim status for a claim."""
        if self.kind == "verification":
            return "passed" if self.passed else "failed"
        if self.kind == "limit":
            return "within" if self.passed else "exceeded"
        return "not evaluable" if self.passed is None else "reproduced" if self.passed else "not reproduced"

    @property
    def ok(self) -> bool:
        """A verification passed, a claim has the status the study expects; a limit is always ok."""
        if self.kind == "limit":
            return True
        return bool(self.passed) if self.kind == "verification" else self.status == self.expected

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "kind": self.kind,
            "passed": self.passed,
            "status": self.status,
            "detail": self.detail,
        }
        if self.kind == "claim":
            out.update(ref=self.ref, expected=self.expected, why=self.why, evidence=self.evidence, changed=not self.ok)
        return out


def claim(
    name: str,
    holds: bool | None,
    detail: str,
    *,
    ref: str,
    expected: str = "reproduced",
    why: str = "",
    evidence: str = "",
) -> Check:
    """A claim of the dissertation (see :class:`Check`): ``holds`` None when it is not evaluable.

    ``expected`` is the status the study declares (``reproduced`` unless a reason, ``why``, is known).
    """
    if expected not in CLAIM_STATUSES:
        raise ValueError(f"expected must be one of {CLAIM_STATUSES}, got {expected!r}")
    if expected != "reproduced" and not why:
        raise ValueError(f"claim {name!r}: an expected status {expected!r} needs its reason (why)")
    return Check(name, None if holds is None else bool(holds), detail, "claim", ref, expected, why, evidence)


def claim_over(
    name: str,
    outcomes: Mapping[str, tuple[bool | None, str]],
    *,
    ref: str,
    expected: str = "reproduced",
    why: str = "",
    evidence: str = "",
) -> Check:
    """A claim measured under each of several readings of a lost or ambiguous parameter (see :func:`claim`).

    Parameters
    ----------
    name : str
        The dissertation's statement.
    outcomes : mapping of reading -> (holds, detail)
        The claim measured under each reading (``holds`` None: not evaluable under that reading).
    ref, expected, why, evidence
        As for :func:`claim`.

    Returns
    -------
    Check
        Reproduced when every reading reproduces it, not reproduced when none does, and not evaluable
        when the outcome hangs on the reading; the detail lists every reading's outcome.
    """
    if not outcomes:
        raise InputError(f"claim {name!r}: no readings to measure it under (expected at least one)")
    verdicts = {None if h is None else bool(h) for h, _ in outcomes.values()}
    holds = verdicts.pop() if len(verdicts) == 1 else None
    word = {True: "yes", False: "no", None: "n/e"}
    detail = "; ".join(f"{label}: {word[None if h is None else bool(h)]}, {d}" for label, (h, d) in outcomes.items())
    return claim(name, holds, detail, ref=ref, expected=expected, why=why, evidence=evidence)


def limit(name: str, within: bool, detail: str) -> Check:
    """A limit of ours (see :class:`Check`): whether the run stayed ``within`` it; reported, never a failure."""
    return Check(name, bool(within), detail, "limit")


#: The kinds of :class:`Check` and their column prefixes in a sweep's run table.
CHECK_KINDS = {"verification": "v", "claim": "c", "limit": "l"}


@dataclass(frozen=True)
class Row:
    """One line of the side-by-side table: our measured value next to the dissertation's."""

    quantity: str
    ours: Any
    dissertation: Any = None
    note: str = ""


@dataclass
class StudyResult:
    """What a study measured.

    Attributes
    ----------
    metrics : dict
        Our measured numbers (JSON-serialisable: floats, ints, lists, nested dicts).
    reference : dict
        The dissertation's numbers for the same quantities.
    checks : list of Check
        Verifications and claims (see :class:`Check`).
    trajectory : dict of str -> ndarray
        Signals the dissertation's figures plot; must contain ``t``.
    rows : list of Row
        The side-by-side table.
    """

    metrics: dict[str, Any]
    reference: dict[str, Any]
    checks: list[Check]
    trajectory: dict[str, np.ndarray]
    rows: list[Row] = field(default_factory=list)


@dataclass
class Context:
    """What the runner hands to a study: where outputs go and which live sinks to stream to.

    ``sinks`` are recorder sinks (see :mod:`eqv.sim`) the study passes to :func:`eqv.sim.simulate`;
    ``progress`` says whether to show progress bars.
    """

    out_dir: Any = None
    sinks: list[Any] = field(default_factory=list)
    progress: bool = True
    sink_factory: Callable[[str], list[Any]] | None = None

    def sinks_for(self, label: str) -> list[Any]:
        """Live sinks for one simulation run named ``label`` (e.g. ``"mujoco"``, ``"cmg"``)."""
        if self.sink_factory is None:
            return list(self.sinks)
        return list(self.sinks) + list(self.sink_factory(label))


@dataclass(frozen=True)
class Study:
    """A registered study.

    Attributes
    ----------
    name : str
        CLI name, e.g. ``"mrp-tumble"``.
    ref : str
        Dissertation reference, e.g. ``"2.3.4.1, Table 2.1, Fig 2.5, Table 2.2"``.
    summary : str
        One line for ``eqv list``.
    params : dict or a dataclass instance
        Default parameters (the dissertation's); ``--set KEY=VALUE`` overrides them. A (frozen)
        dataclass instance whose fields are :func:`param` carries each parameter's units, meaning and
        the dissertation's value with it (``eqv list NAME`` shows them); it is stored as its dict.
    run : callable
        ``run(params, ctx) -> StudyResult``.
    figures : tuple of viz.figures.FigureSpec
        The dissertation's figures the study redraws (files and Rerun blueprint panels).
    quick : dict
        Parameter overrides for a short run (seconds) that still records every signal the figures
        and rows name: the registry contract test runs each study with them.
    requires : callable ``params -> None``, optional
        Raises :class:`~eqv.errors.InputError` (what is needed, and why) when the parameters would
        leave a metric undefined or a check vacuous (e.g. a run too short for its decay fit).
    run_batch : callable, optional
        ``run_batch(list of params, ctx) -> list of (StudyResult or Exception)``: many runs at once on
        the batched loop (sweeps use it), one result or the exception that ended it per run. The runs
        of one call differ only in the parameters of :attr:`batch_over`.
    batch_over : tuple of str
        The parameters that may differ within one :attr:`run_batch` call (initial states, typically).
    cost : float
        About how many seconds a run takes on a 2-core laptop-class machine: only for scheduling
        parallel runs (``eqv run all`` starts the longest first); no result depends on it.
    on_demand : bool
        A study that re-runs others over modelling choices (minutes, not seconds): ``eqv run all`` leaves
        it out and says so; ``eqv run NAME`` runs it.
    param_kinds : dict of str -> str
        Kinds of parameters other than the schema's (:mod:`eqv.lab.schema`), e.g. ``{"inertia":
        "matrix3"}``: any finite 3x3 matrix, for a study that classifies readings of an inertia itself.
    param_docs : dict of str -> str
        Units and meaning of the study's own parameters (filled from a parameter dataclass's
        :func:`param` fields); :meth:`describe` falls back to the shared glossary :data:`PARAMETERS`.
    """

    name: str
    ref: str
    summary: str
    params: dict[str, Any]
    run: Callable[[dict[str, Any], Context], StudyResult]
    figures: tuple[FigureSpec, ...] = ()
    quick: dict[str, Any] = field(default_factory=dict)
    requires: Callable[[dict[str, Any]], None] | None = None
    run_batch: Callable[[list[dict[str, Any]], Context], list[StudyResult | Exception]] | None = None
    batch_over: tuple[str, ...] = ()
    cost: float = 5.0
    param_kinds: dict[str, str] = field(default_factory=dict)
    on_demand: bool = False
    param_docs: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        params: Any = self.params
        if dataclasses.is_dataclass(params) and not isinstance(params, type):
            docs = {f.name: _field_doc(f) for f in dataclasses.fields(params)}
            object.__setattr__(self, "params", dataclasses.asdict(params))
            object.__setattr__(self, "param_docs", {**{k: d for k, d in docs.items() if d}, **self.param_docs})
        elif not isinstance(params, dict):
            raise InputError(
                f"study {self.name!r}: params must be a dict or a dataclass instance, got {type(params).__name__}"
            )

    def describe(self, key: str) -> str:
        """Units and meaning of parameter ``key`` (the study's own, else the shared glossary; '' if none)."""
        return self.param_docs.get(key) or PARAMETERS.get(key, "")

    def batch_key(self, params: dict[str, Any]) -> str:
        """Runs with equal keys can share one :attr:`run_batch` call (their other parameters agree)."""
        return json.dumps({k: v for k, v in params.items() if k not in self.batch_over}, sort_keys=True, default=str)

    def check_params(self, params: dict[str, Any]) -> None:
        """Check that a run with ``params`` records enough samples (:func:`check_sampling`), then run
        :attr:`requires` (the study's own requirements)."""
        check_sampling(params)
        if self.requires is not None:
            self.requires(params)


#: Units and meaning of the studies' parameters (``eqv list STUDY``); names follow the dissertation.
PARAMETERS: dict[str, str] = {
    "inertia": "kg m^2: body inertia [I] (principal moments, or the full 3x3 matrix)",
    "sigma0": "initial MRP attitude sigma(0) (2.31)",
    "omega0": "rad/s: initial body angular velocity omega(0)",
    "omega0_deg": "deg/s: initial body angular velocity omega(0)",
    "delta_omega0": "rad/s: initial rate error delta omega(0) = omega(0) - omega_r(0) (2.60), body components",
    "ref_amplitude": "amplitudes of the reference MRPs sigma_r,i(t) = offset_i + amplitude_i sin(frequency_i t + phase_i)",
    "ref_frequency": "rad/s: angular frequencies of the reference MRPs",
    "ref_phase": "rad: phases of the reference MRPs",
    "ref_offset": "offsets of the reference MRPs",
    "P": "N m s: rate gains [P] (diagonal) of (2.71) / (4.61)",
    "K": "N m: MRP attitude gain K of (2.71) / (4.61); for the chains, the spring stiffness",
    "u_max": "N m: control saturation per axis of (2.88)",
    "K_below": "N m: attitude gain K of the run that meets the stability condition K <= u_max (2.90)",
    "K_above": "N m: attitude gain K of the run that violates K <= u_max (2.90)",
    "rest_ratio": "|omega(t_f)| / |omega(0)| below which the K = 0 run counts as detumbled",
    "dt": "s: fixed RK4 step",
    "t_final": "s: simulated time",
    "tf": "s: final time of the optimal control problem",
    "record_every": "steps between recorded states",
    "independent_tolerance": "rad, rad/s: agreement asked of MuJoCo against the independent integration",
    "K1": "terminal attitude weight of (2.102)",
    "K2": "terminal rate weight of (2.102)",
    "K3": "running attitude weight of (2.102)",
    "K4": "running rate weight of (2.102)",
    "R": "control weight [R] of (2.102)",
    "penalty": "attitude penalty: g (2.92) or G (2.94)",
    "c": "MRP switching surface |sigma| = c of the optimal control (2.121)",
    "nodes": "multiple-shooting intervals",
    "direct_intervals": "intervals of the direct (L-BFGS) first guess",
    "gradient_directions": "random directions of the dJ/du check",
    "gradient_eps": "finite-difference step of the dJ/du check",
    "n_out": "recorded samples of the optimal trajectory",
    "l": "m: link lengths",
    "m": "kg: link (tip) masses",
    "theta0_deg": "deg: initial absolute link angles theta(0)",
    "thetadot0_deg": "deg/s: initial link rates",
    "P_xdot": "N m s: rate gain of the theta-dot law (3.89)",
    "P_xdot_large": "N m s: rate gain of the theta-dot law (3.89) chosen to meet lambda_min(P^xdot) >= lambda_max(M) (3.104)",
    "P_eta_modes": "1/s: per-mode EQV gains p_i of (3.87), [P^eta] = diag(p_i) on eta_i",
    "P_eta_matrix": "1/s: fully populated symmetric positive-definite EQV gain [P^eta] of (3.87)",
    "late_from": "s: start of the late window of the decay-rate fits",
    "Omega0": "rad/s: initial wheel speed",
    "Ws0": "weight W_s0 of the RW modes (4.72)",
    "Wg": "weight W_g of the gimbals",
    "mu": "RW-mode weight decay mu of (4.72)",
    "K_gd": "1/s: gimbal-rate gain of the acceleration law (4.83)",
    "alpha0": "SR-inverse gain alpha_0 of the CMG law (4.93) (not given in the text)",
    "O0": "orthogonality threshold O_0 of (4.94)",
    "dP0": "dither amplitude of (4.95)",
    "servo_gain": "1/s: gimbal-rate servo on MuJoCo",
    "h_bar": "N m s: momentum scale of the singularity index",
    "wheel_speed_limit": "rad/s: wheel-speed limit (reported, never clipped)",
    "delta_tol": "threshold below which delta counts as ~0",
    "ideal": "also integrate the dissertation's velocity-level simulation of 4.3.1 (false: the MuJoCo runs only)",
    "pyramid": "reading of the missing Fig 4.3: <skew>-<sense>-<spin signs> (eqv.vscmg.pyramid), or reference, mirrored, wie",
    "readings": "pyramid readings to score: all, or comma-separated names (eqv.vscmg.pyramid)",
    "t_final_scale": "multiplies every run's registered t_final (1: as registered)",
    "track_after": "s: start of the window where (4.76) tracking is judged",
    "gamma0_deg": "deg: initial gimbal angles",
    "gamma_f_deg": "deg: target gimbal angles of the null motion",
    "Omega_f_factor": "target wheel speeds as a multiple of Omega0",
    "a_RW": "weight of the wheel-speed target (4.91)",
    "a_CMG": "weight of the gimbal-angle target (4.91)",
    "k_e": "1/s: null-motion gain k_e of (4.91)",
    "Ws": "weight W_s of the RW modes in the null motion",
    "gamma_dot0": "rad/s: initial gimbal rates",
    "single_axis_c": "switching surfaces c of the single-axis check (2.130)-(2.136)",
    "single_axis_phi_deg": "deg: initial and final angles of the single-axis check",
}


def describe_param(key: str) -> str:
    """Units and meaning of a parameter in the shared glossary ('' when it has none); a study's own
    parameters are described by :meth:`Study.describe`."""
    return PARAMETERS.get(key, "")


def param(default: Any, doc: str, *, dissertation: Any = None) -> Any:
    """A field of a study's parameter dataclass: its default, ``doc`` (units, then meaning: ``"rad/s:
    initial body rates"``) and the dissertation's value where the text gives one (shown by ``eqv list``).

    Examples
    --------
    >>> @dataclass(frozen=True)
    ... class Params:
    ...     gain: float = param(0.5, "1/s: damping gain c of tau = -c M q-dot", dissertation=0.5)
    """
    meta = {"doc": doc, "dissertation": dissertation}
    if isinstance(default, (list, dict)):  # a mutable default: each instance gets its own copy
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


def _field_doc(f: dataclasses.Field[Any]) -> str:
    doc = str(f.metadata.get("doc", ""))
    if f.metadata.get("dissertation") is not None:
        doc += f" (dissertation: {json.dumps(f.metadata['dissertation'], default=str)})"
    return doc


def require(condition: bool, message: str) -> None:
    """Raise :class:`~eqv.errors.InputError` with ``message`` unless ``condition`` (for ``Study.requires``)."""
    if not condition:
        raise InputError(message)


#: Fewest samples a run may record (the initial and final states included). Every metric of a study is
#: measured on the recorded samples: a peak, a decay fit, a count of switches or extrema; with fewer than
#: this they would be computed (and their checks pass or fail) from a handful of points, e.g. two with
#: ``record_every`` larger than the run. The studies' own requirements (``Study.requires``) ask for more
#: where a metric needs it.
MIN_SAMPLES = 10


def recorded_samples(t_final: float, dt: float, record_every: int) -> int:
    """Samples a fixed-step run records: every ``record_every``-th of ``round(t_final / dt)`` steps, and
    the initial and final states (as :func:`eqv.sim.simulate` does)."""
    steps = round(t_final / dt)
    return steps // record_every + 1 + (1 if steps % record_every else 0)


def check_sampling(params: dict[str, Any]) -> None:
    """Refuse parameters with which a run would record fewer than :data:`MIN_SAMPLES` samples: a
    fixed-step run (``t_final``, ``dt``, ``record_every``) or a run with ``samples`` / ``n_out``
    recorded states; names the parameters, the count and how to raise it."""
    if all(k in params for k in ("t_final", "dt", "record_every")):
        tf, dt, rec = float(params["t_final"]), float(params["dt"]), int(params["record_every"])
        if not (dt > 0 and rec > 0 and math.isfinite(tf / dt)):
            return  # not a run at all: the simulation refuses it, naming t_final and dt
        n = recorded_samples(tf, dt, rec)
        if n < MIN_SAMPLES:
            steps = round(tf / dt)
            most = max(1, steps // (MIN_SAMPLES - 1))
            raise InputError(
                f"record_every = {rec} records {n} samples of a run of {steps} steps (t_final = {tf:g} s at dt = "
                f"{dt:g} s); a run must record at least {MIN_SAMPLES} for its metrics: lower record_every to at "
                f"most {most} or raise t_final"
            )
    for key in ("samples", "n_out"):
        if key in params and int(params[key]) < MIN_SAMPLES:
            raise InputError(
                f"{key} = {params[key]}: a run must record at least {MIN_SAMPLES} samples for its metrics; raise {key}"
            )


def later_window(start_key: str, *, steps: int = 2) -> Callable[[dict[str, Any]], None]:
    """A requirement: the run lasts past ``params[start_key]`` by at least ``steps`` recorded samples
    (``dt`` times ``record_every`` apart): a fit or a check over the late part of the run needs them."""

    def check(params: dict[str, Any]) -> None:
        t0, tf, dt = float(params[start_key]), float(params["t_final"]), float(params["dt"])
        interval = dt * int(params.get("record_every", 1))
        require(
            tf >= t0 + steps * interval,
            f"{start_key} = {t0:g} s must end at least {steps} recorded samples ({steps * interval:g} s) before "
            f"t_final = {tf:g} s: the late-window metrics need samples there (lower {start_key} "
            f"or raise t_final)",
        )

    return check


REGISTRY: dict[str, Study] = {}


def single_run(
    run_batch: Callable[[list[dict[str, Any]], Context], list[StudyResult | Exception]],
) -> Callable[[dict[str, Any], Context], StudyResult]:
    """A batched study's single run: its batched run with one run, so a sweep's rows and ``eqv run``
    are the same code (the run's exception is raised)."""

    def run(params: dict[str, Any], ctx: Context) -> StudyResult:
        (res,) = run_batch([params], ctx)
        if isinstance(res, Exception):
            raise res
        return res

    run.__doc__ = run_batch.__doc__
    return run


def failed_run(traj: Any) -> PartialRunError:
    """The error of a run of a batch that did not complete (``complete`` False), with its partial trajectory."""
    return PartialRunError(f"{traj.label} run failed: {traj.error}", traj)


def simulate_runs(
    system: Any,
    law: Any,
    q0: np.ndarray,
    v0: np.ndarray,
    params: dict[str, Any],
    ctx: Context,
    *,
    signals: Callable[..., dict[str, Any]],
    keys: tuple[str, ...],
    label: str = "mujoco",
) -> list[tuple[dict[str, np.ndarray], Any] | PartialRunError]:
    """The runs of a batched study in one :func:`eqv.sim.simulate_batch` (``t_final``, ``dt`` and
    ``record_every`` from ``params``, streamed to ``ctx``'s sinks for ``label``): per run, its recorded
    signals ``keys`` with ``t`` and its Trajectory, or the error of a run that did not complete."""
    from eqv.sim import simulate_batch

    trajs = simulate_batch(
        system,
        law,
        q0=q0,
        v0=v0,
        t_final=params["t_final"],
        dt=params["dt"],
        record_every=params["record_every"],
        signals=signals,
        sinks=ctx.sinks_for(label),
        progress=ctx.progress,
        label=label,
    )
    return [({**{k: tr[k] for k in keys}, "t": tr.t}, tr) if tr.complete else failed_run(tr) for tr in trajs]


def results_per_run(
    runs: list[dict[str, Any]], outcomes: list[Any], result: Callable[[dict[str, Any], Any], StudyResult]
) -> list[StudyResult | Exception]:
    """A batched run's results: ``result(params, outcome)`` per run, where an outcome that is an exception
    stays that run's, and a result that raises (a metric undefined for that run) is that run's error only."""
    out: list[StudyResult | Exception] = []
    for p, outcome in zip(runs, outcomes):
        if isinstance(outcome, Exception):
            out.append(outcome)
            continue
        try:
            out.append(result(p, outcome))
        except Exception as exc:
            out.append(exc)
    return out


def register(study: Study) -> Study:
    """Add ``study`` to the registry (its name must be new)."""
    if study.name in REGISTRY:
        raise ValueError(f"study {study.name!r} is registered twice")
    REGISTRY[study.name] = study
    return study


def get(name: str) -> Study:
    """The registered study called ``name``; ValueError listing the known names otherwise."""
    from eqv.lab.studies import load_all

    if name not in REGISTRY:  # discovery (a scan of the package) only for a study not imported yet
        load_all()
    try:
        return REGISTRY[name]
    except KeyError:
        raise InputError(f"unknown study {name!r}; expected one of: {', '.join(sorted(REGISTRY))}") from None
