"""What a run records and hands on: :class:`Trajectory` (the one result type), the :class:`Sink`
protocol with :class:`RunInfo` and :class:`Chunk`, the :class:`Recorder` of a single run and the
preallocated recorder of a batch, and the memory-budget checks of both.

The memory rule (:func:`check_recording`): a run's recording (all the runs of a batch together) may
take at most the memory budget, which is the smaller of ``memory_budget`` (the argument of
:func:`~eqv.sim.simulate`; default ``EQV_MEMORY_BUDGET`` bytes, else 2 GiB) and half the memory
available when the run starts (``MemAvailable`` of ``/proc/meminfo``; where there is none, half the
physical memory, ``os.sysconf``). A run is checked twice: before anything is allocated, from the
samples it will record (``t_final``, ``dt``, ``record_every``) and a floor of a sample's size (its
time, q, v, tau and body poses), and after its first recorded sample, from that sample's real size
(the study's signals included). Either refusal is an :class:`~eqv.errors.InputError` with the
estimate, the budget and how to lower the estimate.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Protocol, Sequence

import mujoco
import numpy as np

from eqv.errors import InputError

# ----------------------------------------------------------------------------- protocols and records
#: Names the loop records itself; a signal function may not return them.
RESERVED_SIGNALS = frozenset({"t", "q", "v", "tau", "y"})

#: Recording keys of the body poses (never a signal name).
_XPOS, _XQUAT = " xpos", " xquat"


@dataclass(frozen=True)
class RunInfo:
    """What a sink learns when a run opens (``model`` is None for a model without MuJoCo bodies)."""

    label: str
    model: mujoco.MjModel | None
    body_names: tuple[str, ...]
    dt: float
    record_dt: float
    n_records: int


@dataclass
class Chunk:
    """Consecutive recorded rows: times, named signals (leading axis = row) and body poses."""

    t: np.ndarray
    signals: dict[str, np.ndarray]
    xpos: np.ndarray  # (k, nbody, 3) world positions of body frames
    xquat: np.ndarray  # (k, nbody, 4) body-to-world quaternions, scalar first


class Sink(Protocol):
    """A consumer of recorded chunks (e.g. the Rerun viewer sink in :mod:`viz`)."""

    def open(self, info: RunInfo) -> None: ...

    def write(self, chunk: Chunk) -> None: ...

    def close(self) -> None: ...


@dataclass
class Trajectory:
    """A recorded run, whatever produced it.

    Attributes
    ----------
    label : str
        The run's name (e.g. ``"mujoco"``, ``"eqv"``, ``"cmg"``).
    t : ndarray (k,)
        Recorded times.
    signals : dict of str -> ndarray
        ``q``, ``v``, ``tau`` (``y`` for ODE models) and the caller's named signals, leading axis = row.
    xpos, xquat : ndarray (k, nbody, 3|4)
        Body poses (empty body axis for a model without MuJoCo bodies).
    steps : int
        Steps taken (fixed step) or accepted (adaptive).
    complete : bool
        False for the partial trajectory of a failed run.
    stopped_early : bool
        True when the stop condition ended the run.
    evaluations : int
        Right-hand-side (or control-law) evaluations.
    error : str or None
        Why a run of a batch failed (None for a run that did not fail).
    """

    label: str
    t: np.ndarray
    signals: dict[str, np.ndarray]
    xpos: np.ndarray
    xquat: np.ndarray
    body_names: tuple[str, ...]
    steps: int
    complete: bool = True
    stopped_early: bool = False
    evaluations: int = 0
    error: str | None = None

    @classmethod
    def of(cls, label: str, t: Any, **signals: Any) -> Trajectory:
        """A trajectory of signals computed rather than simulated (an ODE study, a table over a gain):
        ``t`` and named arrays with ``len(t)`` rows, no body poses, one step per recorded interval.

        Examples
        --------
        >>> tr = Trajectory.of("reference", [0.0, 1.0], V=[2.0, 1.0])
        >>> tr["V"].tolist(), tr.xpos.shape
        ([2.0, 1.0], (2, 0, 3))
        """
        t = np.asarray(t, dtype=float)
        if t.ndim != 1:
            raise InputError(f"run {label!r}: t must be a 1-d array of times, got shape {t.shape}")
        arrays = {k: np.asarray(v) for k, v in signals.items()}
        bad = {k: a.shape for k, a in arrays.items() if a.ndim == 0 or a.shape[0] != len(t)}
        if bad:
            raise InputError(f"run {label!r}: every signal needs len(t) = {len(t)} rows, got shapes {bad}")
        n = len(t)
        return cls(label, t, arrays, np.zeros((n, 0, 3)), np.zeros((n, 0, 4)), (), max(n - 1, 0))

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "t":
            return self.t
        return self.signals[name]

    def arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """``t`` and every signal as a flat dict (names prefixed), e.g. for ``trajectory.npz``."""
        out = {f"{prefix}t": self.t}
        out.update({f"{prefix}{k}": v for k, v in self.signals.items()})
        return out


class Recorder:
    """Collects rows in memory and forwards them to sinks in chunks of ``chunk_size`` rows."""

    def __init__(self, info: RunInfo, sinks: Sequence[Sink] = (), chunk_size: int = 512) -> None:
        self.info, self.sinks, self.chunk_size = info, list(sinks), chunk_size
        self._t: list[float] = []
        self._sig: dict[str, list[np.ndarray]] = {}
        self._xpos: list[np.ndarray] = []
        self._xquat: list[np.ndarray] = []
        self._sent = 0
        for s in self.sinks:
            s.open(info)

    def add(self, t: float, signals: dict[str, Any], xpos: np.ndarray, xquat: np.ndarray) -> None:
        """Append one recorded row (the names must stay the same through the run)."""
        if self._t and set(signals) != set(self._sig):
            raise InputError(f"signal names changed during the run: {sorted(signals)} vs {sorted(self._sig)}")
        self._t.append(t)
        for k, v in signals.items():
            self._sig.setdefault(k, []).append(np.array(v, dtype=float))
        self._xpos.append(xpos.copy())
        self._xquat.append(xquat.copy())
        if len(self._t) - self._sent >= self.chunk_size:
            self.flush()

    def _slice(self, a: int, b: int) -> Chunk:
        return Chunk(
            np.asarray(self._t[a:b]),
            {k: np.stack(v[a:b]) for k, v in self._sig.items()},
            np.stack(self._xpos[a:b]),
            np.stack(self._xquat[a:b]),
        )

    def flush(self) -> None:
        """Hand the rows not yet sent to the sinks."""
        n = len(self._t)
        if n > self._sent and self.sinks:
            chunk = self._slice(self._sent, n)
            for s in self.sinks:
                s.write(chunk)
        self._sent = n

    def close(self) -> None:
        """Flush and close every sink."""
        self.flush()
        for s in self.sinks:
            s.close()

    def trajectory(
        self, steps: int, *, complete: bool, stopped_early: bool = False, evaluations: int = 0
    ) -> Trajectory:
        """The rows recorded so far as a :class:`Trajectory`."""
        n = len(self._t)
        if n == 0:
            nb = len(self.info.body_names)
            return Trajectory(
                self.info.label,
                np.zeros(0),
                {},
                np.zeros((0, nb, 3)),
                np.zeros((0, nb, 4)),
                self.info.body_names,
                steps,
                complete,
                stopped_early,
                evaluations,
            )
        c = self._slice(0, n)
        return Trajectory(
            self.info.label,
            c.t,
            c.signals,
            c.xpos,
            c.xquat,
            self.info.body_names,
            steps,
            complete,
            stopped_early,
            evaluations,
        )


@dataclass
class Observation:
    """A plant's state completed for recording: (q, v), the applied force, poses, and ``extra``
    (the ``MjData`` after ``mj_forward`` for MuJoCo plants, the ODE state y for ODE models)."""

    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    xpos: np.ndarray
    xquat: np.ndarray
    extra: Any


class _BatchRecorder:
    """Preallocated recording of B runs: (n_records, B, ...) arrays, one row count per run, sinks per run."""

    def __init__(
        self,
        n: int,
        n_records: int,
        infos: list[RunInfo],
        sinks: dict[int, list[Sink]],
        budget: int,
        chunk_size: int = 512,
    ) -> None:
        self.n, self.n_records, self.infos, self.sinks = n, n_records, infos, sinks
        self.budget, self.chunk_size = budget, chunk_size
        self.t = np.zeros(n_records)
        self.arrays: dict[str, np.ndarray] = {}
        self.rows = np.zeros(n, dtype=np.int64)
        self._sent = np.zeros(n, dtype=np.int64)
        self._r = 0
        for i, ss in sinks.items():
            for s in ss:
                s.open(infos[i])

    def add(self, t: float, ids: np.ndarray, row: dict[str, np.ndarray]) -> None:
        r = self._r
        if r == 0:
            per_row = sum(np.asarray(a, dtype=float).nbytes for a in row.values()) * self.n // max(len(ids), 1) + 8
            label = self.infos[0].label if self.n == 1 else f"{self.infos[0].label} (batch of {self.n})"
            check_recording(label, self.n_records, per_row, self.budget)
            for k, a in row.items():
                a = np.asarray(a, dtype=float)
                self.arrays[k] = np.zeros((self.n_records, self.n, *a.shape[1:]))
        elif set(row) != set(self.arrays):
            raise InputError(f"signal names changed during the run: {sorted(row)} vs {sorted(self.arrays)}")
        self.t[r] = t
        full = len(ids) == self.n
        for k, a in row.items():
            if full:
                self.arrays[k][r] = a
            else:
                self.arrays[k][r, ids] = a
        self.rows[ids] = r + 1
        self._r = r + 1
        for i in self.sinks:
            if self.rows[i] - self._sent[i] >= self.chunk_size:
                self.flush(i)

    def flush(self, i: int) -> None:
        a, b = int(self._sent[i]), int(self.rows[i])
        if b > a and self.sinks.get(i):
            sig = {k: v[a:b, i] for k, v in self.arrays.items() if k not in (_XPOS, _XQUAT)}
            chunk = Chunk(self.t[a:b].copy(), sig, self.arrays[_XPOS][a:b, i], self.arrays[_XQUAT][a:b, i])
            for s in self.sinks[i]:
                s.write(chunk)
        self._sent[i] = b

    def close(self) -> None:
        for i, ss in self.sinks.items():
            self.flush(i)
            for s in ss:
                s.close()
        self.sinks = {}

    def trajectory(
        self, i: int, steps: int, *, complete: bool, stopped: bool, evaluations: int, error: str | None
    ) -> Trajectory:
        k = int(self.rows[i])
        info = self.infos[i]
        nb = len(info.body_names)
        if self.arrays:
            t = self.t[:k].copy()
            sig = {name: a[:k, i] for name, a in self.arrays.items() if name not in (_XPOS, _XQUAT)}
            xpos, xquat = self.arrays[_XPOS][:k, i], self.arrays[_XQUAT][:k, i]
        else:  # nothing recorded
            t, sig, xpos, xquat = np.zeros(0), {}, np.zeros((0, nb, 3)), np.zeros((0, nb, 4))
        return Trajectory(
            info.label, t, sig, xpos, xquat, info.body_names, steps, complete, stopped, evaluations, error
        )


def _body_names(model: mujoco.MjModel | None) -> tuple[str, ...]:
    if model is None:
        return ()
    return tuple(model.body(i).name or f"body{i}" for i in range(model.nbody))


def count(n: int) -> str:
    """A count for a message: ``30,001``; in powers of ten from 1e15 (``3e+302``)."""
    return f"{n:,}" if n < 10**15 else f"{float(n):.3g}"


def available_memory() -> int | None:
    """Bytes of memory available now: ``MemAvailable`` of ``/proc/meminfo``, else the physical memory
    (``os.sysconf``), else None (nothing known)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):  # pragma: no cover - not POSIX
        return None


