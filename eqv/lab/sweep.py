"""Sweeps: a study run over a parameter space, in parallel, into a Parquet run table that survives faults.

Runs are cut into chunks; each chunk is one task for an executor (:mod:`eqv.lab.executor`: local
worker processes by default, a Dask cluster with ``scheduler``). Each finished chunk is written as a
part file ``DIR/parts/part-NNNNNN.parquet`` (atomically), so a crash loses at most the chunks in
flight; ``resume`` skips the runs already in parts; SIGINT / SIGTERM stop submitting and reach the
workers, whose running chunks stop at their next step and return the runs they finished (kept; the
interrupted ones are left for ``resume``). Workers die with the sweep's process, however it dies, and
do not hold its lock (``DIR/.sweep.lock``; a lock left for a dead process is taken over). ``DIR/runs.parquet`` is the whole table, ``DIR/sweep.json``
the spec, package versions, git revision and host.

The spec and its expansion are :mod:`eqv.lab.sweep_spec`; the run table, its part files and the
manifest :mod:`eqv.lab.sweep_table`.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path
from typing import Any

from eqv.errors import InputError, RunInterrupted
from eqv.lab.rundir import DirectoryLock, describe_os_error, write_text_atomic
from eqv.lab.sweep_spec import MAX_RUNS, SweepSpec, count_runs, expand, parse_assignments, read_rows
from eqv.lab.sweep_table import (
    BASE_COLUMNS,
    done_ids,
    environment,
    finish_row,
    read_manifest,
    read_table,
    read_table_parts,
    row_of,
    write_part,
    write_table,
)

#: The sweep API in one place (``from eqv.lab import sweep``): the spec and its expansion
#: (:mod:`eqv.lab.sweep_spec`), running it (here) and its run table (:mod:`eqv.lab.sweep_table`).
__all__ = [
    "BASE_COLUMNS",
    "MAX_RUNS",
    "SweepSpec",
    "count_runs",
    "expand",
    "parse_assignments",
    "read_manifest",
    "read_rows",
    "read_table",
    "rerun_command",
    "run",
    "run_chunk",
]


def run_chunk(study_name: str, runs: list[dict[str, Any]], traj_dir: str | None = None) -> list[dict[str, Any]]:
    """Run ``runs`` of ``study_name``; one row per finished run (an exception is a row too).

    A study with a batched run function (``Study.run_batch``) runs the chunk's runs that share their
    other parameters in one batch (its ``batch_over`` parameters differ); each row's wall time is then
    the batch's divided by its runs. Other studies run one run after another. A stop request in this
    process (SIGINT when the sweep runs here, ``workers=1``) interrupts the running run: the runs
    finished before it are returned, the interrupted and the unstarted ones are left for ``--resume``
    (an interrupted run is never a row).
    """
    from eqv.lab.studies import Context, get

    study = get(study_name)
    rows = {r["run_id"]: row_of(r) for r in runs}
    finished: list[int] = []
    try:
        if study.run_batch is not None:
            groups: dict[str, list[dict[str, Any]]] = {}
            for r in runs:
                groups.setdefault(study.batch_key(r["params"]), []).append(r)
            for group in groups.values():
                t0 = time.perf_counter()
                try:
                    results: list[Any] = list(study.run_batch([r["params"] for r in group], Context(progress=False)))
                except RunInterrupted:
                    raise
                except Exception as exc:  # the batch as a whole raised: every run of it is an error row
                    results = [exc] * len(group)
                wall = (time.perf_counter() - t0) / len(group)
                for r, res in zip(group, results):
                    finish_row(rows[r["run_id"]], res, r["run_id"], traj_dir)
                    rows[r["run_id"]]["wall_time_s"] = wall
                    finished.append(r["run_id"])
        else:
            for r in runs:
                t0 = time.perf_counter()
                try:
                    res = study.run(r["params"], Context(progress=False))
                except RunInterrupted:
                    raise
                except Exception as exc:
                    res = exc
                finish_row(rows[r["run_id"]], res, r["run_id"], traj_dir)
                rows[r["run_id"]]["wall_time_s"] = time.perf_counter() - t0
                finished.append(r["run_id"])
    except RunInterrupted:
        pass  # a stop request: keep what finished; the sweep loop stops submitting (STOP is set)
    return [rows[i] for i in finished]


def _chunk_size(n: int, workers: int, batched: bool) -> int:
    """Runs per task: a few tasks per worker (balance, little lost to a crash); for a batched study
    up to 128 runs a task, so one batch amortises the loop's per-step work over many runs."""
    if n == 0:
        return 1
    return max(1, min(128 if batched else 32, math.ceil(n / ((2 if batched else 4) * workers))))


def run(
    spec: SweepSpec,
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    keep_trajectories: bool = False,
    progress: bool = True,
    echo: Any = print,
    view: Any = None,
) -> Any:
    """Run a sweep into ``out_dir`` and return its run table (a ``pyarrow.Table``, one row per run).

    Parameters
    ----------
    spec : SweepSpec
        The study and its parameter space.
    out_dir : path
        ``runs.parquet``, ``parts/``, ``sweep.json`` (and ``trajectories/`` with ``keep_trajectories``).
    workers : int, optional
        Local worker processes (default: all cores).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``): the same sweep on a cluster; failed
        tasks are retried and a lost worker's tasks rerun elsewhere.
    resume : bool
        Finish an interrupted sweep of the same spec: runs already in ``parts/`` are not redone.
    view : callable, optional
        ``view() -> v`` with ``v.add(rows)`` and ``v.close()``: a live view of the rows as they are
        collected here (:mod:`eqv.lab.sweep_rerun`); made once the directory is this sweep's (locked,
        manifest written), handed the rows of a resumed sweep's earlier runs first, closed at the end.
    """
    from eqv.lab.executor import check_workers

    check_workers(workers)  # before anything is expanded or written
    runs = expand(spec, progress=progress)
    d = Path(out_dir)
    _recognise(d, spec, resume)  # before anything is written into d (the lock file included)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(describe_os_error(exc, d)) from None
    lock = DirectoryLock(d / ".sweep.lock")
    lock.acquire(what=str(d))
    try:
        return _run_locked(spec, d, runs, workers, scheduler, resume, keep_trajectories, progress, echo, view)
    finally:
        lock.release()


