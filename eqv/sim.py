"""The one closed-loop simulation loop on MuJoCo, and the recorder with pluggable sinks.

The loop steps MuJoCo's RK4 at the study's step. The controller is evaluated as the
continuous-time law the dissertation simulates: it is installed as MuJoCo's control callback
(``mjcb_control``), which MuJoCo calls at each of the four Runge-Kutta stages with the stage's
state, so the applied generalised force is the law evaluated at every stage, not a value held over
the step (``hold=True`` gives the zero-order hold of a sampled controller instead).

Every ``record_every`` steps the state is completed with ``mj_forward`` (MuJoCo's derived quantities
after an RK4 step belong to the last stage, not to the new state), the controller output at that
state and the study's named signals are recorded together with every body's pose, and chunks are
handed to the sinks (files, or the Rerun viewer while the run is going).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

import mujoco
import numpy as np

from eqv.errors import InputError, PartialRunError, SimulationError
from eqv.system import System

Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]
SignalFn = Callable[[float, np.ndarray, np.ndarray, np.ndarray, mujoco.MjData], dict[str, Any]]
StopFn = Callable[[float, np.ndarray, np.ndarray], bool]


@dataclass(frozen=True)
class RunInfo:
    """What a sink learns when a run opens."""

    label: str
    model: mujoco.MjModel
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


class SwitchedLaw(Protocol):
    """A controller with branches (e.g. MRP vs shadow MRP feedback) that jump across a surface.

    ``switch_function(q, v)`` (a float or an array) changes sign where the law jumps or kinks
    (any component: the earliest crossing in a step is located). ``select(q, v)`` fixes the branch
    from the state at the start of a (sub)step; the law keeps that branch for every Runge-Kutta
    stage of the step, as an event-located integration keeps one set per segment.
    """

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray: ...

    def switch_function(self, q: np.ndarray, v: np.ndarray) -> float | np.ndarray: ...

    def select(self, q: np.ndarray, v: np.ndarray) -> None: ...


class Sink(Protocol):
    """A consumer of recorded chunks (e.g. the Rerun viewer sink in :mod:`viz`)."""

    def open(self, info: RunInfo) -> None: ...

    def write(self, chunk: Chunk) -> None: ...

    def close(self) -> None: ...


@dataclass
class Trajectory:
    """A recorded run: ``t``, named signals, body poses; ``complete`` is False for a partial run."""

    label: str
    t: np.ndarray
    signals: dict[str, np.ndarray]
    xpos: np.ndarray
    xquat: np.ndarray
    body_names: tuple[str, ...]
    steps: int
    complete: bool = True
    stopped_early: bool = False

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
        return Chunk(np.asarray(self._t[a:b]), {k: np.stack(v[a:b]) for k, v in self._sig.items()},
                     np.stack(self._xpos[a:b]), np.stack(self._xquat[a:b]))

    def flush(self) -> None:
        n = len(self._t)
        if n > self._sent and self.sinks:
            chunk = self._slice(self._sent, n)
            for s in self.sinks:
                s.write(chunk)
        self._sent = n

    def close(self) -> None:
        self.flush()
        for s in self.sinks:
            s.close()

    def trajectory(self, steps: int, *, complete: bool, stopped_early: bool = False) -> Trajectory:
        n = len(self._t)
        if n == 0:
            nb = len(self.info.body_names)
            return Trajectory(self.info.label, np.zeros(0), {}, np.zeros((0, nb, 3)), np.zeros((0, nb, 4)),
                              self.info.body_names, steps, complete, stopped_early)
        c = self._slice(0, n)
        return Trajectory(self.info.label, c.t, c.signals, c.xpos, c.xquat, self.info.body_names, steps,
                          complete, stopped_early)




@dataclass
class _Callback:
    controller: Controller
    nv: int
    error: BaseException | None = None
    calls: int = 0

    def __call__(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        if self.error is not None:
            return
        try:
            tau = self.controller(d.time, d.qpos.copy(), d.qvel.copy())
            if self.calls == 0 or not isinstance(tau, np.ndarray):
                tau = np.asarray(tau, dtype=float)
                if tau.shape != (self.nv,):
                    raise InputError(f"controller must return a generalised force of shape ({self.nv},), got {tau.shape}")
            if not math.isfinite(tau.sum()):  # a NaN or inf entry makes the sum non-finite
                raise SimulationError(f"controller returned a non-finite force {tau.tolist()} at t = {d.time:.6g}")
            d.qfrc_applied[:] = tau
            self.calls += 1
        except BaseException as exc:  # re-raised by the loop after the MuJoCo call returns
            self.error = exc
            d.qfrc_applied[:] = 0.0


#: Width (s) to which a crossing of the law's discontinuity is bracketed inside a step.
DISCONTINUITY_TOL = 1e-13


def _step_across(m: mujoco.MjModel, d: mujoco.MjData, dt: float, law: "SwitchedLaw") -> None:
    """One RK4 step of length dt, split where a component of the law's switch function changes sign."""
    t_end = d.time + dt
    t0, q0, v0, a0 = d.time, d.qpos.copy(), d.qvel.copy(), d.act.copy()
    h_done = 0.0
    while True:
        law.select(q0, v0)
        s0 = np.sign(law.switch_function(q0, v0))
        h = dt - h_done
        m.opt.timestep = h
        try:
            mujoco.mj_step(m, d)
            if np.array_equal(np.sign(law.switch_function(d.qpos, d.qvel)), s0) or h <= DISCONTINUITY_TOL:
                break

            def crossed(x: float) -> bool:
                d.time, d.qpos[:], d.qvel[:], d.act[:] = t0 + h_done, q0, v0, a0
                m.opt.timestep = x
                mujoco.mj_step(m, d)
                return not np.array_equal(np.sign(law.switch_function(d.qpos, d.qvel)), s0)

            lo, hi = 0.0, h
            while hi - lo > DISCONTINUITY_TOL:
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if crossed(mid) else (mid, hi)
            crossed(hi)  # on the old branch up to just past the earliest crossing
        finally:
            m.opt.timestep = dt
        h_done += hi
        t0, q0, v0, a0 = t0 + hi, d.qpos.copy(), d.qvel.copy(), d.act.copy()
    d.time = t_end


