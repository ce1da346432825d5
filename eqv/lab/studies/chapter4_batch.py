"""Chapter IV studies for many parameter sets at once: a study's ``run_batch`` (:attr:`Study.run_batch`).

The parameter sets of one call differ only in their initial state and the laws' gains and constants
(:data:`BATCH_OVER`; the model, the step, the duration and the servo are the same). Each run of the
study's own scenario is made for all the sets in batches (:func:`eqv.vscmg.run_mujoco_batch`, each row the
run alone, bit for bit): one batch per law (the sets whose law of that run is the same, packed parameters
and all: a sweep over the CMG's alpha0 runs the VSCMG law once per initial state, not once per alpha0), and
a set whose law and initial state equal another's shares that run (and what the results compute alike,
:meth:`~eqv.lab.studies.chapter4.TextRuns.once`: the velocity-level model's run). The runs of the other scenarios its
statements compare with (their registered parameters, the same for every set) are made once; then each
set's result as the study's ``run`` makes it from its :class:`~eqv.lab.studies.chapter4.TextRuns`.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from eqv.lab.studies.chapter4 import TextRuns, _scenario_study, common_params, pyramid_model_params
from eqv.lab.studies.registry import Context, StudyResult, failed_run
from eqv.sim import Trajectory
from eqv.vscmg import make_plant, run_mujoco_batch

#: The parameters a Chapter IV batch may differ in: the initial state and the laws' gains and constants
#: (Table 4.1's, the CMG baseline's (4.93)-(4.95), the null motions' (4.91)).
BATCH_OVER = (
    *("sigma0", "omega0", "gamma0_deg", "gamma_dot0", "Omega0"),
    *("K", "P", "K_gd", "Ws0", "Wg", "mu", "alpha0", "O0", "dP0"),
    *("Ws", "k_e", "a_RW", "a_CMG", "Omega_f_factor", "gamma_f_deg"),
)

Result = Callable[[TextRuns, dict[str, Any]], StudyResult]
Rows = list[StudyResult | Exception]


def batched(
    name: str, runs: Sequence[str], result: Result, check: Callable[[dict[str, Any]], None] | None = None
) -> Callable[[list[dict[str, Any]], Context], Rows]:
    """The ``run_batch`` of the study ``name``: ``runs`` (the recorded runs its statements need, as
    :meth:`TextRuns.get` names them) for every parameter set, then ``result(text_runs, params)`` of each.
    ``check(params)`` (the study's input checks) comes first: a set it refuses, or whose run fails, or
    whose result raises, gets that exception or the failed run's error as its row (as a sweep of ``run``
    would)."""

    def run_batch(params: list[dict[str, Any]], ctx: Context) -> Rows:
        out: dict[int, StudyResult | Exception] = {}
        ok: list[tuple[int, dict[str, Any]]] = []
        for i, q in enumerate(params):
            try:
                p = common_params(q)
                if check is not None:
                    check(p)
                ok.append((i, p))
            except Exception as exc:  # noqa: BLE001  (the set's own input error is its row)
                out[i] = exc
        if ok:
            out.update(zip((i for i, _ in ok), _batch(name, runs, result, [p for _, p in ok], ctx)))
        return [out[i] for i in range(len(params))]

    return run_batch


def _batch(name: str, runs: Sequence[str], result: Result, ps: list[dict[str, Any]], ctx: Context) -> Rows:
    """:func:`batched`'s runs and results for the checked parameter sets ``ps``."""
    plant = make_plant(pyramid_model_params(ps[0]["pyramid"]))
    shared: dict[Any, Any] = {}  # what the sets' results compute alike (TextRuns.once)
    trs = [TextRuns(q["pyramid"], ctx, own=(name, q), plant=plant, shared=shared) for q in ps]
    failed: dict[int, Trajectory] = {}
    for run in runs:
        if not trs[0].owns(run):  # another scenario's registered run: the same for every set
            for tr in trs[1:]:
                tr.adopt(run, trs[0].get(run))
            continue
        starts = [tr.start(run) for tr in trs]
        p = trs[0].params(_scenario_study(run))
        for law_sets in _by_law(starts).values():
            firsts = list(dict.fromkeys(law_sets.values()))  # a set's run: its law's first set of its start
            recorded = run_mujoco_batch(
                plant,
                starts[firsts[0]][0],
                np.array([starts[i][1] for i in firsts]),
                np.array([starts[i][2] for i in firsts]),
                t_final=p["t_final"],
                dt=p["dt"],
                record_every=p["record_every"],
                servo_gain=p["servo_gain"],
            )
            made = dict(zip(firsts, recorded))
            for i, first in law_sets.items():
                r = made[first]
                if isinstance(r, Trajectory):
                    failed.setdefault(i, r)
                else:
                    trs[i].adopt(run, dict(r))
    out: Rows = []
    for i, (tr, q) in enumerate(zip(trs, ps)):
        if i in failed:
            out.append(failed_run(failed[i]))
            continue
        try:
            out.append(result(tr, q))
        except Exception as exc:  # noqa: BLE001  (one set's error is that row's, as in a sweep of run)
            out.append(exc)
    return out


def _by_law(starts: list[tuple[Any, np.ndarray, np.ndarray]]) -> dict[Any, dict[int, int]]:
    """The sets of one run grouped by law (a steering law's kind and packed parameters; any other law is
    its own group), each set mapped to the first set of its group with the same initial state (q0, v0)."""
    groups: dict[Any, dict[int, int]] = {}
    firsts: dict[Any, int] = {}
    for i, (law, q0, v0) in enumerate(starts):
        key = law_key(law)
        start = (key, np.asarray(q0, float).tobytes(), np.asarray(v0, float).tobytes())
        groups.setdefault(key, {})[i] = firsts.setdefault(start, i)
    return groups


def law_key(law: Any) -> Any:
    """What tells two laws apart: a steering law's kind, null-motion code and packed parameters (all its
    command depends on); any other law is only equal to itself."""
    params = getattr(law, "params", None)
    if isinstance(params, np.ndarray) and hasattr(law, "kind"):
        return (law.kind, getattr(law, "null_code", 0), params.tobytes())
    return id(law)
