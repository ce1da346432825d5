"""The single-run plants of :func:`eqv.sim.simulate` other than the default MuJoCo path: the
:class:`ODEModel` protocol, :class:`ODEPlant` and its fixed RK4 step :func:`rk4_step`, and
:class:`MujocoPlant`, the legacy ``engine="callback"`` path (``mj_step`` with the law as
``mjcb_control``; this module is the only place that touches ``mujoco.set_mjcb_control``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import mujoco
import numpy as np

from eqv import rk4
from eqv.errors import InputError, SimulationError
from eqv.sim.records import Observation
from eqv.system import System

Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]

_sum = np.add.reduce  # ndarray.sum without its Python wrapper (half the cost on a few entries)


def finite_sum(x: np.ndarray) -> bool:
    """Whether every entry of x is finite, by its sum (a NaN or inf entry makes the sum non-finite):
    on a few entries Python's sum of the list is three times faster than any numpy reduction."""
    if x.size > 64:
        return math.isfinite(float(_sum(x.ravel())))
    return math.isfinite(sum(x.tolist() if x.ndim == 1 else x.ravel().tolist()))


def checked_force(tau: Any, nv: int, t: float) -> np.ndarray:
    """A single-run law's force as an (nv,) float array; a wrong shape is an InputError (never
    broadcast: a (1,) force on every dof is a bug), a non-finite entry a SimulationError."""
    if not isinstance(tau, np.ndarray):
        tau = np.asarray(tau, dtype=float)
    if tau.shape != (nv,):
        raise InputError(f"controller must return a generalised force of shape ({nv},), got {tau.shape}")
    if not finite_sum(tau):
        raise SimulationError(f"controller returned a non-finite force {tau.tolist()} at t = {t:.6g}")
    return tau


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
            d.qfrc_applied[:] = checked_force(self.controller(d.time, d.qpos.copy(), d.qvel.copy()), self.nv, d.time)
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

        def f(i: int, z: np.ndarray) -> np.ndarray:
            qq = sys_.normalize(z[:nq])
            vv, yd = model.rhs(t + rk4.C[i] * h, qq, z[nq:], i)
            return np.concatenate([sys_.qdot(qq, vv), yd])

        z = rk4.step(f, np.concatenate([q, y]), h)
        return sys_.normalize(z[:nq]), z[nq:]
    if sys_ is None or q.size == 0:
        return q, rk4.step(lambda i, yy: model.rhs(t + rk4.C[i] * h, q, yy, i)[1], y, h)
    m = sys_.model
    qs = np.empty_like(q)
    V: list[np.ndarray] = []

    def g(i: int, yy: np.ndarray) -> np.ndarray:  # stage positions mj_integratePos(q, a_i v_{i-1}, h)
        qs[:] = q
        if i > 0:
            mujoco.mj_integratePos(m, qs, V[-1], rk4.A_SUB[i - 1] * h)
        vi, ki = model.rhs(t + rk4.C[i] * h, qs, yy, i)
        V.append(vi)
        return ki

    y1 = rk4.step(g, y, h)
    q = q.copy()
    mujoco.mj_integratePos(m, q, rk4.combine(rk4.B, V), h)
    return q, y1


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

    def advance_steps(self, step0: int, h: float, k: int) -> int:
        """Up to k steps h from t = step0 h (at least one): the model's ``steps(step0, h, q, y, k) -> (q, y,
        taken)`` where it has one (the same steps as k calls of :meth:`advance`), else one :meth:`advance`.
        Returns the steps taken."""
        steps = getattr(self.ode, "steps", None)
        if steps is None or k < 2:
            self.advance(step0 * h, h)
            return 1
        q, y, taken = steps(step0, h, self._q, self._y, k)
        self.evaluations += 4 * taken
        if not (np.isfinite(q).all() and np.isfinite(y).all()):
            raise SimulationError(f"the state became non-finite at t = {(step0 + taken) * h:.6g}")
        self._q, self._y = q, y
        return int(taken)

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
