"""The one simulation loop: MuJoCo plants and ODE models, recorder and sinks, one Trajectory type.

Every simulation the project runs goes through :func:`simulate`. What it advances is a *plant*:

- :class:`MujocoPlant`: a :class:`~eqv.system.System` stepped by MuJoCo's RK4 with a control law
  evaluated as the continuous-time law the dissertation simulates. The law is installed as MuJoCo's
  control callback (``mjcb_control``), which MuJoCo calls at each of the four Runge-Kutta stages
  with the stage's state, so the applied generalised force is the law at every stage, not a value
  held over the step (``hold=True`` gives the zero-order hold of a sampled controller instead).
  This module is the only place that touches the process-global ``mujoco.set_mjcb_control``.
- :class:`ODEPlant`: an ODE model in the form ``rhs(t, q, y, stage) -> (v, y-dot)`` with
  positions q on MuJoCo's configuration manifold (the EQV equations of motion, constrained EQV, the
  spectral and LU baselines, the DAE baseline) or without positions (``q`` of size 0: the
  velocity-level VSCMG model), integrated by fixed-step RK4 (:func:`rk4_step`) or adaptively with
  ``scipy.integrate.solve_ivp`` (``method="DOP853"`` etc.).

For all plants the loop gives the same things: switch location for laws with jumps or kinks
(:class:`SwitchedLaw`), a stop condition, a progress bar, recording every ``record_every`` steps
into a :class:`Trajectory` with ``q``, ``v``, ``tau`` (and ``y`` for ODE models) plus the caller's
named signals and every body's pose, live sinks fed in chunks (files, the Rerun viewer), and a
:class:`~eqv.errors.PartialRunError` carrying what was recorded when a run fails.

Integrations that exist to be *independent* of this loop (the references the studies cross-check
MuJoCo against) live in :mod:`eqv.reference`, and say so.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import threading
from dataclasses import dataclass
from typing import Any, Callable, Protocol, Sequence

import mujoco
import numpy as np

from eqv.errors import InputError, PartialRunError, RunInterrupted, SimulationError
from eqv.system import System

Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]
SignalFn = Callable[[float, np.ndarray, np.ndarray, np.ndarray, Any], dict[str, Any]]
StopFn = Callable[[float, np.ndarray, np.ndarray], bool]

#: Names the loop records itself; a signal function may not return them.
RESERVED_SIGNALS = frozenset({"t", "q", "v", "tau", "y"})

#: Width (s) to which a crossing of the law's discontinuity is bracketed inside a step.
DISCONTINUITY_TOL = 1e-13

#: Largest recording (bytes) a run may keep in memory; ``EQV_MEMORY_BUDGET`` (bytes) overrides it.
MEMORY_BUDGET = int(os.environ.get("EQV_MEMORY_BUDGET", 2 * 1024**3))


class StopRequest:
    """A request to stop runs at their next step boundary (set from a signal handler or a thread).

    :func:`simulate` checks it after every step and raises :class:`~eqv.errors.RunInterrupted` with
    the trajectory recorded so far. ``STOP`` is the process-wide request the CLI's handlers set.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum = 0

    def set(self, signum: int = 0) -> None:
        self.signum = signum
        self._event.set()

    def clear(self) -> None:
        self.signum = 0
        self._event.clear()

    def is_set(self) -> bool:
        return self._event.is_set()


STOP = StopRequest()


# ----------------------------------------------------------------------------- protocols and records
class SwitchedLaw(Protocol):
    """A law with branches (e.g. MRP vs shadow MRP feedback) that jump or kink across a surface.

    ``switch_function(q, v)`` (a float or an array) changes sign where the law jumps or kinks
    (any component: the earliest crossing in a step is located). ``select(q, v)`` fixes the branch
    from the state at the start of a (sub)step; the law keeps that branch for every Runge-Kutta
    stage of the step, as an event-located integration keeps one set per segment.
    """

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray: ...

    def switch_function(self, q: np.ndarray, v: np.ndarray) -> float | np.ndarray: ...

    def select(self, q: np.ndarray, v: np.ndarray) -> None: ...