#: Recordings up to this size (bytes) are within the budget without reading the available memory.
_SMALL_RECORDING = 64 * 1024**2


def effective_budget(budget: int) -> tuple[int, str]:
    """The bytes a recording may take under the memory rule (module docstring), and how it was set."""
    avail = available_memory()
    if avail is not None and avail // 2 < budget:
        return avail // 2, f"half the {avail / 1e9:.3g} GB of memory available"
    return budget, "EQV_MEMORY_BUDGET or memory_budget"


#: How a refused recording is made smaller (:func:`check_recording`), for a fixed-step run.
LOWER_FIXED_STEP = "lower t_final, or raise dt or record_every"


def check_recording(
    label: str,
    n_records: int,
    per_row: int,
    budget: int,
    *,
    run: str = "",
    floor: bool = False,
    lower: str = LOWER_FIXED_STEP,
) -> None:
    """Refuse a recording of ``n_records`` samples of ``per_row`` bytes (all runs) over the memory budget.

    ``run`` says where the count comes from (steps, t_final, dt, record_every), ``lower`` how to make it
    smaller; ``floor`` marks ``per_row`` as a lower bound (the check made before anything is allocated).
    """
    need = per_row * n_records
    if need <= min(budget, _SMALL_RECORDING):  # the common case: no look at the system's memory
        return
    limit, why = effective_budget(budget)
    if need <= limit:
        return
    at_least = "at least " if floor else ""
    raise InputError(
        f"{label}: the recording would need {at_least}{need / 1e9:.3g} GB ({count(n_records)} samples of {at_least}"
        f"{per_row / 1e3:.3g} kB{'; ' + run if run else ''}) but the memory budget is {limit / 1e9:.3g} GB ({why}); "
        f"{lower} (or set EQV_MEMORY_BUDGET in bytes)"
    )


def _check_budget(row: dict[str, Any], obs: Observation, n_records: int, budget: int, label: str) -> None:
    """Refuse a run whose recording would exceed ``budget`` bytes (estimated from its first row)."""
    per_row = sum(np.asarray(v, dtype=float).nbytes for v in row.values()) + obs.xpos.nbytes + obs.xquat.nbytes + 8
    check_recording(label, n_records, per_row, budget)