def _no_control(nv: int) -> Controller:
    zero = np.zeros(nv)
    return lambda t, q, v: zero


def simulate(
    system: System,
    controller: Controller | None = None,
    *,
    t_final: float,
    q0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    dt: float | None = None,
    record_every: int = 1,
    signals: SignalFn | None = None,
    stop: StopFn | None = None,
    sinks: Sequence[Sink] = (),
    hold: bool = False,
    progress: bool = False,
    label: str = "mujoco",
) -> Trajectory:
    """Run a closed loop on MuJoCo's RK4 and record it.

    Parameters
    ----------
    system : System
        The MuJoCo bridge; its model's integrator is set to RK4 and its timestep to ``dt``.
    controller : callable ``(t, q, v) -> tau``, optional
        Generalised force (nv,) added through ``qfrc_applied``; None for an uncontrolled run.
        A :class:`SwitchedLaw` (one with ``switch_function`` and ``select``) has its jumps located:
        a fixed RK4 step across a jump of the right-hand side loses two orders of accuracy, so a
        step whose start and end lie on different sides is split at the crossing (bracketed by
        bisection to ``DISCONTINUITY_TOL`` s with the old branch), the law switches branch there,
        and the rest of the step is taken on the new branch.
    t_final : float
        End time (s); the run takes ``round(t_final / dt)`` steps (an integer step counter, since
        MuJoCo's ``d.time`` accumulates rounding).
    q0, v0 : ndarray, optional
        Initial state (default: the model's ``initial`` keyframe).
    dt : float, optional
        Step (default: the model's timestep).
    record_every : int
        Record every k-th step (and the initial state).
    signals : callable ``(t, q, v, tau, data) -> dict``, optional
        Named signals to record at each recorded state (``data`` has had ``mj_forward``).
        ``q``, ``v`` and ``tau`` are always recorded.
    stop : callable ``(t, q, v) -> bool``, optional
        Ends the run early when it returns True at a recorded state.
    sinks : sequence of Sink
        Live consumers of recorded chunks.
    hold : bool
        Evaluate the controller once per step and hold it (zero-order hold) instead of at each RK4 stage.
    progress : bool
        Show a progress bar.

    Returns
    -------
    Trajectory
        Raises :class:`PartialRunError` (with ``.partial``) if MuJoCo or the controller fails mid-run.
    """
    m, d = system.model, mujoco.MjData(system.model)
    dt = float(m.opt.timestep if dt is None else dt)
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a positive number, got {dt!r}")
    if not (math.isfinite(t_final) and t_final > 0):
        raise InputError(f"t_final must be a positive number, got {t_final!r}")
    if record_every < 1:
        raise InputError(f"record_every must be a positive integer, got {record_every!r}")
    m.opt.timestep = dt
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    kq, kv = system.initial_state()
    q0, v0 = system.check_state(kq if q0 is None else q0, kv if v0 is None else v0)
    d.qpos[:], d.qvel[:] = q0, v0
    nsteps = int(round(t_final / dt))
    body_names = tuple(m.body(i).name or f"body{i}" for i in range(m.nbody))
    info = RunInfo(label, m, body_names, dt, dt * record_every, nsteps // record_every + 1)
    recorder = Recorder(info, sinks)
    cb = _Callback(controller or _no_control(m.nv), m.nv)
    install = controller is not None and not hold

    switched = controller if (hasattr(controller, "switch_function") and hasattr(controller, "select")) else None

    def record(step: int) -> bool:
        if switched is not None:
            switched.select(d.qpos, d.qvel)
        if not install:
            cb(m, d)
        mujoco.mj_forward(m, d)  # derived quantities of the new state; calls the controller once
        if cb.error is not None:
            raise cb.error
        t = step * dt
        q, v, tau = d.qpos.copy(), d.qvel.copy(), d.qfrc_applied.copy()
        row = {"q": q, "v": v, "tau": tau}
        if signals is not None:
            row.update(signals(t, q, v, tau, d))
        recorder.add(t, row, d.xpos, d.xquat)
        return stop is not None and bool(stop(t, q, v))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=nsteps, desc=label, unit="step", leave=False, mininterval=0.5)
    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(cb if install else None)
    step, stopped = 0, False
    try:
        stopped = record(0)
        while step < nsteps and not stopped:
            if hold and controller is not None:
                cb(m, d)  # the law at the step's initial state, held over the step
            if switched is None:
                mujoco.mj_step(m, d)
            else:
                _step_across(m, d, dt, switched)
            step += 1
            if cb.error is not None:
                raise cb.error
            system.check_warnings(d)  # MuJoCo flags non-finite or huge accelerations (autoreset is off)
            if step % record_every == 0 or step == nsteps:
                if not math.isfinite(d.qpos.sum() + d.qvel.sum()):
                    raise SimulationError(f"state became non-finite at step {step} (t = {step * dt:.6g})")
                stopped = record(step)
            if bar is not None and step % 1000 == 0:
                bar.update(1000)
    except Exception as exc:
        recorder.close()
        partial = recorder.trajectory(step, complete=False)
        raise PartialRunError(f"{label} run failed at step {step} (t = {step * dt:.6g} s): {exc}", partial) from exc
    finally:
        mujoco.set_mjcb_control(previous)
        if bar is not None:
            bar.close()
    recorder.close()
    return recorder.trajectory(step, complete=True, stopped_early=stopped)