class ODEModel(Protocol):
    """An ODE model the loop integrates: state (q, y), q on the model's configuration manifold.

    ``system`` is the :class:`~eqv.system.System` whose ``mj_integratePos`` advances q (None for a
    model without positions, ``q`` of size 0). ``rhs(t, q, y, stage)`` returns (v, y-dot); ``stage``
    is 0..3 for the RK4 stages (0 marks the accepted state at the start of a step) and -1 inside an
    adaptive integration. ``after_step(t, q, y)`` may replace y after each accepted fixed step.
    ``velocity(y)`` is MuJoCo's v for the recorded state; ``tau(t, q, v)`` the applied force.
    """

    @property
    def system(self) -> System | None: ...

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]: ...

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray: ...

    def velocity(self, y: np.ndarray) -> np.ndarray: ...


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


# ----------------------------------------------------------------------------- plants
class Plant(Protocol):
    """What the loop advances. ``state()`` / ``restore()`` snapshot the full state (for switch
    location); ``advance(t, h)`` takes one step of length h from time t with the current branch."""

    model: mujoco.MjModel | None
    law: Any
    evaluations: int

    def q(self) -> np.ndarray: ...

    def v(self) -> np.ndarray: ...

    def state(self) -> Any: ...

    def restore(self, state: Any) -> None: ...

    def advance(self, t: float, h: float) -> None: ...

    def check(self, t: float) -> None: ...

    def end_split(self, start: Any, dt: float) -> None: ...

    def observe(self, t: float) -> Observation: ...

    def close(self) -> None: ...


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
            if not isinstance(tau, np.ndarray):
                tau = np.asarray(tau, dtype=float)
            if tau.shape != (self.nv,):  # never broadcast: a (1,) force on every dof is a bug
                raise InputError(f"controller must return a generalised force of shape ({self.nv},), got {tau.shape}")
            if not math.isfinite(tau.sum()):  # a NaN or inf entry makes the sum non-finite
                raise SimulationError(f"controller returned a non-finite force {tau.tolist()} at t = {d.time:.6g}")
            d.qfrc_applied[:] = tau
            self.calls += 1
        except BaseException as exc:  # re-raised by the loop after the MuJoCo call returns
            self.error = exc
            d.qfrc_applied[:] = 0.0


