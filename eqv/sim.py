"""The one simulation loop: MuJoCo plants (one run or a batch) and ODE models, recorder and sinks, one Trajectory type.

Every simulation the project runs goes through :func:`simulate` (one run) or :func:`simulate_batch`
(B runs at once, the same loop). What it advances is a *plant*:

- :class:`BatchPlant`: B runs of a :class:`~eqv.system.System` stepped by MuJoCo 4's RK4 written out
  by hand (``mj_RungeKutta``: tableau, ``mj_integratePos`` stage positions, the RKMK velocity
  correction ``rkCorrectVel`` of ball/free joints, :mod:`eqv.lie`), with the control law evaluated at
  each of the four stages with the stage's state, as the continuous-time law the dissertation
  simulates (``hold=True`` gives the zero-order hold of a sampled controller instead). Each stage is
  one MuJoCo forward: ``mj_forward``-equivalent calls on one ``MjData`` for a single run (which
  reproduce ``mj_step`` with the law as ``mjcb_control`` to the bit), one ``mujoco.batch.Batch`` call
  for a batch (its thread pool, per-run model fields). No process-global state is touched, so runs
  in different threads are independent.
- :class:`MujocoPlant`: the legacy single-run path (``simulate(..., engine="callback")``): ``mj_step``
  with the law installed as MuJoCo's process-global control callback (``mjcb_control``). Not
  thread-safe; kept to compare against. This module is the only place that touches
  ``mujoco.set_mjcb_control``.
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
from eqv.lie import _correct_into, rk_correct, rk_final, rk_plain_stage, rk_stage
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


# ----------------------------------------------------------------------------- batched MuJoCo runs
# MuJoCo 4's RK4 tableau (mj_RungeKutta): stage weights A, nodes C, combination weights B.
_RK4_C = (0.5, 0.5, 1.0)
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)

#: Recording keys of the body poses (never a signal name).
_XPOS, _XQUAT = " xpos", " xquat"

#: MjData fields a law may ask for at each stage (``needs``) that the position stage computes;
#: any other field is computed by the position and velocity stages (e.g. ``qfrc_bias``, ``qfrc_spring``).
POSITION_FIELDS = frozenset({"M", "xpos", "xquat", "xmat", "site_xpos", "ten_length", "subtree_com"})

#: Derived fields a batched recording binds by default (more are bound on first use by ``signals``).
RECORD_FIELDS = ("xpos", "xquat", "energy", "qacc")


class BatchLaw(Protocol):
    """A law evaluated on many runs at once: arrays with a leading run axis.

    ``start(n)`` sizes per-run state (branches, warm starts) for ``n`` runs. ``batch(t, q, v, ids,
    data)`` returns the generalised forces (k, nv) of the runs ``ids`` (k,) at times ``t`` (k,) and
    states ``q`` (k, nq), ``v`` (k, nv); ``data`` holds the MjData fields named in the law's optional
    ``needs`` attribute (e.g. ``("M", "qfrc_bias")``), computed by MuJoCo at the same states (``M``
    dense, (k, nv, nv)), or is None. A law with jumps or kinks also has ``switch_batch(q, v, ids)``
    (k, m) and ``select_batch(q, v, ids)``, the batched :class:`SwitchedLaw`.
    """

    def start(self, n: int) -> None: ...

    def batch(
        self, t: np.ndarray, q: np.ndarray, v: np.ndarray, ids: np.ndarray, data: "StageData | None"
    ) -> np.ndarray: ...


class StageData:
    """MjData fields at the states of one law evaluation, leading axis = run (``M`` dense (k, nv, nv))."""

    def __init__(self, fields: dict[str, np.ndarray]) -> None:
        self.__dict__.update(fields)

    def __getattr__(self, name: str) -> np.ndarray:
        raise AttributeError(f"{name!r} was not computed for the law: add it to the law's `needs`")


def _is_batch_law(law: Any) -> bool:
    return hasattr(law, "batch") and hasattr(law, "start")


def _is_switched(law: Any, batch: bool) -> bool:
    if batch:
        return hasattr(law, "switch_batch") and hasattr(law, "select_batch")
    return hasattr(law, "switch_function") and hasattr(law, "select")


class _ScalarLaws:
    """Per-run scalar laws ``(t, q, v) -> tau`` (and :class:`SwitchedLaw` methods) as a batch law.

    One law object per run (a run's branches and warm starts live in its own object); for B = 1 it
    calls the law exactly as the single-run loop always has.
    """

    def __init__(self, laws: Sequence[Any], nv: int) -> None:
        self.laws = list(laws)
        self.nv = nv
        self.needs: tuple[str, ...] = ()
        self.switched = all(_is_switched(law, False) for law in self.laws)

    def start(self, n: int) -> None:
        if n != len(self.laws):
            raise InputError(f"{len(self.laws)} scalar laws given for {n} runs; give one law per run or a batch law")

    def _one(self, law: Any, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        tau = law(t, q, v)
        if not isinstance(tau, np.ndarray):
            tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.nv,):  # never broadcast: a (1,) force on every dof is a bug
            raise InputError(f"controller must return a generalised force of shape ({self.nv},), got {tau.shape}")
        return tau

    def batch(self, t: np.ndarray, q: np.ndarray, v: np.ndarray, ids: np.ndarray, data: Any) -> np.ndarray:
        if len(ids) == 1:
            return self._one(self.laws[ids[0]], float(t[0]), q[0], v[0])[None, :]
        return np.stack([self._one(self.laws[i], float(t[k]), q[k], v[k]) for k, i in enumerate(ids)])

    def switch_batch(self, q: np.ndarray, v: np.ndarray, ids: np.ndarray) -> np.ndarray:
        return np.stack(
            [np.atleast_1d(np.asarray(self.laws[i].switch_function(q[k], v[k]), float)) for k, i in enumerate(ids)]
        )

    def select_batch(self, q: np.ndarray, v: np.ndarray, ids: np.ndarray) -> None:
        for k, i in enumerate(ids):
            self.laws[i].select(q[k], v[k])


_NO_ROWS = np.zeros((0, 0))


class _Layout:
    """Where a model's joints sit in qpos/qvel, for MuJoCo's ``mj_integratePos`` and the RKMK correction."""

    def __init__(self, model: mujoco.MjModel) -> None:
        lin_q: list[int] = []
        lin_v: list[int] = []
        self.quats: list[tuple[int, int]] = []  # (qpos address of a quaternion, dof address of its rates)
        J = mujoco.mjtJoint
        for j in range(model.njnt):
            qa, va, jt = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), model.jnt_type[j]
            if jt == J.mjJNT_FREE:
                lin_q += [qa, qa + 1, qa + 2]
                lin_v += [va, va + 1, va + 2]
                self.quats.append((qa + 3, va + 3))
            elif jt == J.mjJNT_BALL:
                self.quats.append((qa, va))
            else:
                lin_q.append(qa)
                lin_v.append(va)
        self.nq, self.nv = model.nq, model.nv
        self.lin_q, self.lin_v = np.array(lin_q, int), np.array(lin_v, int)
        self.lin = np.array([lin_q, lin_v], dtype=np.int64).reshape(2, -1)
        self.quat = np.array(self.quats, dtype=np.int64).reshape(-1, 2).T.copy()
        self.plain = not self.quats and lin_q == list(range(self.nq)) and lin_v == list(range(self.nv))
        self.lin_slice = (
            (slice(lin_q[0], lin_q[-1] + 1), slice(lin_v[0], lin_v[-1] + 1))
            if lin_q and lin_q == list(range(lin_q[0], lin_q[-1] + 1)) and lin_v == list(range(lin_v[0], lin_v[-1] + 1))
            else None
        )


def _dense_index(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of MuJoCo's sparse lower-triangular M (``MjData.M``) in the dense (nv, nv) matrix."""
    rows = np.repeat(np.arange(model.nv), model.M_rownnz)
    return rows, np.asarray(model.M_colind, int)


def _dense_M(sparse: np.ndarray, index: tuple[np.ndarray, np.ndarray], nv: int) -> np.ndarray:
    rows, cols = index
    M = np.zeros((sparse.shape[0], nv, nv))
    M[:, rows, cols] = sparse
    M[:, cols, rows] = sparse
    return M


class _DataEngine:
    """MuJoCo evaluations of one simulation on one MjData (B = 1: no batch overhead).

    A stage of a law that reads MjData runs ``mj_fwdPosition`` (and ``mj_fwdVelocity``), the law, then
    ``mj_forwardSkip`` from there: the same work as one ``mj_forward`` with a control callback.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = d = mujoco.MjData(model)
        self.qpos, self.qvel = d.qpos[None, :], d.qvel[None, :]
        self.qfrc, self.qacc = d.qfrc_applied[None, :], d.qacc[None, :]
        self._index = _dense_index(model)
        self._staged = int(mujoco.mjtStage.mjSTAGE_NONE)
        self._bad = mujoco.mjtWarning.mjWARN_BADQACC

    def set(self, ids: np.ndarray, full: bool, q: np.ndarray, v: np.ndarray) -> None:
        self.qpos[:] = q
        self.qvel[:] = v

    def stage(self, ids: np.ndarray, full: bool, needs: Sequence[str]) -> StageData:
        m, d = self.model, self.data
        mujoco.mj_fwdPosition(m, d)
        self._staged = int(mujoco.mjtStage.mjSTAGE_POS)
        if not POSITION_FIELDS.issuperset(needs):
            mujoco.mj_fwdVelocity(m, d)
            self._staged = int(mujoco.mjtStage.mjSTAGE_VEL)
        out = {}
        for name in needs:
            out[name] = _dense_M(d.M[None, :], self._index, m.nv) if name == "M" else getattr(d, name)[None, ...].copy()
        return StageData(out)

    def accel(self, ids: np.ndarray, full: bool, tau: np.ndarray, sensors: bool = False) -> np.ndarray:
        self.qfrc[:] = tau
        if sensors:
            mujoco.mj_forward(self.model, self.data)
        else:
            mujoco.mj_forwardSkip(self.model, self.data, self._staged, 1)
        self._staged = int(mujoco.mjtStage.mjSTAGE_NONE)
        return self.qacc.copy()

    def warm(self, ids: np.ndarray, full: bool, acc: np.ndarray) -> None:
        self.data.qacc_warmstart[:] = acc[0]

    def failed(self, ids: np.ndarray) -> list[tuple[int, str]]:
        if self.data.warning[self._bad].number > 0:
            return [(int(ids[0]), f"MuJoCo reported a non-finite or huge acceleration at t = {self.data.time:.6g}")]
        return []

    def fields(self, ids: np.ndarray) -> Any:
        return self.data

    def batch_fields(self, ids: np.ndarray) -> "_OneFields":
        return _OneFields(self.data, ids, self._index)

    def poses(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.data.xpos[None], self.data.xquat[None]

    def model_of(self, i: int) -> mujoco.MjModel:
        return self.model

    def close(self) -> None:
        pass


class _OneFields:
    """The MjData fields of one run as the batched signals see them: a leading run axis of 1, ``ids``
    and the dense ``mass_matrix``."""

    def __init__(self, data: mujoco.MjData, ids: np.ndarray, index: tuple[np.ndarray, np.ndarray]) -> None:
        self._data, self.ids, self._index = data, ids, index

    @property
    def mass_matrix(self) -> np.ndarray:
        """Dense M, (1, nv, nv)."""
        return _dense_M(self._data.M[None], self._index, self._data.qvel.shape[0])

    def __getattr__(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self._data, name))[None]


class _BatchFields:
    """Bound MjData fields of the recorded runs, (k, ...) each; a field not yet bound is bound on first
    use and the recorded runs are forwarded again to fill it. ``ids`` are the runs' indices in the batch
    (for per-run state such as warm starts) and ``mass_matrix`` their dense M, (k, nv, nv)."""

    def __init__(self, engine: "_BatchEngine", ids: np.ndarray, full: bool) -> None:
        self._engine, self._ids, self._full = engine, ids, full
        self.ids = ids

    @property
    def mass_matrix(self) -> np.ndarray:
        return _dense_M(self.__getattr__("M"), self._engine._index, self._engine.model.nv)

    def __getattr__(self, name: str) -> np.ndarray:
        eng = self._engine
        if name not in eng.bound:
            eng.bound[name] = eng.batch.bind(name)
            eng.batch.forward(None if self._full else self._ids)
        arr = eng.bound[name]
        return arr if self._full else arr[self._ids]


class _BatchEngine:
    """MuJoCo evaluations of B simulations in a ``mujoco.batch.Batch`` (its thread pool, per-run models).

    Parameters
    ----------
    model : MjModel
        The runs' model (a private copy with the run's step and flags).
    n : int
        Number of simulations.
    nthread : int
        Batch threads (0: all cores).
    needs : sequence of str
        MjData fields the law reads at each stage (bound before the first call).
    model_fields : dict of str -> ndarray (n, ...), optional
        Per-run values of MjModel fields (``Batch.expand``), then ``mj_setConst`` per run.
    models : sequence of MjModel, optional
        One model per run of the same sizes (``Batch.set_models``), for dispersions of fields that
        cannot be expanded.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        n: int,
        nthread: int,
        needs: Sequence[str],
        model_fields: dict[str, np.ndarray] | None,
        models: Sequence[mujoco.MjModel] | None,
    ) -> None:
        from mujoco import batch as mjbatch

        self.model = model
        self.batch = b = mjbatch.Batch(model, n, nthread=nthread)
        self.errors = mjbatch.SimulationError
        if models is not None:
            b.set_models(list(models))
        if model_fields:
            for name, values in model_fields.items():
                try:
                    target = b.expand(name)
                except ValueError as exc:
                    raise InputError(f"model field {name!r} cannot be given per run: {exc}") from None
                vals = np.asarray(values, dtype=target.dtype)
                if vals.shape != target.shape:
                    raise InputError(
                        f"model field {name!r} needs per-run values of shape {target.shape}, got {vals.shape}"
                    )
                target[...] = vals
            b.set_const()
        self.qpos, self.qvel, self.qfrc = b.bind("qpos"), b.bind("qvel"), b.bind("qfrc_applied")
        self.qacc = b.bind("qacc")
        self.warmstart = b.bind("qacc_warmstart")
        self.bound: dict[str, np.ndarray] = {name: b.bind(name) for name in RECORD_FIELDS}
        self.needs = tuple(needs)
        for name in self.needs:
            self.bound[name if name != "M" else "M"] = b.bind(name)
        self._stage = (
            int(mujoco.mjtStage.mjSTAGE_POS)
            if POSITION_FIELDS.issuperset(self.needs)
            else int(mujoco.mjtStage.mjSTAGE_VEL)
        )
        self._index = _dense_index(model)
        self._bad = int(mujoco.mjtWarning.mjWARN_BADQACC)
        self._failed: dict[int, str] = {}
        self._acc = int(mujoco.mjtStage.mjSTAGE_ACC)
        self._raw = getattr(b, "_b", None)  # the C batch: ids validated here once, not at every call

    def set(self, ids: np.ndarray, full: bool, q: np.ndarray, v: np.ndarray) -> None:
        if full:
            self.qpos[:] = q
            self.qvel[:] = v
        else:
            self.qpos[ids] = q
            self.qvel[ids] = v

    def _forward(self, ids: np.ndarray, full: bool, stage: int) -> None:
        """``Batch.forward`` on the runs ids (already sorted, unique, in range: passed to the C call
        directly); the simulations MuJoCo failed in are remembered, the others finished."""
        sel = None if full else ids.astype(np.int32)
        if self._raw is not None:
            nfail = self._raw.forward(sel, stage)
            if nfail:
                status = self.batch.status
                rows = np.arange(self.batch.nsim) if sel is None else sel
                for i in rows[status[rows] != 0]:
                    self._failed.setdefault(int(i), self.batch.error(int(i)))
            return
        try:
            self.batch.forward(sel, stage=stage)
        except self.errors as exc:
            for i in exc.ids:
                self._failed.setdefault(int(i), self.batch.error(int(i)) or str(exc))

    def stage(self, ids: np.ndarray, full: bool, needs: Sequence[str]) -> StageData:
        self._forward(ids, full, self._stage)
        out = {}
        for name in needs:
            raw = self.bound[name] if full else self.bound[name][ids]
            out[name] = _dense_M(raw, self._index, self.model.nv) if name == "M" else raw
        return StageData(out)

    def accel(self, ids: np.ndarray, full: bool, tau: np.ndarray, sensors: bool = False) -> np.ndarray:
        if full:
            self.qfrc[:] = tau
        else:
            self.qfrc[ids] = tau
        self._forward(ids, full, self._acc)
        return self.qacc.copy() if full else self.qacc[ids]

    def warm(self, ids: np.ndarray, full: bool, acc: np.ndarray) -> None:
        if full:
            self.warmstart[:] = acc
        else:
            self.warmstart[ids] = acc

    def failed(self, ids: np.ndarray) -> list[tuple[int, str]]:
        w = self.batch.warning
        bad = w[ids, self._bad, 1] > 0
        out = [(int(i), "MuJoCo reported a non-finite or huge acceleration") for i in ids[bad]]
        if self._failed:
            out += [(i, f"MuJoCo raised: {msg}") for i, msg in self._failed.items()]
            self._failed = {}
        return out

    def fields(self, ids: np.ndarray) -> Any:
        return _BatchFields(self, ids, len(ids) == self.batch.nsim)

    def batch_fields(self, ids: np.ndarray) -> Any:
        return self.fields(ids)

    def poses(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xpos, xquat = self.bound["xpos"], self.bound["xquat"]
        if len(ids) == self.batch.nsim:
            return xpos, xquat
        return xpos[ids], xquat[ids]

    def model_of(self, i: int) -> mujoco.MjModel:
        return self.batch.get_model(i)

    def close(self) -> None:
        pass


# ----------------------------------------------------------------------------- single-run stage kernel
def _mujoco_c() -> Any:
    """libmujoco's ``mj_forwardSkip`` and ``mj_integratePos`` through ctypes (for a compiled stage
    kernel that calls MuJoCo without a Python round trip), or None where the library is not found."""
    import ctypes

    folder = os.path.dirname(mujoco.__file__)
    names = [n for n in os.listdir(folder) if n.startswith("libmujoco") and (".so" in n or n.endswith(".dylib"))]
    for name in sorted(names, key=len, reverse=True):
        try:
            lib = ctypes.CDLL(os.path.join(folder, name))
            fwd, ipos = lib.mj_forwardSkip, lib.mj_integratePos
        except (OSError, AttributeError):
            continue
        fwd.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        fwd.restype = None
        ipos.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
        ipos.restype = None
        return fwd, ipos
    return None


def _correct_one(out: np.ndarray, v: np.ndarray, dv: np.ndarray, va: int, h: float) -> None:
    """``rkCorrectVel`` of one joint on 1-D rows, with the arithmetic of :func:`eqv.lie.rk_correct`."""
    tmp = np.empty((3, v.shape[0]))
    for j in range(v.shape[0]):
        tmp[0, j] = out[j]
        tmp[1, j] = v[j]
        tmp[2, j] = dv[j]
    o = tmp[0:1]
    _correct_into(o, 0, va, tmp[1:2], tmp[2:3], h)
    for j in range(3):
        out[va + j] = o[0, va + j]


def _one_stage_kernel() -> Any:
    """The compiled RK4 stage of :class:`_OneRun` for models with ball/free joints: the arithmetic of
    :meth:`_OneRun.advance` and MuJoCo's own ``mj_forwardSkip`` / ``mj_integratePos`` (through
    ctypes, on this run's MjData) in one call, the law evaluated in Python between the calls. None
    without numba or the C library (then the numpy stage is used)."""
    try:
        import numba
    except ImportError:  # pragma: no cover
        return None
    c = _mujoco_c()
    if c is None:  # pragma: no cover
        return None
    mj_fwd, mj_ipos = c
    correct = numba.njit(inline="always")(_correct_one)
    b0, b1, b2, b3 = _RK4_B

    def stage(
        i: int,
        W: np.ndarray,
        qpos: np.ndarray,
        qvel: np.ndarray,
        qacc: np.ndarray,
        h: float,
        m: int,
        d: int,
        quat_dofs: np.ndarray,
    ) -> None:
        # W rows: 0 q0, 1 v0, 2-5 F0..F3, 6-8 corrected stage velocities c1..c3, 9 the position
        # increment rate dX of the next stage (or of the step), 10 the stage velocity
        nq, nv = qpos.shape[0], qvel.shape[0]
        mj_fwd(m, d, 0, 1)  # F_i at the stage state, the law's force already in qfrc_applied
        for j in range(nv):
            W[2 + i, j] = qacc[j]
        if i > 0:  # rkCorrectVel of the stage velocity just evaluated
            for j in range(nv):
                W[5 + i, j] = W[10, j]
            for k in range(quat_dofs.shape[0]):
                correct(W[5 + i], W[10], W[9], quat_dofs[k], h)
        if i < 3:
            a = 1.0 if i == 2 else 0.5
            src = 1 if i == 0 else 5 + i
            for j in range(nv):
                W[9, j] = a * W[src, j]
                vs = W[1, j] + (a * W[2 + i, j]) * h
                W[10, j] = vs
                qvel[j] = vs
        else:
            for j in range(nv):
                W[9, j] = W[1, j] * b0 + W[6, j] * b1 + W[7, j] * b2 + W[8, j] * b3
                v = W[1, j] + (W[2, j] * b0 + W[3, j] * b1 + W[4, j] * b2 + W[5, j] * b3) * h
                W[1, j] = v
                qvel[j] = v
        for j in range(nq):
            qpos[j] = W[0, j]
        mj_ipos(m, qpos.ctypes.data, W[9].ctypes.data, h)
        if i == 3:
            for j in range(nq):
                W[0, j] = qpos[j]

    return numba.njit(nogil=True)(stage)


_ONE_STAGE: Any = "unset"


class _OneRun:
    """One run on one MjData with a scalar law: the hand RK4 on (nq,), (nv,) states with MuJoCo's own
    ``mj_integratePos``, for the single-run loop (:func:`simulate`). It is a plant of
    :func:`_step_across`, so one run's switches are located exactly as they always were."""

    def __init__(self, plant: "BatchPlant", law: Any) -> None:
        self.plant = plant
        eng: _DataEngine = plant.engine
        self.m, self.d = eng.model, eng.data
        d = self.d
        self.qpos, self.qvel, self.qfrc, self.qacc = d.qpos, d.qvel, d.qfrc_applied, d.qacc
        self.law = law
        self.nv = plant.nv
        self.hold = plant.hold
        self.quat_dofs = np.array([va for _, va in plant.layout.quats], dtype=np.int64)
        self.plain = plant.layout.plain
        self.q0 = plant.q[0]
        self.v0 = plant.v[0]
        self.evaluations = 0
        self._warning = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        self.nq = plant.nq
        self._W = np.zeros((11, max(plant.nq, plant.nv)))
        self._maddr, self._daddr = int(self.m._address), int(self.d._address)

    def observe(self, t: float, law: Any, switched: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, v = self.q0, self.v0
        if switched:
            law.select(q, v)
        self.qpos[:] = q
        self.qvel[:] = v
        if self.law is None:
            self.qfrc[:] = 0.0
        else:
            self.evaluate(t, q, v)
        self.d.time = t
        mujoco.mj_forward(self.m, self.d)
        return q[None, :], v[None, :], self.qfrc.copy()[None, :]

    def check(self, t: float) -> None:
        if self._warning.number > 0:
            raise SimulationError(f"MuJoCo reported a non-finite or huge acceleration at t = {t:.6g}")

    # plant protocol of _step_across
    def q(self) -> np.ndarray:
        return self.q0

    def v(self) -> np.ndarray:
        return self.v0

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.q0, self.v0  # states are never changed in place

    def restore(self, state: tuple[np.ndarray, np.ndarray]) -> None:
        self.q0, self.v0 = state

    def end_split(self, start: Any, dt: float) -> None:
        pass

    def evaluate(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The law's force at (t, q, v), checked and put in qfrc_applied."""
        tau = self.law(t, q, v)
        if not isinstance(tau, np.ndarray):
            tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.nv,):  # never broadcast: a (1,) force on every dof is a bug
            raise InputError(f"controller must return a generalised force of shape ({self.nv},), got {tau.shape}")
        if not math.isfinite(tau.sum()):  # a NaN or inf entry makes the sum non-finite
            raise SimulationError(f"controller returned a non-finite force {tau.tolist()} at t = {t:.6g}")
        self.qfrc[:] = tau
        self.evaluations += 1
        return tau

    def accel(self, t: float, q: np.ndarray, v: np.ndarray, first: bool = False) -> np.ndarray:
        self.qpos[:] = q
        self.qvel[:] = v
        if self.law is not None and (first or not self.hold):
            self.evaluate(t, q, v)
        mujoco.mj_forwardSkip(self.m, self.d, 0, 1)
        return self.qacc.copy()

    def integrate(self, q0: np.ndarray, dv: np.ndarray, h: float) -> np.ndarray:
        if self.plain:
            return q0 + dv * h
        q = q0.copy()
        mujoco.mj_integratePos(self.m, q, dv, h)
        return q

    def correct(self, v: np.ndarray, dv: np.ndarray, h: float) -> np.ndarray:
        return v if not self.quat_dofs.size else rk_correct(v, dv, h, self.quat_dofs)

    def _advance_free(self, h: float) -> None:
        """An uncontrolled step: ``mj_step`` (RK4) on the private model, which equals the hand RK4."""
        m, d = self.m, self.d
        self.qpos[:] = self.q0
        self.qvel[:] = self.v0
        self.qfrc[:] = 0.0
        m.opt.timestep = h
        try:
            mujoco.mj_step(m, d)
        finally:
            m.opt.timestep = self.plant.dt
        self.q0, self.v0 = self.qpos.copy(), self.qvel.copy()

    def _advance_plain(self, t0: float, h: float) -> None:
        """The step of a hinge/slide model: the stage arithmetic in one compiled call per stage
        (:func:`eqv.lie.rk_plain_stage`), reading qacc and writing qpos/qvel of the MjData in place."""
        W, qpos, qvel, qacc = self._W, self.qpos, self.qvel, self.qacc
        m, d, law, fwd = self.m, self.d, self.law, mujoco.mj_forwardSkip
        W[0, : self.nq] = self.q0
        W[1, : self.nv] = self.v0
        qpos[:] = self.q0
        qvel[:] = self.v0
        hold = self.hold
        for i, t in ((1, t0), (2, t0 + 0.5 * h), (3, t0 + 0.5 * h), (4, t0 + h)):
            if law is not None and (i == 1 or not hold):
                self.evaluate(t, qpos.copy(), qvel.copy())
            fwd(m, d, 0, 1)
            rk_plain_stage(i, W, qpos, qvel, qacc, h)
        self.q0, self.v0 = qpos.copy(), qvel.copy()

    def _advance_fused(self, kern: Any, t0: float, h: float) -> None:
        """The step with each stage's arithmetic and MuJoCo calls in one compiled call (the law between)."""
        W, qpos, qvel, qacc = self._W, self.qpos, self.qvel, self.qacc
        W[0, : self.nq] = self.q0
        W[1, : self.nv] = self.v0
        qpos[:] = self.q0
        qvel[:] = self.v0
        hold = self.hold
        m, d, quat = self._maddr, self._daddr, self.quat_dofs
        hh = t0 + 0.5 * h
        for i, t in ((0, t0), (1, hh), (2, hh), (3, t0 + h)):
            if i == 0 or not hold:
                self.evaluate(t, qpos.copy(), qvel.copy())  # the law's force into qfrc_applied
            kern(i, W, qpos, qvel, qacc, h, m, d, quat)
        if self.plant._warm:
            self.d.qacc_warmstart[:] = W[5, : self.nv]
        self.q0, self.v0 = qpos.copy(), qvel.copy()

    def advance(self, t0: float, h: float) -> None:
        """One MuJoCo 4 RK4 step (mj_RungeKutta with rkCorrectVel) of length h from the current state."""
        if self.law is None:  # nothing to evaluate at the stages: MuJoCo's own RK4 is the same step
            return self._advance_free(h)
        if self.plain and not self.plant._warm:
            return self._advance_plain(t0, h)
        global _ONE_STAGE
        if isinstance(_ONE_STAGE, str):
            _ONE_STAGE = _one_stage_kernel()
        if _ONE_STAGE is not None and not self.plain:
            return self._advance_fused(_ONE_STAGE, t0, h)
        q0, v0 = self.q0, self.v0
        integrate, correct, accel = self.integrate, self.correct, self.accel
        F0 = accel(t0, q0, v0, True)
        dv = 0.5 * v0
        v1 = v0 + (0.5 * F0) * h
        F1 = accel(t0 + 0.5 * h, integrate(q0, dv, h), v1)
        c1 = correct(v1, dv, h)
        dv = 0.5 * c1
        v2 = v0 + (0.5 * F1) * h
        F2 = accel(t0 + 0.5 * h, integrate(q0, dv, h), v2)
        c2 = correct(v2, dv, h)
        v3 = v0 + F2 * h
        F3 = accel(t0 + h, integrate(q0, c2, h), v3)
        c3 = correct(v3, c2, h)
        b0, b1, b2, b3 = _RK4_B
        if self.plant._warm:
            self.d.qacc_warmstart[:] = F3
        self.q0 = integrate(q0, v0 * b0 + c1 * b1 + c2 * b2 + c3 * b3, h)
        self.v0 = v0 + (F0 * b0 + F1 * b1 + F2 * b2 + F3 * b3) * h


def _may_constrain(m: mujoco.MjModel) -> bool:
    """Whether the constraint solver can act (equalities, limits, contacts not disabled)."""
    if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT:
        return False
    return bool(
        m.neq or np.any(m.jnt_limited) or np.any(m.tendon_limited) or np.any(m.geom_contype & m.geom_conaffinity)
    )


def _smooth_acc(data: Any, tau: np.ndarray) -> np.ndarray:
    """qacc = M^-1 (qfrc_passive - qfrc_bias + tau): mj_fwdAcceleration without actuators or constraints."""
    rhs = data.qfrc_passive - data.qfrc_bias + tau
    return np.linalg.solve(data.M, rhs[:, :, None])[:, :, 0]


class BatchPlant:
    """B runs of a :class:`System` stepped by MuJoCo 4's RK4 written out by hand, the law at every stage.

    Each step is :func:`mujoco.mj_RungeKutta` (tableau, ``mj_integratePos`` stage positions, the RKMK
    velocity correction ``rkCorrectVel`` of ball/free joints, :mod:`eqv.lie`) on arrays with a leading
    run axis; every stage is one MuJoCo forward of the runs concerned (a ``mujoco.batch.Batch`` call,
    or ``mj_forward`` on one ``MjData`` for a single run) with the law's generalised force in
    ``qfrc_applied``. No process-global callback is involved, so plants in different threads are
    independent. A run that fails (non-finite state or force, MuJoCo's bad-acceleration warning, a law
    raising) is dropped from the stepping with its message; the others go on.
    """

    def __init__(
        self,
        system: System,
        law: Any,
        n: int,
        *,
        dt: float,
        hold: bool = False,
        threads: int = 1,
        model_fields: dict[str, np.ndarray] | None = None,
        models: Sequence[mujoco.MjModel] | None = None,
        engine: str = "auto",
    ) -> None:
        self.system = system
        self.model = copy.deepcopy(system.model)
        self.model.opt.timestep = dt
        self.model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        self.n, self.nq, self.nv = n, self.model.nq, self.model.nv
        self.dt, self.hold = dt, hold
        self.layout = _Layout(self.model)
        self.law = law
        self.switched = law is not None and (law.switched if isinstance(law, _ScalarLaws) else _is_switched(law, True))
        self.needs: tuple[str, ...] = tuple(getattr(law, "needs", ()) or ()) if law is not None else ()
        m0 = self.model
        # a law that reads MjData at each stage already has M, bias and passive forces from the position
        # and velocity stages: without actuators or constraints, qacc = M^-1 (passive - bias + tau)
        # (mj_fwdAcceleration) is one batched solve instead of a second full forward
        quiet_actuators = m0.na == 0 and not (
            np.any(m0.actuator_biastype) or np.any(m0.actuator_dyntype) or np.any(m0.actuator_damping)
        )  # with ctrl = 0 (never written here) they apply no force
        self._smooth = bool(self.needs) and quiet_actuators and not _may_constrain(m0)
        self._fields = (
            tuple(dict.fromkeys(self.needs + ("M", "qfrc_bias", "qfrc_passive"))) if self._smooth else self.needs
        )
        use_data = engine == "data" or (engine == "auto" and n == 1 and models is None and threads == 1)
        if use_data:
            if n != 1:
                raise InputError("the single-MjData engine runs one simulation")
            if models is not None:
                self.model = copy.deepcopy(models[0])
                self.model.opt.timestep = dt
                self.model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
                self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
            self.engine: Any = _DataEngine(self.model)
            if model_fields:
                for name, values in model_fields.items():
                    target = getattr(self.model, name, None)
                    if not isinstance(target, np.ndarray):
                        raise InputError(f"model field {name!r} is not an MjModel array")
                    target[...] = np.asarray(values)[0]
                mujoco.mj_setConst(self.model, self.engine.data)
        else:
            run_models = None
            if models is not None:
                run_models = []
                for mm in models:
                    c = copy.deepcopy(mm)
                    c.opt.timestep = dt
                    c.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
                    c.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
                    run_models.append(c)
            self.engine = _BatchEngine(self.model, n, threads, self._fields, model_fields, run_models)
        self.q = np.zeros((n, self.nq))
        self.v = np.zeros((n, self.nv))
        self.evaluations = np.zeros(n, dtype=np.int64)
        self._held: np.ndarray | None = None
        self._fail: dict[int, BaseException] = {}
        self._held_sub: np.ndarray | None = None
        self._zero = np.zeros((n, self.nv))
        self._dts = np.full(n, float(dt))
        self._zeros_t = np.zeros(n)
        self._one: _OneRun | None = None
        self._scalar: Any = None
        if isinstance(self.engine, _DataEngine) and (
            law is None or (isinstance(law, _ScalarLaws) and len(law.laws) == 1)
        ):
            self._scalar = None if law is None else law.laws[0]
            self._one = _OneRun(self, self._scalar)
        self._warm = _may_constrain(self.model)

    # -------------------------------------------------------------- one law evaluation and one forward
    def _law(self, t: np.ndarray, q: np.ndarray, v: np.ndarray, ids: np.ndarray, data: Any) -> np.ndarray:
        """The law's forces for runs ids; a run whose law raises or returns a non-finite force fails
        (its force is zero for the rest of the step, which is then discarded)."""
        law = self.law
        try:
            tau = np.asarray(law.batch(t, q, v, ids, data), dtype=float)
        except Exception as exc:
            tau = np.zeros((len(ids), self.nv))
            if len(ids) == 1:
                self._fail.setdefault(int(ids[0]), exc)
            else:
                for k, i in enumerate(ids):  # find the runs that raise; the others keep their forces
                    sub = None if data is None else StageData({f: a[k : k + 1] for f, a in data.__dict__.items()})
                    try:
                        tau[k] = law.batch(t[k : k + 1], q[k : k + 1], v[k : k + 1], ids[k : k + 1], sub)[0]
                    except Exception as e:
                        self._fail.setdefault(int(i), e)
        if tau.shape != (len(ids), self.nv):
            raise InputError(f"the law must return forces of shape ({len(ids)}, {self.nv}), got {tau.shape}")
        s = tau.sum(axis=1)
        if not np.isfinite(s).all():  # a NaN or inf entry makes the sum non-finite
            for r in np.flatnonzero(~np.isfinite(s)):
                self._fail.setdefault(
                    int(ids[r]),
                    SimulationError(f"controller returned a non-finite force {tau[r].tolist()} at t = {t[r]:.6g}"),
                )
            tau = np.where(np.isfinite(s)[:, None], tau, 0.0)
        if len(ids) == self.n:
            self.evaluations += 1
        else:
            self.evaluations[ids] += 1
        return tau

    def _accel(
        self, ids: np.ndarray, full: bool, t: np.ndarray, q: np.ndarray, v: np.ndarray, first: bool = False
    ) -> np.ndarray:
        eng = self.engine
        eng.set(ids, full, q, v)
        if self.law is None:
            tau = self._zero[: len(ids)]
        elif self.hold and not first:
            tau = self._held if full else self._held_sub  # type: ignore[assignment]
            if self._smooth:
                return _smooth_acc(eng.stage(ids, full, self._fields), tau)
        else:
            data = eng.stage(ids, full, self._fields) if self.needs else None
            tau = self._law(t, q, v, ids, data)
            if self.hold:
                self._held, self._held_sub = tau, tau
            if self._smooth:
                return _smooth_acc(data, tau)
        return eng.accel(ids, full, tau)

    def rk4(
        self, ids: np.ndarray, full: bool, q0: np.ndarray, v0: np.ndarray, t0: Any, h: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        """One MuJoCo 4 RK4 step of length h (float, or (k,) per run) of the runs ids from (q0, v0) at t0.

        The stages of ``mj_RungeKutta``: X_i = X_0 '+' h sum_j A_ij X_j, stage velocities corrected by
        ``rkCorrectVel`` before they enter the position sums, then the B-weighted combination
        (:func:`eqv.lie.rk_stage`, :func:`eqv.lie.rk_final`).
        """
        lay = self.layout
        k = len(ids)
        hr = self._dts[:k] if not isinstance(h, np.ndarray) else h
        t0 = t0 + self._zeros_t[:k]
        th = t0 + 0.5 * hr
        F0 = self._accel(ids, full, t0, q0, v0, first=True)
        c0, dv1, q1, v1 = rk_stage(q0, v0, v0, _NO_ROWS, F0, 0.5, hr, lay.lin, lay.quat)
        F1 = self._accel(ids, full, th, q1, v1)
        c1, dv2, q2, v2 = rk_stage(q0, v0, v1, dv1, F1, 0.5, hr, lay.lin, lay.quat)
        F2 = self._accel(ids, full, th, q2, v2)
        c2, dv3, q3, v3 = rk_stage(q0, v0, v2, dv2, F2, 1.0, hr, lay.lin, lay.quat)
        F3 = self._accel(ids, full, t0 + hr, q3, v3)
        if self._warm:  # MuJoCo 4 warm-starts the next step's constraint solve from the last stage
            self.engine.warm(ids, full, F3)
        return rk_final(q0, v0, c1, c2, v3, dv3, F0, F1, F2, F3, hr, lay.lin, lay.quat)

    # -------------------------------------------------------------- state, steps, records
    def set_state(self, q: np.ndarray, v: np.ndarray) -> None:
        self.q = np.array(q, dtype=float).reshape(self.n, self.nq)
        self.v = np.array(v, dtype=float).reshape(self.n, self.nv)
        if self._one is not None:
            self._one.q0, self._one.v0 = self.q[0].copy(), self.v[0].copy()

    def take_failures(self) -> dict[int, Any]:
        out, self._fail = self._fail, {}
        return out

    def step(self, ids: np.ndarray, t0: float, dt: float, switched: bool) -> None:
        """Advance the runs ids by one step dt from t0 (splitting it at the law's switches for the runs
        that cross one); failures are collected for :meth:`take_failures`."""
        one = self._one
        if one is not None:  # one run, scalar law: errors propagate to the single-run loop
            if switched:
                _step_across(one, t0, dt, self._scalar)
            else:
                one.advance(t0, dt)
            one.check(t0 + dt)
            self.q, self.v = one.q0[None, :], one.v0[None, :]
            return
        full = len(ids) == self.n
        q0 = self.q if full else self.q[ids]
        v0 = self.v if full else self.v[ids]
        if switched:
            q1, v1 = self._step_switched(ids, full, q0, v0, t0, dt)
        else:
            q1, v1 = self.rk4(ids, full, q0, v0, t0, dt)
        for i, msg in self.engine.failed(ids):
            self._fail.setdefault(i, SimulationError(msg))
        s = q1.sum(axis=1) + v1.sum(axis=1)
        if not np.isfinite(s).all():
            for k in np.flatnonzero(~np.isfinite(s)):
                self._fail.setdefault(int(ids[k]), SimulationError(f"the state became non-finite at t = {t0 + dt:.6g}"))
        if full:
            self.q, self.v = q1, v1
        else:
            q, v = self.q.copy(), self.v.copy()
            q[ids], v[ids] = q1, v1
            self.q, self.v = q, v

    def _step_switched(
        self, ids: np.ndarray, full: bool, q0: np.ndarray, v0: np.ndarray, t0: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        law = self.law
        law.select_batch(q0, v0, ids)
        f0 = law.switch_batch(q0, v0, ids)
        s0 = np.sign(f0)
        q1, v1 = self.rk4(ids, full, q0, v0, t0, dt)
        f1 = law.switch_batch(q1, v1, ids)
        cross = ~np.all(np.sign(f1) == s0, axis=1) & np.isfinite(
            q1.sum(axis=1) + v1.sum(axis=1)
        )  # a blown-up run fails
        if not cross.any():
            return q1, v1
        k = np.flatnonzero(cross)  # only the runs that cross a switch in this step split it
        qk, vk = self._split(ids[k], q0[k], v0[k], s0[k], f0[k], f1[k], t0, dt)
        q1, v1 = q1.copy(), v1.copy()
        q1[k], v1[k] = qk, vk
        return q1, v1

    def _split(
        self,
        ids: np.ndarray,
        q: np.ndarray,
        v: np.ndarray,
        s0: np.ndarray,
        f0: np.ndarray,
        f1: np.ndarray,
        t0: float,
        dt: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The runs ids cross a switch within the step: bracket each run's earliest crossing to
        DISCONTINUITY_TOL s on the old branch (:meth:`_bracket`), switch branch there and take the rest
        of the step, as :func:`_step_across` does for one run; vectorised over the runs."""
        law, rk4 = self.law, self.rk4
        n = len(ids)
        done = np.zeros(n)
        q, v, s0 = q.copy(), v.copy(), s0.copy()
        q_out, v_out = np.empty_like(q), np.empty_like(v)
        pending = np.ones(n, dtype=bool)
        o = np.arange(n)
        fs, fe = f0, f1
        while True:
            hi = self._bracket(ids[o], q[o], v[o], s0[o], fs, fe, t0 + done[o], dt - done[o])
            qa, va = rk4(ids[o], False, q[o], v[o], t0 + done[o], hi)  # on the old branch just past the crossing
            done[o] += hi
            q[o], v[o] = qa, va
            law.select_batch(q[o], v[o], ids[o])
            fs = law.switch_batch(q[o], v[o], ids[o])
            s0[o] = np.sign(fs)
            h = dt - done[o]
            qa, va = rk4(ids[o], False, q[o], v[o], t0 + done[o], h)
            fe = law.switch_batch(qa, va, ids[o])
            same = np.all(np.sign(fe) == s0[o], axis=1) | (h <= DISCONTINUITY_TOL)
            same |= ~np.isfinite(qa.sum(axis=1) + va.sum(axis=1))
            fin = o[same]
            q_out[fin], v_out[fin] = qa[same], va[same]
            pending[fin] = False
            if not pending.any():
                return q_out, v_out
            fs, fe = fs[~same], fe[~same]
            o = o[~same]

    def _bracket(
        self,
        ids: np.ndarray,
        q: np.ndarray,
        v: np.ndarray,
        s0: np.ndarray,
        f_lo: np.ndarray,
        f_hi: np.ndarray,
        t0: np.ndarray,
        h: np.ndarray,
    ) -> np.ndarray:
        """Sub-step lengths hi (k,) just past each run's earliest crossing within h: the crossing is
        bracketed as [lo, hi] with hi - lo <= DISCONTINUITY_TOL, no sign change at lo and one at hi.

        The bracket shrinks by the Illinois variant of regula falsi on g = min_j s0_j f_j (negative
        exactly where a component's sign differs from s0), nudged to land within TOL/2 of a bracket end
        once close, and by bisection where that stalls or a switch value was exactly zero at the start;
        a handful of sub-steps instead of ~37 bisections per crossing.
        """
        law, rk4, tol = self.law, self.rk4, DISCONTINUITY_TOL
        lo, hi = np.zeros(len(ids)), np.array(h, dtype=float)
        g_lo = np.min(s0 * f_lo, axis=1)
        g_hi = np.min(s0 * f_hi, axis=1)
        secant = (g_lo > 0) & np.all(s0 != 0, axis=1) & np.isfinite(g_hi)
        side = np.zeros(len(ids))
        slow = np.zeros(len(ids), dtype=np.int64)
        last = np.full(len(ids), np.nan)
        while True:
            wide = hi - lo > tol
            if not wide.any():
                return hi
            w = np.flatnonzero(wide)
            a, b, ga, gb = lo[w], hi[w], g_lo[w], g_hi[w]
            mid = 0.5 * (a + b)
            with np.errstate(divide="ignore", invalid="ignore"):
                x = (a * gb - b * ga) / (gb - ga)
            ok = secant[w] & (slow[w] < 2) & np.isfinite(x)
            # converged onto one end: step 0.9 TOL past it, so that the bracket closes at the next update
            near = ok & (np.abs(x - last[w]) < 0.5 * tol)
            x = np.where(near, np.where(side[w] < 0, last[w] - 0.9 * tol, last[w] + 0.9 * tol), x)
            x = np.where(ok, np.clip(x, a + 0.05 * tol, b - 0.05 * tol), mid)
            last[w] = x
            qa, va = rk4(ids[w], False, q[w], v[w], t0[w], x)
            f = law.switch_batch(qa, va, ids[w])
            crossed = ~np.all(np.sign(f) == s0[w], axis=1)
            g = np.min(s0[w] * f, axis=1)
            hi[w] = np.where(crossed, x, b)
            lo[w] = np.where(crossed, a, x)
            g_hi[w] = np.where(crossed, g, gb)
            g_lo[w] = np.where(crossed, np.where(side[w] < 0, 0.5 * ga, ga), g)  # Illinois: halve the kept end
            g_hi[w] = np.where(~crossed & (side[w] > 0), 0.5 * g_hi[w], g_hi[w])
            side[w] = np.where(crossed, -1.0, 1.0)
            shrunk = (hi[w] - lo[w]) <= 0.5 * (b - a)
            slow[w] = np.where(shrunk, 0, np.where(ok, slow[w] + 1, 0))

    def observe(self, ids: np.ndarray, t: float, switched: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, v, tau) of the runs ids at a recorded state, after a full forward (derived fields, energy)."""
        if self._one is not None:
            return self._one.observe(t, self._scalar, switched)
        full = len(ids) == self.n
        q = self.q if full else self.q[ids]
        v = self.v if full else self.v[ids]
        if switched:
            self.law.select_batch(q, v, ids)
        eng = self.engine
        eng.set(ids, full, q, v)
        if self.law is None:
            tau = self._zero[: len(ids)]
        else:
            data = eng.stage(ids, full, self._fields) if self.needs else None
            tau = self._law(np.full(len(ids), t), q, v, ids, data)
            if self.hold:
                self._held, self._held_sub = tau, tau
        eng.accel(ids, full, tau, sensors=True)
        return q, v, np.array(tau, dtype=float)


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
            need = per_row * self.n_records
            if need > self.budget:
                label = self.infos[0].label if self.n == 1 else f"{self.infos[0].label} (batch of {self.n})"
                raise InputError(
                    f"{label}: the recording would need {need / 1e9:.3g} GB ({self.n_records} rows of "
                    f"{per_row / 1e3:.3g} kB) but the memory budget is {self.budget / 1e9:.3g} GB; lower t_final "
                    f"or raise record_every (or set EQV_MEMORY_BUDGET in bytes)"
                )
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
        if not self.arrays:
            return Trajectory(
                info.label,
                np.zeros(0),
                {},
                np.zeros((0, nb, 3)),
                np.zeros((0, nb, 4)),
                info.body_names,
                steps,
                complete,
                stopped,
                evaluations,
                error,
            )
        sig = {name: a[:k, i] for name, a in self.arrays.items() if name not in (_XPOS, _XQUAT)}
        return Trajectory(
            info.label,
            self.t[:k].copy(),
            sig,
            self.arrays[_XPOS][:k, i],
            self.arrays[_XQUAT][:k, i],
            info.body_names,
            steps,
            complete,
            stopped,
            evaluations,
            error,
        )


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

    def fail(fails: dict[int, Any], step: int) -> np.ndarray:
        for i, exc in fails.items():
            failures.setdefault(i, (step, exc if isinstance(exc, BaseException) else SimulationError(str(exc))))
        return np.array(sorted(fails), dtype=int)

    def record(step: int, ids: np.ndarray) -> np.ndarray:
        """Record the runs ids at step; returns the runs that go on (not failed, not stopped)."""
        t = step * dt
        q, v, tau = plant.observe(ids, t, switched)
        bad = plant.take_failures()
        s = q.sum(axis=1) + v.sum(axis=1)
        for k in np.flatnonzero(~np.isfinite(s)):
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
    step = 0
    ended: BaseException | None = None
    try:
        active = record(0, active)
        while step < nsteps and active.size:
            plant.step(active, step * dt, dt, switched)
            step += 1
            bad = plant.take_failures()
            if bad:
                gone = fail(bad, step - 1)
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
            if bar is not None and step % 1000 == 0:
                bar.update(1000)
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


def _batched_states(system: System, n: int | None, q0: Any, v0: Any) -> tuple[int, np.ndarray, np.ndarray]:
    """(B, q0 (B, nq), v0 (B, nv)) from batched or single initial states (default: the keyframe)."""
    kq, kv = system.initial_state()
    qs = None if q0 is None else np.asarray(q0, dtype=float)
    vs = None if v0 is None else np.asarray(v0, dtype=float)
    sizes = {a.shape[0] for a in (qs, vs) if a is not None and a.ndim == 2}
    if n is None:
        if len(sizes) > 1:
            raise InputError(f"q0 and v0 have different numbers of runs: {sorted(sizes)}")
        n = sizes.pop() if sizes else 1
    if sizes and sizes != {n}:
        raise InputError(f"initial states for {sorted(sizes)} runs given for a batch of {n}")
    qs = np.broadcast_to(kq if qs is None else qs, (n, system.nq)) if qs is None or qs.ndim == 1 else qs
    vs = np.broadcast_to(kv if vs is None else vs, (n, system.nv)) if vs is None or vs.ndim == 1 else vs
    if qs.shape != (n, system.nq) or vs.shape != (n, system.nv):
        raise InputError(f"q0 must be (B, {system.nq}) and v0 (B, {system.nv}), got {qs.shape} and {vs.shape}")
    qs, vs = np.array(qs, dtype=float), np.array(vs, dtype=float)
    for i in range(n):
        qs[i], vs[i] = system.check_state(qs[i], vs[i])
    return n, qs, vs


def _prepare_law(controller: Any, n: int, nv: int, prefer_scalar: bool) -> Any:  # noqa: C901
    """The batch law the plant evaluates: the controller's own batch methods, or its scalar call."""
    if controller is None:
        return None
    if isinstance(controller, (list, tuple)):
        law: Any = _ScalarLaws(controller, nv)
    elif _is_batch_law(controller) and not (prefer_scalar and n == 1 and callable(controller)):
        law = controller
    elif n == 1 and callable(controller):
        law = _ScalarLaws([controller], nv)
    else:
        raise InputError(
            "a batch of runs needs a batch law (with start/batch methods, e.g. eqv.laws.RigidBodyLoop) "
            "or a list of one scalar law per run"
        )
    law.start(n)
    return law


def _sinks_by_run(sinks: Any, n: int) -> dict[int, list[Sink]]:
    if isinstance(sinks, dict):
        out = {int(i): list(ss) for i, ss in sinks.items()}
        bad = [i for i in out if not 0 <= i < n]
        if bad:
            raise InputError(f"sinks given for runs {bad} of a batch of {n}")
        return out
    return {0: list(sinks)} if sinks else {}


def _mujoco_runs(
    system: System,
    controller: Any,
    *,
    n: int | None,
    single: bool,
    t_final: float,
    q0: Any,
    v0: Any,
    dt: float | None,
    record_every: int,
    signals: Callable[..., dict[str, Any]] | None,
    stop: Callable[..., Any] | None,
    sinks: Any,
    hold: bool,
    progress: bool,
    label: str,
    stop_request: StopRequest | None,
    memory_budget: int | None,
    threads: int,
    model_fields: dict[str, np.ndarray] | None,
    models: Sequence[mujoco.MjModel] | None,
    engine: str,
) -> tuple[list[Trajectory], dict[int, tuple[int, BaseException]], BaseException | None]:
    dt = float(system.model.opt.timestep if dt is None else dt)
    _validate(t_final, dt, record_every)
    nsteps = int(round(t_final / dt))
    if nsteps < 1:
        raise InputError(f"t_final = {t_final!r} is shorter than one step dt = {dt!r}")
    n, qs, vs = _batched_states(system, n, q0, v0)
    if models is not None and len(models) != n:
        raise InputError(f"{len(models)} models given for {n} runs")
    law = _prepare_law(controller, n, system.nv, prefer_scalar=single)
    plant = BatchPlant(
        system, law, n, dt=dt, hold=hold, threads=threads, model_fields=model_fields, models=models, engine=engine
    )
    plant.set_state(qs, vs)
    names = _body_names(plant.model)
    n_records = nsteps // record_every + 1 + (1 if nsteps % record_every else 0)
    labels = [label] if n == 1 else [f"{label}[{i}]" for i in range(n)]
    by_run = _sinks_by_run(sinks, n)
    infos = [
        RunInfo(
            labels[i],
            plant.model if i not in by_run or n == 1 else plant.engine.model_of(i),
            names,
            dt,
            dt * record_every,
            n_records,
        )
        for i in range(n)
    ]
    budget = MEMORY_BUDGET if memory_budget is None else int(memory_budget)
    recorder = _BatchRecorder(n, n_records, infos, by_run, budget)
    try:
        return _batch_loop(
            plant,
            recorder,
            nsteps=nsteps,
            dt=dt,
            record_every=record_every,
            signals=signals,
            stop=stop,
            single=single,
            request=STOP if stop_request is None else stop_request,
            label=label,
            progress=progress,
        )
    finally:
        plant.engine.close()


def simulate_batch(
    system: System,
    controller: Any = None,
    *,
    t_final: float,
    q0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    n: int | None = None,
    dt: float | None = None,
    record_every: int = 1,
    signals: Callable[..., dict[str, Any]] | None = None,
    stop: Callable[..., Any] | None = None,
    sinks: Sequence[Sink] | dict[int, Sequence[Sink]] = (),
    hold: bool = False,
    progress: bool = False,
    label: str = "mujoco",
    stop_request: StopRequest | None = None,
    memory_budget: int | None = None,
    threads: int = 1,
    model_fields: dict[str, np.ndarray] | None = None,
    models: Sequence[mujoco.MjModel] | None = None,
) -> list[Trajectory]:
    """Run B closed-loop MuJoCo simulations together (the loop of :func:`simulate`, batched).

    The runs share the model (up to ``model_fields`` / ``models`` dispersions), the step and the
    recording times; each has its own initial state, law parameters and branches, switch crossings
    (only the runs that cross a switch in a step split it), stop and failure. Every run equals the same
    run alone (``simulate_batch`` with B = 1, or :func:`simulate`) to rounding.

    Parameters
    ----------
    system : System
        The model.
    controller : batch law, list of scalar laws, or scalar law (B = 1)
        A :class:`BatchLaw` (``start``/``batch``, optionally ``needs`` and ``switch_batch``/
        ``select_batch``; e.g. :class:`eqv.laws.RigidBodyLoop`, :class:`eqv.laws.ChainLaw`), one
        scalar law ``(t, q, v) -> tau`` per run, or None.
    t_final, dt, record_every, hold, progress, label, stop_request, memory_budget
        As in :func:`simulate`.
    q0, v0 : ndarray (B, nq), (B, nv) or (nq,), (nv,), optional
        Initial states (a single state is used for every run; default the ``initial`` keyframe).
    n : int, optional
        Number of runs B when neither q0 nor v0 has a run axis.
    signals : callable ``(t, q, v, tau, fields) -> dict``, optional
        Called with (k, ...) arrays of the k runs recorded at t; ``fields`` gives their MjData fields
        after ``mj_forward`` by attribute (``fields.energy`` (k, 2), ``fields.qacc`` ...), their dense
        mass matrices (``fields.mass_matrix``, (k, nv, nv)) and their indices in the batch
        (``fields.ids``, for per-run state). Values need a leading axis of k.
    stop : callable ``(t, q, v) -> (k,) bool``, optional
        Ends the runs for which it is True at a recorded state.
    sinks : sequence of Sink, or dict run -> sequence of Sink
        Live consumers: a sequence streams run 0, a dict the runs it names.
    threads : int
        Threads of the ``mujoco.batch.Batch`` (0: all cores).
    model_fields : dict of str -> ndarray (B, ...), optional
        Per-run MjModel fields (``Batch.expand``: ``body_mass``, ``body_inertia``, ``jnt_stiffness``,
        ``body_pos`` ...), then ``mj_setConst`` per run.
    models : sequence of MjModel, optional
        One model of the same sizes per run (``Batch.set_models``; e.g. compiled with other lengths).

    Returns
    -------
    list of Trajectory
        One per run; a failed run's is partial (``complete`` False, ``error`` its message), a stopped
        run's has ``stopped_early``. Raises :class:`~eqv.errors.RunInterrupted` (``partial`` = the list)
        on a stop request.
    """
    if not isinstance(system, System):
        raise InputError(f"simulate_batch needs a System, got {type(system).__name__}")
    trajs, _, ended = _mujoco_runs(
        system,
        controller,
        n=n,
        single=False,
        t_final=t_final,
        q0=q0,
        v0=v0,
        dt=dt,
        record_every=record_every,
        signals=signals,
        stop=stop,
        sinks=sinks,
        hold=hold,
        progress=progress,
        label=label,
        stop_request=stop_request,
        memory_budget=memory_budget,
        threads=threads,
        model_fields=model_fields,
        models=models,
        engine="auto",
    )
    if isinstance(ended, RunInterrupted):
        ended.partial = trajs
        raise ended
    if ended is not None:
        if isinstance(ended, InputError) and not any(len(tr.t) > 1 for tr in trajs):
            raise ended
        raise PartialRunError(f"{label} batch failed: {ended}", trajs) from ended
    return trajs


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
        k = ids[rows]
        extra = signals(t, q[rows], v[rows], tau[rows], engine.batch_fields(k))
        vals = {name: np.asarray(x, dtype=float) for name, x in extra.items()}
        for name, x in vals.items():
            if x.shape[:1] != (len(k),):
                raise InputError(f"batched signal {name!r} must have a leading run axis of {len(k)}, got {x.shape}")
        return vals

    try:
        return call(slice(None)), np.ones(len(ids), dtype=bool), {}
    except InputError as exc:
        if "leading run axis" in str(exc) or len(ids) == 1:
            raise
        first: BaseException = exc
    except Exception as exc:
        if len(ids) == 1:
            raise
        first = exc
    parts: list[dict[str, np.ndarray]] = []
    keep = np.zeros(len(ids), dtype=bool)
    errors: dict[int, BaseException] = {}
    for r in range(len(ids)):
        try:
            parts.append(call(slice(r, r + 1)))
            keep[r] = True
        except Exception as e:
            errors[int(ids[r])] = e
    if not parts:
        raise first
    return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}, keep, errors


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


def _single_mujoco_run(system: System, controller: Any, *, label: str, **kw: Any) -> Trajectory:
    """One MuJoCo run through the batched loop (B = 1), with the single-run errors of :func:`simulate`."""
    for name in ("q0", "v0"):
        x = kw[name]
        if x is not None and np.ndim(x) != 1:
            raise InputError(f"{name} must be one state of shape ({system.nq if name == 'q0' else system.nv},)")
    trajs, failures, ended = _mujoco_runs(
        system,
        controller,
        n=1,
        single=True,
        label=label,
        threads=1,
        model_fields=None,
        models=None,
        engine="auto",
        **kw,
    )
    tr = trajs[0]
    if isinstance(ended, RunInterrupted):
        ended.partial = tr
        raise ended
    if 0 in failures and ended is None:
        step, ended = failures[0]
    else:
        step = tr.steps
    if ended is None:
        return tr
    if isinstance(ended, InputError) and step == 0:
        raise ended
    dt = float(system.model.opt.timestep if kw["dt"] is None else kw["dt"])
    raise PartialRunError(f"{label} run failed at step {step} (t = {step * dt:.6g} s): {ended}", tr) from ended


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
    engine: str = "rk4",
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
    engine : {"rk4", "callback"}
        MuJoCo plants: ``"rk4"`` (default) steps MuJoCo 4's RK4 written out in :class:`BatchPlant`
        (the batched loop with one run: the law evaluated at each stage without any process-global
        state, so runs in different threads are independent); ``"callback"`` is the legacy path
        (``mj_step`` with the law installed as the process-global ``mjcb_control``; not thread-safe).

    Returns
    -------
    Trajectory
        Raises :class:`~eqv.errors.PartialRunError` (with ``.partial``) if the run fails mid-way.
    """
    is_mujoco = isinstance(plant, System)
    if engine not in ("rk4", "callback"):
        raise InputError(f"engine must be 'rk4' or 'callback', got {engine!r}")
    if is_mujoco and engine == "rk4":
        if method != "rk4":
            raise InputError("MuJoCo plants step with MuJoCo's RK4; adaptive methods are for ODE models")
        return _single_mujoco_run(
            plant,  # type: ignore[arg-type]
            controller,
            t_final=t_final,
            q0=q0,
            v0=v0,
            dt=dt,
            record_every=record_every,
            signals=signals,
            stop=stop,
            sinks=sinks,
            hold=hold,
            progress=progress,
            label=label,
            stop_request=stop_request,
            memory_budget=memory_budget,
        )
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
