"""Chapter IV studies for many parameter sets at once: a study's ``run_batch`` (:attr:`Study.run_batch`).

The parameter sets of one call differ only in their initial state (:data:`BATCH_OVER`), so every run of
the study's own scenario has one law for all of them: each such run is made for all the sets in one
batch (:func:`eqv.vscmg.run_mujoco_batch`, each row the run alone, bit for bit), the runs of the other
scenarios its statements compare with (their registered parameters, the same for every set) once, and
then each set's result as the study's ``run`` makes it from its :class:`~eqv.lab.studies.chapter4.TextRuns`.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np

from eqv.lab.studies.chapter4 import TextRuns, _scenario_study, common_params, pyramid_model_params
from eqv.lab.studies.registry import Context, StudyResult, failed_run
from eqv.sim import Trajectory
from eqv.vscmg import make_plant, run_mujoco_batch

#: The parameters a Chapter IV batch may differ in: the initial state.
BATCH_OVER = ("sigma0", "omega0", "gamma0_deg", "gamma_dot0")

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
    trs = [TextRuns(q["pyramid"], ctx, own=(name, q), plant=plant) for q in ps]
    failed: dict[int, Trajectory] = {}
    for run in runs:
        if not trs[0].owns(run):  # another scenario's registered run: the same for every set
            for tr in trs[1:]:
                tr.adopt(run, trs[0].get(run))
            continue
        starts = [tr.start(run) for tr in trs]  # one law: the sets differ in their initial state only
        p = trs[0].params(_scenario_study(run))
        recorded = run_mujoco_batch(
            plant,
            starts[0][0],
            np.array([s[1] for s in starts]),
            np.array([s[2] for s in starts]),
            t_final=p["t_final"],
            dt=p["dt"],
            record_every=p["record_every"],
            servo_gain=p["servo_gain"],
        )
        for i, (tr, r) in enumerate(zip(trs, recorded)):
            if isinstance(r, Trajectory):
                failed.setdefault(i, r)
            else:
                tr.adopt(run, r)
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
