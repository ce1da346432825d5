"""The stepping loop of MuJoCo runs, one or many (:func:`_batch_loop`): steps, switches, records,
stop conditions, stop requests, progress and per-run failures, with the batched signal functions
(:func:`_batch_signals`).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from eqv.errors import InputError, RunInterrupted, SimulationError
from eqv.sim.batch import BatchPlant
from eqv.sim.records import _XPOS, _XQUAT, RESERVED_SIGNALS, Trajectory, _BatchRecorder
from eqv.sim.stops import StopRequest

#: Most steps between two checks of the stop request (the steps between records are taken in one call).
_CHUNK = 256


def _batch_loop(
    plant: BatchPlant,
    recorder: _BatchRecorder,
    *,
    nsteps: int,
    dt: float,
    record_every: int,
    signals: Callable[..., dict[str, Any]] | None,
    stop: Callable[..., Any] | None,
    single: bool,
    request: StopRequest,
    label: str,
    progress: bool,
) -> tuple[list[Trajectory], dict[int, tuple[int, BaseException]], BaseException | None]:
    """The stepping loop of MuJoCo runs (one or many): steps, switches, records, stops, failures.

    Returns the trajectories, the failures {run: (completed steps, exception)} and the exception that
    ended the whole loop early (a stop request, or an error in the caller's signal/stop functions).
    """
    n = plant.n
    switched = plant.switched
    active = np.arange(n)
    steps = np.zeros(n, dtype=np.int64)
    stopped = np.zeros(n, dtype=bool)
    failures: dict[int, tuple[int, BaseException]] = {}
    engine = plant.engine

    def fail(fails: dict[int, Any], step: int, at: dict[int, int] | None = None) -> np.ndarray:
        for i, exc in fails.items():
            done = step if at is None else at.get(i, step)
            failures.setdefault(i, (done, exc if isinstance(exc, BaseException) else SimulationError(str(exc))))
        return np.array(sorted(fails), dtype=int)

    def record(step: int, ids: np.ndarray) -> np.ndarray:
        """Record the runs ids at step; returns the runs that go on (not failed, not stopped)."""
        t = step * dt
        q, v, tau = plant.observe(ids, t, switched)
        bad = plant.take_failures()
        finite = np.isfinite(q.sum(axis=1) + v.sum(axis=1))
        if not finite.all():
            for k in np.flatnonzero(~finite):
                bad.setdefault(int(ids[k]), SimulationError(f"state became non-finite at t = {t:.6g}"))
        if bad:
            ok = ~np.isin(ids, fail(bad, step))
            ids, q, v, tau = ids[ok], q[ok], v[ok], tau[ok]
        row: dict[str, Any] = {"q": q, "v": v, "tau": tau}
        if signals is not None and len(ids):
            if single:
                extra = signals(t, q[0], v[0], tau[0], engine.fields(ids))
                vals = {name: np.asarray(x, dtype=float)[None] for name, x in extra.items()}
            else:
                vals, keep, errors = _batch_signals(signals, t, q, v, tau, ids, engine)
                if errors:  # the runs whose signals raise fail; the others are recorded
                    fail(errors, step)
                    ids, q, v = ids[keep], q[keep], v[keep]
                    row = {k: x[keep] for k, x in row.items()}
            clash = RESERVED_SIGNALS.intersection(vals)
            if clash:
                raise InputError(f"signals may not return the loop's own names {sorted(clash)}")
            row.update(vals)
        row[_XPOS], row[_XQUAT] = engine.poses(ids)
        if len(ids):
            recorder.add(t, ids, row)
        if stop is not None and len(ids):
            if single:
                halt = np.array([bool(stop(t, q[0], v[0]))])
            else:
                halt = np.asarray(stop(t, q, v), dtype=bool).reshape(len(ids))
            stopped[ids[halt]] = True
            ids = ids[~halt]
        return ids

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=nsteps, desc=label, unit="step", leave=False, mininterval=0.5)
    step = shown = 0
    ended: BaseException | None = None
    try:
        active = record(0, active)
        while step < nsteps and active.size:
            if plant.multi_step:  # the steps up to the next record in one compiled call
                chunk = min(record_every - step % record_every, nsteps - step, _CHUNK)
                try:
                    plant.advance(active, step, chunk, dt, switched)
                except Exception:  # a single run's law raised: the steps it completed count
                    steps[active] = step + plant.stepped
                    raise
            else:
                chunk = 1
                plant.step(active, step * dt, dt, switched)
            step += chunk
            bad = plant.take_failures()
            if bad:
                gone = fail(bad, step - 1, plant.take_failure_steps())
                active = active[~np.isin(active, gone)]
            steps[active] = step
            if active.size and (step % record_every == 0 or step == nsteps):
                active = record(step, active)
            if request.is_set():  # a stop request: keep the states reached, then end the runs
                if active.size and not (step % record_every == 0 or step == nsteps):
                    record(step, active)
                ended = RunInterrupted(
                    f"{label} run interrupted at step {step} (t = {step * dt:.6g} s)", None, request.signum
                )
                break
            if bar is not None and step - shown >= 1000:
                bar.update(step - shown)
                shown = step
    except Exception as exc:  # an error of the caller's signal or stop function: ends every run
        ended = exc
    finally:
        recorder.close()
        if bar is not None:
            bar.close()
    out = []
    for i in range(n):
        f = failures.get(i)
        done = ended is None and f is None
        out.append(
            recorder.trajectory(
                i,
                int(f[0]) if f is not None else int(steps[i]),
                complete=done,
                stopped=bool(stopped[i]),
                evaluations=int(plant.evaluations[i]) + (plant._one.evaluations if plant._one is not None else 0),
                error=None if f is None else str(f[1]),
            )
        )
    return out, failures, ended


def _batch_signals(
    signals: Callable[..., dict[str, Any]],
    t: float,
    q: np.ndarray,
    v: np.ndarray,
    tau: np.ndarray,
    ids: np.ndarray,
    engine: Any,
) -> tuple[dict[str, np.ndarray], np.ndarray, dict[int, BaseException]]:
    """The batched signals of the runs ids: (values, kept rows, {run: exception}). When the call raises,
    the runs are called one at a time and the ones that raise fail alone; when every run raises, the
    error is the caller's and propagates."""

    def call(rows: np.ndarray | slice) -> dict[str, np.ndarray]:
        extra = signals(t, q[rows], v[rows], tau[rows], engine.batch_fields(ids[rows]))
        return {name: np.asarray(x, dtype=float) for name, x in extra.items()}

    def shaped(vals: dict[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
        for name, x in vals.items():
            if x.shape[:1] != (k,):
                raise InputError(f"batched signal {name!r} must have a leading run axis of {k}, got {x.shape}")
        return vals

    try:
        every = call(slice(None))
    except Exception as exc:
        if len(ids) == 1:
            raise
        first: BaseException = exc
    else:
        return shaped(every, len(ids)), np.ones(len(ids), dtype=bool), {}
    parts: list[dict[str, np.ndarray]] = []
    keep = np.zeros(len(ids), dtype=bool)
    errors: dict[int, BaseException] = {}
    for r in range(len(ids)):
        try:
            one = call(slice(r, r + 1))
        except Exception as e:
            errors[int(ids[r])] = e
            continue
        parts.append(shaped(one, 1))  # a wrong shape is the caller's error, not the run's
        keep[r] = True
    if not parts:
        raise first
    return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}, keep, errors
