"""Flat names: a study's runs (``dict[str, Trajectory]``) as the one-level arrays of ``trajectory.npz``
and the columns of a sweep's Parquet trajectories. Nothing else names a signal by a flat string.

The rule (:func:`flat_arrays`):

- ``t`` is the shared time: the main run's (:attr:`~eqv.lab.studies.results.StudyResult.main`), else the
  first run's;
- the main run's signals keep their own names (``sigma``), every other run's are ``<run>_<signal>``
  (``eqv_T``, ``cmg_gamma``);
- a run on a time grid of its own (not equal to ``t``) also writes ``<run>_t``.

A run's signals are written as they are: a study keeps in its runs what its figures and files need
(the loop's raw ``q``, ``v``, ``tau`` only where it wants them).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from eqv.errors import InputError
from eqv.sim.records import Trajectory


def shared_time(runs: Mapping[str, Trajectory], main: str | None = None) -> np.ndarray:
    """The time every run is drawn against unless it has its own: the main run's, else the first run's."""
    if not runs:
        raise InputError("a study result needs at least one run (got none)")
    if main is not None and main not in runs:
        raise InputError(f"main run {main!r} is not one of the runs {sorted(runs)}")
    return np.asarray(runs[main].t if main is not None else next(iter(runs.values())).t)


def flat_name(run: str, signal: str, main: str | None = None) -> str:
    """The flat name of ``signal`` of ``run``: the signal's own for the main run, else ``<run>_<signal>``."""
    return signal if run == main else f"{run}_{signal}"


def flat_arrays(runs: Mapping[str, Trajectory], main: str | None = None) -> dict[str, np.ndarray]:
    """The runs as one flat dict (module docstring), e.g. for ``trajectory.npz``.

    Parameters
    ----------
    runs : mapping of run name -> Trajectory
        A study's runs, in the order they are written.
    main : str, optional
        The run whose signals keep their own names (None: every run is prefixed).

    Returns
    -------
    dict of str -> ndarray
        ``t`` first, then each run's signals in order.
    """
    t = shared_time(runs, main)
    out: dict[str, np.ndarray] = {"t": t}
    for name, tr in runs.items():
        own = np.asarray(tr.t)
        if name != main and (own.shape != t.shape or not np.array_equal(own, t)):
            out[f"{name}_t"] = own
        for k, v in tr.signals.items():
            key = flat_name(name, k, main)
            if key in out:
                raise InputError(f"run {name!r}: signal {k!r} is written as {key!r}, a name another run already has")
            out[key] = v
    return out


def flat_columns(traj: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """A flat trajectory dict (:func:`flat_arrays`) as flat float columns: ``t``, each signal with
    ``len(t)`` rows as ``name`` (one component) or ``name[j]`` (components of the row flattened,
    row-major)."""
    t = np.asarray(traj["t"], float)
    cols: dict[str, np.ndarray] = {"t": t}
    for k, v in traj.items():
        a = np.asarray(v)
        if k == "t" or a.dtype.kind not in "fiub" or a.ndim == 0 or a.shape[0] != t.shape[0]:
            continue
        flat = a.reshape(a.shape[0], -1).astype(float)
        if flat.shape[1] == 1:
            cols[k] = flat[:, 0]
        else:
            for j in range(flat.shape[1]):
                cols[f"{k}[{j}]"] = flat[:, j]
    return cols