class MujocoPlant:
    """A :class:`System` stepped by MuJoCo's RK4 on a private copy of its model.

    The copy carries the run's step and integrator (the caller's model options are never changed);
    the law runs at every RK4 stage through ``mjcb_control`` (installed only while stepping), or once
    per step with ``hold=True``.
    """

    def __init__(self, system: System, controller: Controller | None, *, dt: float, hold: bool = False) -> None:
        self.system = system
        self.model = copy.deepcopy(system.model)
        self.model.opt.timestep = dt
        self.model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        self.data = mujoco.MjData(self.model)
        self.dt, self.hold = dt, hold
        self.law = controller
        self._cb = _Callback(controller if controller is not None else _no_control(self.model.nv), self.model.nv)
        self._install = controller is not None and not hold
        self._previous: Any = None

    @property
    def evaluations(self) -> int:
        return self._cb.calls

    def set(self, q: np.ndarray, v: np.ndarray) -> None:
        self.data.qpos[:], self.data.qvel[:] = q, v

    def q(self) -> np.ndarray:
        return self.data.qpos

    def v(self) -> np.ndarray:
        return self.data.qvel

    def state(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        d = self.data
        return d.time, d.qpos.copy(), d.qvel.copy(), d.act.copy()

    def restore(self, state: tuple[float, np.ndarray, np.ndarray, np.ndarray]) -> None:
        d = self.data
        d.time, d.qpos[:], d.qvel[:], d.act[:] = state

    def end_split(self, start: tuple[float, np.ndarray, np.ndarray, np.ndarray], dt: float) -> None:
        """After a step split at a switch: the clock at the step's end, not the sum of the pieces."""
        self.data.time = start[0] + dt

    def open(self) -> None:
        self._previous = mujoco.get_mjcb_control()
        mujoco.set_mjcb_control(self._cb if self._install else None)

    def close(self) -> None:
        mujoco.set_mjcb_control(self._previous)

    def advance(self, t: float, h: float) -> None:
        m, d = self.model, self.data
        if self.hold and self.law is not None:
            self._cb(m, d)  # the law at the step's initial state, held over the step
        m.opt.timestep = h
        try:
            mujoco.mj_step(m, d)
        finally:
            m.opt.timestep = self.dt
        if self._cb.error is not None:
            raise self._cb.error

    def check(self, t: float) -> None:
        self.system.check_warnings(self.data)  # MuJoCo flags non-finite or huge accelerations (autoreset is off)

    def observe(self, t: float) -> Observation:
        m, d = self.model, self.data
        if not self._install:
            self._cb(m, d)
        mujoco.mj_forward(m, d)  # derived quantities of the new state; calls the controller once
        if self._cb.error is not None:
            raise self._cb.error
        if not math.isfinite(d.qpos.sum() + d.qvel.sum()):
            raise SimulationError(f"state became non-finite at t = {t:.6g}")
        return Observation(d.qpos.copy(), d.qvel.copy(), d.qfrc_applied.copy(), d.xpos, d.xquat, d)


def rk4_step(model: ODEModel, t: float, q: np.ndarray, y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One classical RK4 step of an :class:`ODEModel` from (t, q, y); returns the new (q, y).

    Hinge/slide models: stage positions ``mj_integratePos(q, sum a_ij v_j, h)`` (= q + sum a_ij v_j h),
    combined as MuJoCo's own RK4 combines them. Models with ball/free quaternions: RK4 on [qpos, y]
    with q-dot = 1/2 q (0, omega) and normalisation after the step (stepping quaternions with
    ``mj_integratePos`` of combined body-frame stage velocities was measured to be only 2nd order,
    3.9e-6 -> 9.7e-7 on halving dt). A model with ``rkmk = True`` (the EQV models) steps quaternions as
    MuJoCo 4's RK4 does instead (:func:`eqv.manifold.rk4_rkmk`, Runge-Kutta-Munthe-Kaas): both are 4th
    order, but only this one follows MuJoCo's RK4 to round-off (the flat scheme differed by 1.3e-4 in 1 s
    on a 12-link capsule ball chain). Without positions (``q`` of size 0): RK4 on y.
    """
    sys_ = model.system
    if sys_ is not None and sys_.quaternion_addresses and getattr(model, "rkmk", False):
        from eqv.manifold import rk4_rkmk

        return rk4_rkmk(model, sys_.model, sys_._qdot_maps[3], t, q, y, h)
    if sys_ is not None and sys_.quaternion_addresses:
        nq = sys_.nq

        def f(tt: float, z: np.ndarray, stage: int) -> np.ndarray:
            qq = sys_.normalize(z[:nq])
            vv, yd = model.rhs(tt, qq, z[nq:], stage)
            return np.concatenate([sys_.qdot(qq, vv), yd])

        z = np.concatenate([q, y])
        k1 = f(t, z, 0)
        k2 = f(t + h / 2, z + h / 2 * k1, 1)
        k3 = f(t + h / 2, z + h / 2 * k2, 2)
        k4 = f(t + h, z + h * k3, 3)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return sys_.normalize(z[:nq]), z[nq:]
    if sys_ is None or q.size == 0:
        _, k1 = model.rhs(t, q, y, 0)
        _, k2 = model.rhs(t + h / 2, q, y + h / 2 * k1, 1)
        _, k3 = model.rhs(t + h / 2, q, y + h / 2 * k2, 2)
        _, k4 = model.rhs(t + h, q, y + h * k3, 3)
        return q, y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    m = sys_.model
    qs = np.empty_like(q)
    v1, k1 = model.rhs(t, q, y, 0)
    qs[:] = q
    mujoco.mj_integratePos(m, qs, v1, h / 2)
    v2, k2 = model.rhs(t + h / 2, qs, y + h / 2 * k1, 1)
    qs[:] = q
    mujoco.mj_integratePos(m, qs, v2, h / 2)
    v3, k3 = model.rhs(t + h / 2, qs, y + h / 2 * k2, 2)
    qs[:] = q
    mujoco.mj_integratePos(m, qs, v3, h)
    v4, k4 = model.rhs(t + h, qs, y + h * k3, 3)
    q = q.copy()
    mujoco.mj_integratePos(m, q, (v1 + 2 * v2 + 2 * v3 + v4) / 6.0, h)
    return q, y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


class ODEPlant:
    """An :class:`ODEModel` as a plant: fixed-step RK4 (:func:`rk4_step`) with ``after_step``, or the
    model's own ``step(t, q, y, h) -> (q, y)`` when it has one (which then calls ``after_step`` itself)."""

    def __init__(self, model: ODEModel, q0: np.ndarray, y0: np.ndarray) -> None:
        self.ode = model
        self.system = model.system
        self.model = None if self.system is None else self.system.model
        self.law = model if (hasattr(model, "switch_function") and hasattr(model, "select")) else None
        self._q = np.array(q0, dtype=float)
        self._y = np.array(y0, dtype=float)
        self.evaluations = 0
        self._data = None if self.model is None else mujoco.MjData(self.model)
        self._no_bodies = (np.zeros((0, 3)), np.zeros((0, 4)))

    def q(self) -> np.ndarray:
        return self._q

    def v(self) -> np.ndarray:
        return self.ode.velocity(self._y)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._q.copy(), self._y.copy()

    def restore(self, state: tuple[np.ndarray, np.ndarray]) -> None:
        self._q, self._y = state[0].copy(), state[1].copy()

    def end_split(self, start: tuple[np.ndarray, np.ndarray], dt: float) -> None:
        pass

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def advance(self, t: float, h: float) -> None:
        step = getattr(self.ode, "step", None)
        if step is not None:  # the model's own fixed step (rk4_step and after_step, e.g. guarded)
            q, y = step(t, self._q, self._y, h)
        else:
            q, y = rk4_step(self.ode, t, self._q, self._y, h)
        self.evaluations += 4
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(y))):
            raise SimulationError(f"the state became non-finite at t = {t + h:.6g}")
        self._q, self._y = q, (y if step is not None else self.ode.after_step(t + h, q, y))

    def check(self, t: float) -> None:
        pass

    def poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body poses at q (``mj_kinematics``), for recording and the Rerun scene."""
        if self._data is None:
            return self._no_bodies
        self._data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self._data)
        return self._data.xpos, self._data.xquat

    def observe(self, t: float) -> Observation:
        q, y = self._q, self._y
        v = self.ode.velocity(y)
        tau_fn = getattr(self.ode, "tau", None)
        tau = tau_fn(t, q, v) if tau_fn is not None else None
        tau = np.zeros(len(v)) if tau is None else np.asarray(tau, dtype=float)
        xpos, xquat = self.poses(q)
        return Observation(q.copy(), np.array(v, dtype=float), tau, xpos, xquat, y.copy())


def _no_control(nv: int) -> Controller:
    zero = np.zeros(nv)
    return lambda t, q, v: zero


# ----------------------------------------------------------------------------- switch location
def _step_across(plant: Any, t0: float, dt: float, law: SwitchedLaw) -> None:
    """One step of length dt, split where a component of the law's switch function changes sign."""
    start = first = plant.state()
    h_done = 0.0
    while True:
        law.select(plant.q(), plant.v())
        s0 = np.sign(law.switch_function(plant.q(), plant.v()))
        h = dt - h_done
        plant.advance(t0 + h_done, h)
        if np.array_equal(np.sign(law.switch_function(plant.q(), plant.v())), s0) or h <= DISCONTINUITY_TOL:
            break

        def crossed(x: float) -> bool:
            plant.restore(start)
            plant.advance(t0 + h_done, x)
            return not np.array_equal(np.sign(law.switch_function(plant.q(), plant.v())), s0)

        lo, hi = 0.0, h
        while hi - lo > DISCONTINUITY_TOL:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if crossed(mid) else (mid, hi)
        crossed(hi)  # on the old branch up to just past the earliest crossing
        h_done += hi
        start = plant.state()
    plant.end_split(first, dt)