def _run_locked(
    spec: SweepSpec,
    d: Path,
    runs: list[dict[str, Any]],
    workers: int | None,
    scheduler: str | None,
    resume: bool,
    keep_trajectories: bool,
    progress: bool,
    echo: Any,
    view: Any,
) -> Any:
    """:func:`run` once ``d`` is locked: the manifest, the runs not yet done, the run table."""
    from eqv.lab.executor import Executor
    from eqv.lab.studies import get
    from eqv.sim import STOP

    meta_path, parts = d / "sweep.json", d / "parts"
    doc = {
        "spec": spec.as_dict(),
        "runs": len(runs),
        "environment": environment(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    _recognise(d, spec, resume)  # again under the lock: another sweep may have started meanwhile
    write_text_atomic(meta_path, json.dumps(doc, indent=2, default=str))  # the manifest first: it names the dir
    parts.mkdir(exist_ok=True)
    done = done_ids(parts) if resume else set()
    todo = [r for r in runs if r["run_id"] not in done]
    if done:
        echo(f"resuming: {len(done)} of {len(runs)} runs already done")
    traj_dir = str(d / "trajectories") if keep_trajectories else None
    live = view() if view is not None else None
    if live is not None and done:
        live.add(read_table_parts(parts).to_pylist())
    with Executor(workers=workers, scheduler=scheduler, on_signal="stop") as ex:
        size = spec.chunk or _chunk_size(len(todo), ex.workers, get(spec.study).run_batch is not None)
        chunks = [todo[i : i + size] for i in range(0, len(todo), size)]
        tasks = [(run_chunk, (spec.study, [_plain(r) for r in c], traj_dir)) for c in chunks]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(runs), initial=len(done), desc=f"sweep {spec.study}", unit="run")
        _collect(ex.map_unordered(tasks, stop=STOP), parts, live, bar)
    if live is not None:
        live.close()
    table = read_table_parts(parts)
    if STOP.is_set():
        echo(
            f"sweep stopped by {signal.Signals(STOP.signum).name}: {table.num_rows} of {len(runs)} runs kept in "
            f"{parts}; finish with --resume"
        )
        return table
    write_table(d / "runs.parquet", table)
    return table


def _collect(results: Any, parts: Path, live: Any, bar: Any) -> None:
    """Each finished chunk's rows (as they come, from local workers or a cluster) into a part file,
    then to the live view and the progress bar."""
    n_ok = n_bad = 0
    for rows in results:
        if not rows:  # a chunk interrupted before its first run finished
            continue
        write_part(parts, rows)
        if live is not None:
            live.add(rows)
        n_ok += sum(r["status"] == "ok" for r in rows)
        n_bad += sum(r["status"] != "ok" for r in rows)
        if bar is not None:
            bar.update(len(rows))
            bar.set_postfix(ok=n_ok, failed=n_bad)
    if bar is not None:
        bar.close()


def _recognise(d: Path, spec: SweepSpec, resume: bool) -> None:
    """Refuse an output directory that is not this sweep's: one holding another sweep (unless resuming
    the same spec), a malformed manifest, or a run table or parts without a manifest (``sweep.json``)."""
    meta_path, parts = d / "sweep.json", d / "parts"
    if meta_path.exists():
        old = read_manifest(meta_path)
        if not resume:
            raise InputError(f"{str(d)!r} already holds a sweep; use --resume to finish it or choose another --out")
        if old["spec"] != spec.as_dict():
            raise InputError(f"--resume: the spec differs from the one in {str(meta_path)!r}")
    elif (d / "runs.parquet").exists() or any(parts.glob("part-*.parquet")) or (d / "trajectories").exists():
        found = next(
            n for n, there in (
                ("runs.parquet", (d / "runs.parquet").exists()),
                ("parts/part-*.parquet", any(parts.glob("part-*.parquet"))),
                ("trajectories/", True),
            ) if there
        )  # fmt: skip
        raise InputError(
            f"{str(d)!r} holds {found} but no sweep.json: not a sweep this command can "
            f"{'resume' if resume else 'write into'} (its manifest is missing); choose another --out"
        )


def _plain(r: dict[str, Any]) -> dict[str, Any]:
    return {"run_id": r["run_id"], "seed": r["seed"], "params": r["params"], "set": r["set"]}


def rerun_command(study: str, row: dict[str, Any]) -> str:
    """The ``eqv run`` command that reruns one sweep row alone (its overrides of the defaults)."""
    import shlex

    sets = json.loads(row.get("overrides") or "{}")
    args = " ".join(
        f"--set {shlex.quote(f'{k}={json.dumps(v, separators=(chr(44), chr(58)))}')}" for k, v in sets.items()
    )
    return f"eqv run {study} {args}".rstrip()
