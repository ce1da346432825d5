"""The study registry: a study is a named entry (dissertation reference, parameters, a run
function that measures metrics and checks), not a script.

A study's ``run(params, ctx)`` returns a :class:`StudyResult` (:mod:`eqv.lab.studies.results`, re-exported here). The runner (:func:`eqv.lab.runner.run_study`)
writes ``results.json`` and ``trajectory.npz`` and prints the side-by-side table.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from eqv.errors import InputError, PartialRunError
from eqv.lab.studies.results import (
    CHECK_KINDS,
    CLAIM_STATUSES,
    Check,
    Row,
    StudyResult,
    claim,
    claim_over,
    limit,
    runs_of,
)
from viz.figures import FigureSpec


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
    params : a dataclass instance, or dict
        Default parameters (the dissertation's); ``--set KEY=VALUE`` overrides them. A (frozen)
        dataclass instance whose fields are :func:`param` carries each parameter's units, meaning and
        the dissertation's value with it (``eqv list NAME`` shows them); it is stored as its dict. A plain
        dict has no docs but the ones :attr:`param_docs` gives (there is no shared glossary: a name means
        what its study says, e.g. ``K`` an MRP gain or a spring stiffness).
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
        Units and meaning of the study's parameters (filled from a parameter dataclass's :func:`param`
        fields; given by hand for dict parameters): what :meth:`describe` returns.
    """

    name: str
    ref: str
    summary: str
    params: Any  # a parameter dataclass instance or a dict; a dict once constructed (__post_init__)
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
        """Units and meaning of the study's parameter ``key`` ('' if the study gives none)."""
        return self.param_docs.get(key, "")

    def batch_key(self, params: dict[str, Any]) -> str:
        """Runs with equal keys can share one :attr:`run_batch` call (their other parameters agree)."""
        return json.dumps({k: v for k, v in params.items() if k not in self.batch_over}, sort_keys=True, default=str)

    def check_params(self, params: dict[str, Any]) -> None:
        """Check that a run with ``params`` records enough samples (:func:`check_sampling`), then run
        :attr:`requires` (the study's own requirements)."""
        check_sampling(params)
        if self.requires is not None:
            self.requires(params)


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


__all__ = [
    "CHECK_KINDS",
    "CLAIM_STATUSES",
    "Check",
    "Context",
    "MIN_SAMPLES",
    "REGISTRY",
    "Row",
    "Study",
    "StudyResult",
    "check_sampling",
    "claim",
    "claim_over",
    "failed_run",
    "get",
    "later_window",
    "limit",
    "param",
    "recorded_samples",
    "register",
    "require",
    "results_per_run",
    "runs_of",
    "simulate_runs",
    "single_run",
]