# ----------------------------------------------------------------------------- the loop
def _validate(t_final: float, dt: float, record_every: int) -> None:
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a positive number, got {dt!r}")
    if not (math.isfinite(t_final) and t_final > 0):
        raise InputError(f"t_final must be a positive number, got {t_final!r}")
    if not isinstance(record_every, (int, np.integer)) or record_every < 1:
        raise InputError(f"record_every must be a positive integer, got {record_every!r}")


def _body_names(model: mujoco.MjModel | None) -> tuple[str, ...]:
    if model is None:
        return ()
    return tuple(model.body(i).name or f"body{i}" for i in range(model.nbody))


def simulate(
    plant: System | ODEModel,
    controller: Controller | None = None,
    *,
    t_final: float,
    q0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    y0: np.ndarray | None = None,
    dt: float | None = None,
    record_every: int = 1,
    signals: SignalFn | None = None,
    stop: StopFn | None = None,
    sinks: Sequence[Sink] = (),
    hold: bool = False,
    progress: bool = False,
    label: str = "mujoco",
    stop_request: StopRequest | None = None,
    memory_budget: int | None = None,
    method: str = "rk4",
    rtol: float = 1e-10,
    atol: float = 1e-12,
    t_eval: np.ndarray | None = None,
    max_step: float = math.inf,
) -> Trajectory:
    """Run a simulation and record it: MuJoCo with a control law, or an ODE model.

    Parameters
    ----------
    plant : System or ODEModel
        A :class:`~eqv.system.System` is stepped by MuJoCo's RK4 (on a private copy of its model)
        with ``controller``; an :class:`ODEModel` (anything with ``rhs``, ``after_step``,
        ``velocity``) is integrated by RK4 or, with ``method`` other than ``"rk4"``, by ``solve_ivp``.
    controller : callable ``(t, q, v) -> tau``, optional
        MuJoCo plants: generalised force (nv,) added through ``qfrc_applied``; None for an
        uncontrolled run. A :class:`SwitchedLaw` (one with ``switch_function`` and ``select``) has
        its jumps located: a fixed RK4 step across a jump of the right-hand side loses two orders of
        accuracy, so a step whose start and end lie on different sides is split at the crossing
        (bracketed by bisection to ``DISCONTINUITY_TOL`` s with the old branch), the law switches
        branch there, and the rest of the step is taken on the new branch. ODE models carry their
        own law (an ODE model that is itself a SwitchedLaw has its switches located the same way).
    t_final : float
        End time (s); the run takes ``round(t_final / dt)`` steps (an integer step counter).
    q0, v0 : ndarray, optional
        Initial state (default: the model's ``initial`` keyframe). ODE models: ``q0`` positions
        (size 0 for a model without them) and, unless ``y0`` is given, ``y0 = model.initial(q0, v0)``.
    y0 : ndarray, optional
        ODE models: the initial ODE state.
    dt : float, optional
        Step (default: the MuJoCo model's timestep; required for ODE models without a System).
    record_every : int
        Record every k-th step (and the initial and final states).
    signals : callable ``(t, q, v, tau, extra) -> dict``, optional
        Named signals to record at each recorded state; ``extra`` is the ``MjData`` (after
        ``mj_forward``) for MuJoCo plants and the ODE state y for ODE models. ``t``, ``q``, ``v``,
        ``tau`` (and ``y``) are always recorded and may not be returned.
    stop : callable ``(t, q, v) -> bool``, optional
        Ends the run early when it returns True at a recorded state.
    sinks : sequence of Sink
        Live consumers of recorded chunks.
    hold : bool
        MuJoCo plants: evaluate the controller once per step and hold it (zero-order hold).
    progress : bool
        Show a progress bar.
    label : str
        The run's name (sinks, messages).
    stop_request : StopRequest, optional
        Checked after every step (default: the process-wide :data:`STOP`); when set, the run
        ends with :class:`~eqv.errors.RunInterrupted` carrying the partial trajectory.
    memory_budget : int, optional
        Bytes the recording may take (default :data:`MEMORY_BUDGET`): after the first recorded row
        the whole recording is estimated and a run that would exceed the budget is refused with
        :class:`~eqv.errors.InputError` before any step is taken.
    method : str
        ``"rk4"`` (fixed step) or a ``solve_ivp`` method (``"DOP853"``, ``"RK45"``, ...) for ODE models;
        the adaptive path records at ``t_eval`` (default every ``record_every * dt``) with ``rtol``,
        ``atol``, ``max_step``, then hands the rows to the recorder and sinks.

    Returns
    -------
    Trajectory
        Raises :class:`~eqv.errors.PartialRunError` (with ``.partial``) if the run fails mid-way.
    """
    is_mujoco = isinstance(plant, System)
    if not is_mujoco and not all(hasattr(plant, a) for a in ("rhs", "after_step", "velocity")):
        raise InputError(
            f"simulate needs a System or an ODE model with rhs/after_step/velocity, got {type(plant).__name__}"
        )
    sys_: System | None = plant if is_mujoco else getattr(plant, "system", None)  # type: ignore[assignment]
    if dt is None:
        if sys_ is None:
            raise InputError("dt is required for an ODE model without a MuJoCo System")
        dt = float(sys_.model.opt.timestep)
    dt = float(dt)
    _validate(t_final, dt, record_every)
    if method != "rk4" and is_mujoco:
        raise InputError("MuJoCo plants step with MuJoCo's RK4; adaptive methods are for ODE models")
    if is_mujoco:
        kq, kv = plant.initial_state()  # type: ignore[union-attr]
        q0, v0 = plant.check_state(kq if q0 is None else q0, kv if v0 is None else v0)  # type: ignore[union-attr]
        p: Any = MujocoPlant(plant, controller, dt=dt, hold=hold)  # type: ignore[arg-type]
        p.set(q0, v0)
        switched: Any = (
            controller if (hasattr(controller, "switch_function") and hasattr(controller, "select")) else None
        )
    else:
        if controller is not None:
            raise InputError("an ODE model carries its own law; pass controller=None")
        if q0 is None:
            if sys_ is None:
                q0 = np.zeros(0)
            else:
                q0, kv = sys_.initial_state()
                v0 = kv if v0 is None else v0
        if y0 is None:
            y0 = plant.initial(q0, v0)  # type: ignore[union-attr]
        p = ODEPlant(plant, np.asarray(q0, float), np.asarray(y0, float))  # type: ignore[arg-type]
        switched = p.law
    nsteps = int(round(t_final / dt))
    if nsteps < 1:
        raise InputError(f"t_final = {t_final!r} is shorter than one step dt = {dt!r}")
    names = _body_names(p.model)
    n_records = nsteps // record_every + 1 + (1 if nsteps % record_every else 0)
    info = RunInfo(label, p.model, names, dt, dt * record_every, n_records)
    recorder = Recorder(info, sinks)
    request = STOP if stop_request is None else stop_request
    budget = MEMORY_BUDGET if memory_budget is None else int(memory_budget)

    def record(t: float, obs: Observation) -> bool:
        row: dict[str, Any] = {"q": obs.q, "v": obs.v, "tau": obs.tau}
        if not is_mujoco:
            row["y"] = obs.extra
        if signals is not None:
            extra = signals(t, obs.q, obs.v, obs.tau, obs.extra)
            clash = RESERVED_SIGNALS.intersection(extra)
            if clash:
                raise InputError(f"signals may not return the loop's own names {sorted(clash)}")
            row.update(extra)
        recorder.add(t, row, obs.xpos, obs.xquat)
        if len(recorder._t) == 1:
            _check_budget(
                row,
                obs,
                n_records if method == "rk4" else len(t_eval if t_eval is not None else ()) or n_records,
                budget,
                label,
            )
        return stop is not None and bool(stop(t, obs.q, obs.v))

    if method != "rk4":
        return _adaptive(
            p,
            recorder,
            record,
            request,
            label=label,
            t_final=t_final,
            dt=dt,
            record_every=record_every,
            method=method,
            rtol=rtol,
            atol=atol,
            t_eval=t_eval,
            max_step=max_step,
        )

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=nsteps, desc=label, unit="step", leave=False, mininterval=0.5)
    step, stopped = 0, False
    p.open()
    try:
        if switched is not None:
            switched.select(p.q(), p.v())
        stopped = record(0.0, p.observe(0.0))
        while step < nsteps and not stopped:
            t = step * dt
            if switched is None:
                p.advance(t, dt)
            else:
                _step_across(p, t, dt, switched)
            step += 1
            p.check(step * dt)
            if step % record_every == 0 or step == nsteps:
                if switched is not None:
                    switched.select(p.q(), p.v())
                stopped = record(step * dt, p.observe(step * dt))
            if request.is_set():  # a stop request: keep the state reached, then end the run
                if not (step % record_every == 0 or step == nsteps):
                    record(step * dt, p.observe(step * dt))
                raise RunInterrupted(
                    f"{label} run interrupted at step {step} (t = {step * dt:.6g} s)", None, request.signum
                )
            if bar is not None and step % 1000 == 0:
                bar.update(1000)
    except RunInterrupted as exc:
        recorder.close()
        exc.partial = recorder.trajectory(step, complete=False, evaluations=p.evaluations)
        raise
    except InputError:
        if step > 0:  # bad input met mid-run (e.g. a law's argument check): keep what was recorded
            recorder.close()
            partial = recorder.trajectory(step, complete=False, evaluations=p.evaluations)
            raise PartialRunError(
                f"{label} run failed at step {step} (t = {step * dt:.6g} s): {sys.exc_info()[1]}", partial
            ) from sys.exc_info()[1]
        recorder.close()
        raise
    except Exception as exc:
        recorder.close()
        partial = recorder.trajectory(step, complete=False, evaluations=p.evaluations)
        raise PartialRunError(f"{label} run failed at step {step} (t = {step * dt:.6g} s): {exc}", partial) from exc
    finally:
        p.close()
        if bar is not None:
            bar.close()
    recorder.close()
    return recorder.trajectory(step, complete=True, stopped_early=stopped, evaluations=p.evaluations)


def _check_budget(row: dict[str, Any], obs: Observation, n_records: int, budget: int, label: str) -> None:
    """Refuse a run whose recording would exceed ``budget`` bytes (estimated from its first row)."""
    per_row = sum(np.asarray(v, dtype=float).nbytes for v in row.values()) + obs.xpos.nbytes + obs.xquat.nbytes + 8
    need = per_row * n_records
    if need > budget:
        raise InputError(
            f"{label}: the recording would need {need / 1e9:.3g} GB ({n_records} rows of "
            f"{per_row / 1e3:.3g} kB) but the memory budget is {budget / 1e9:.3g} GB; lower t_final "
            f"or raise record_every (or set EQV_MEMORY_BUDGET in bytes)"
        )


def _adaptive(
    p: ODEPlant,
    recorder: Recorder,
    record: Callable[[float, Observation], bool],
    request: StopRequest,
    *,
    label: str,
    t_final: float,
    dt: float,
    record_every: int,
    method: str,
    rtol: float,
    atol: float,
    t_eval: np.ndarray | None,
    max_step: float,
) -> Trajectory:
    """``solve_ivp`` of an ODE model over [0, t_final] (quaternions as 4-vectors, normalised inside
    each evaluation), recorded at ``t_eval``. The (3.33) extrapolation needs accepted steps, which
    ``solve_ivp`` does not expose: near-equal pairs get Omega_ij = 0 there."""
    from scipy.integrate import solve_ivp

    ode, sys_ = p.ode, p.system
    nq = p.q().size
    quats = sys_ is not None and bool(sys_.quaternion_addresses)

    def f(t: float, z: np.ndarray) -> np.ndarray:
        if request.is_set():
            raise RunInterrupted(f"{label} run interrupted at t = {t:.6g} s", None, request.signum)
        q = sys_.normalize(z[:nq]) if quats else z[:nq]  # type: ignore[union-attr]
        v, yd = ode.rhs(t, q, z[nq:], -1)
        qd = sys_.qdot(q, v) if sys_ is not None else np.zeros(0)
        return np.concatenate([qd, yd])

    if t_eval is None:
        nsteps = int(round(t_final / dt))
        t_eval = np.array(
            [k * dt for k in range(0, nsteps + 1, record_every)] + ([nsteps * dt] if nsteps % record_every else [])
        )
    z0 = np.concatenate([p.q(), p._y])
    try:
        sol = solve_ivp(f, (0.0, t_final), z0, method=method, rtol=rtol, atol=atol, t_eval=t_eval, max_step=max_step)
        if sol.status < 0:
            raise SimulationError(f"solve_ivp failed: {sol.message}")
        stopped = False
        for t, z in zip(sol.t, sol.y.T):
            q = sys_.normalize(z[:nq]) if quats else z[:nq]  # type: ignore[union-attr]
            p.restore((q, z[nq:]))
            if record(float(t), p.observe(float(t))):
                stopped = True
                break
    except RunInterrupted as exc:
        recorder.close()
        exc.partial = recorder.trajectory(0, complete=False)
        raise
    except Exception as exc:
        recorder.close()
        partial = recorder.trajectory(0, complete=False)
        raise PartialRunError(f"{label} run failed: {exc}", partial) from exc
    recorder.close()
    return recorder.trajectory(int(sol.t.size), complete=True, stopped_early=stopped, evaluations=int(sol.nfev))
