"""The MuJoCo plant: :class:`BatchPlant`, B runs of a :class:`~eqv.system.System` stepped by MuJoCo 4's
RK4 written out by hand with the law at every stage (per-run switch location included), and
:class:`_OneRun`, its single-run path on one ``MjData`` with a scalar law.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Sequence

import mujoco
import numpy as np

from eqv import mjc, rk4
from eqv.errors import InputError, SimulationError
from eqv.lie import rk_correct
from eqv.sim.batch_law import State, _new_state, _OneStateLaw, _ScalarLaws, _StateLaws
from eqv.sim.engines import StageData, _BatchEngine, _DataEngine, _Layout
from eqv.sim.kernel import (
    READS_DYNAMICS,
    READS_M,
    READS_NOTHING,
    forces_kernel,
    fused_batch_kernel,
    stage_kernels,
)
from eqv.sim.plants import checked_force, finite_sum
from eqv.sim.switching import DISCONTINUITY_TOL, _is_switched, _step_across
from eqv.system import System

_NO_ROWS = np.zeros((0, 0))
_ONE_ID = np.zeros(1, dtype=np.int64)  # the ids of a single run

_STAGES: Any = "unset"  # eqv.sim.kernel.stage_kernels(), on first use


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
        self._pointers: tuple[int, int] | None = None  # (mjModel*, mjData*) for the compiled stage, on first use
        self.stepped = 0  # the steps :meth:`run` completed
        if isinstance(law, _OneStateLaw):  # a law(t, s): called directly at every stage
            self._user, self._t, self._shape, self._few = law.law, np.zeros(1), (1, self.nv), self.nv <= 64
            self.evaluate = self._evaluate_state  # type: ignore[method-assign]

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

    def evaluate(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        """The law's force at (t, q, v), checked and put in qfrc_applied."""
        self.qfrc[:] = checked_force(self.law(t, q, v), self.nv, t)
        self.evaluations += 1

    def _evaluate_state(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        """:meth:`evaluate` of a law ``law(t, s)`` (:class:`~eqv.sim.Law`), called on one row directly
        (the checks of :class:`_OneStateLaw` and :func:`checked_force` in one place)."""
        self._t[0] = t
        tau = self._user(self._t, _new_state(State, (q[None], v[None], _ONE_ID, None)))
        if type(tau) is not np.ndarray:
            tau = np.asarray(tau, dtype=float)
        if tau.shape != self._shape:  # never broadcast: a (nv,) force for k runs is a bug
            raise InputError(f"the law must return forces of shape {self._shape} for 1 run, got {tau.shape}")
        finite = math.isfinite(sum(tau.tolist()[0])) if self._few else finite_sum(tau)  # NaN/inf: sum not finite
        if not finite:
            raise SimulationError(f"controller returned a non-finite force {tau[0].tolist()} at t = {t:.6g}")
        self.qfrc[:] = tau  # (1, nv) into (nv,)
        self.evaluations += 1

    def run(self, step0: int, nsteps: int, dt: float, law: Any) -> int:
        """nsteps steps dt from step step0 (each split at the law's switches when ``law`` is a switched
        law, else None), checked after each; returns nsteps, or raises with :attr:`stepped` the steps
        completed. Step i starts at t = i dt, as the loop's one-step path has it."""
        advance, check = self.advance, self.check
        for k in range(nsteps):
            self.stepped = k
            t = (step0 + k) * dt
            if law is None:
                advance(t, dt)
            else:
                _step_across(self, t, dt, law)
            check(t + dt)
        self.stepped = nsteps
        return nsteps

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

    def _advance_free(self, h: float, nsteps: int = 1) -> None:
        """Uncontrolled steps: ``mj_step`` (RK4) on the private model, which equals the hand RK4 (nsteps
        in one call: the same as one call per step, the state being MuJoCo's own in between)."""
        m, d = self.m, self.d
        self.qpos[:] = self.q0
        self.qvel[:] = self.v0
        self.qfrc[:] = 0.0
        m.opt.timestep = h
        try:
            mujoco.mj_step(m, d, nsteps)
        finally:
            m.opt.timestep = self.plant.dt
        self.q0, self.v0 = self.qpos.copy(), self.qvel.copy()

    def _advance_compiled(self, stages: Any, t0: float, h: float) -> None:
        """The step with each stage's arithmetic in one compiled call (:func:`eqv.sim.kernel.stage_kernels`,
        the MuJoCo plant's one compiled RK4), the forward by ``mj_forwardSkip`` and the law between (a
        law with a compiled variant is stepped whole by :class:`_CompiledRuns` instead)."""
        W, qpos, qvel, qacc = self._W, self.qpos, self.qvel, self.qacc
        m, d, evaluate, fwd, (step, _, ipos) = self.m, self.d, self.evaluate, mujoco.mj_forwardSkip, stages
        W[0, : self.nq] = qpos[:] = self.q0
        W[1, : self.nv] = qvel[:] = self.v0
        if self._pointers is None:
            self._pointers = (mjc.model_pointer(self.m), mjc.data_pointer(self.d))
        mp, quat = self._pointers[0], self.quat_dofs
        every = not self.hold
        _, n1, n2, n3 = rk4.C
        for i, t in ((0, t0), (1, t0 + n1 * h), (2, t0 + n2 * h), (3, t0 + n3 * h)):
            if i == 0 or every:
                evaluate(t, qpos.copy(), qvel.copy())  # the law's force into qfrc_applied
            fwd(m, d, 0, 1)
            step(i, W, qpos, qvel, qacc, h, mp, quat, ipos)
        if self.plant._warm:
            d.qacc_warmstart[:] = W[5, : self.nv]
        self.q0, self.v0 = qpos.copy(), qvel.copy()

    def advance(self, t0: float, h: float) -> None:
        """One MuJoCo 4 RK4 step (mj_RungeKutta with rkCorrectVel) of length h from the current state."""
        if self.law is None:  # nothing to evaluate at the stages: MuJoCo's own RK4 is the same step
            return self._advance_free(h)
        global _STAGES
        if isinstance(_STAGES, str):
            _STAGES = stage_kernels()
        if _STAGES is not None:
            return self._advance_compiled(_STAGES, t0, h)
        q0, v0 = self.q0, self.v0  # the numpy reference of the compiled stages
        integrate, correct, accel = self.integrate, self.correct, self.accel
        (a1, a2, a3), (_, n1, n2, n3), (b0, b1, b2, b3) = rk4.A_SUB, rk4.C, rk4.B  # the one tableau
        F0 = accel(t0, q0, v0, True)
        dv = a1 * v0
        v1 = v0 + (a1 * F0) * h
        F1 = accel(t0 + n1 * h, integrate(q0, dv, h), v1)
        c1 = correct(v1, dv, h)
        dv = a2 * c1
        v2 = v0 + (a2 * F1) * h
        F2 = accel(t0 + n2 * h, integrate(q0, dv, h), v2)
        c2 = correct(v2, dv, h)
        dv = a3 * c2
        v3 = v0 + (a3 * F2) * h
        F3 = accel(t0 + n3 * h, integrate(q0, dv, h), v3)
        c3 = correct(v3, dv, h)
        if self.plant._warm:
            self.d.qacc_warmstart[:] = F3
        self.q0 = integrate(q0, v0 * b0 + c1 * b1 + c2 * b2 + c3 * b3, h)
        self.v0 = v0 + (F0 * b0 + F1 * b1 + F2 * b2 + F3 * b3) * h


class _CompiledRuns:
    """The steps of a batch's runs with the law's compiled batch face (``law.compiled_batch()``), switch
    location included: the runs split into one chunk per thread, each chunk one call of
    :func:`eqv.sim.kernel.fused_batch_kernel` on the thread's own MjData (numba releases the GIL)."""

    def __init__(self, plant: "BatchPlant", kern: Any, face: Any, reads: int, threads: int) -> None:
        import os

        eng: _BatchEngine | _DataEngine = plant.engine
        self.kern, (fwd, ipos, fwdpos, fullM, fwdvel) = kern
        # force, switch, select (their addresses) and the runs' parameter rows
        self.face: tuple[Any, ...] = (*(mjc.address(f) for f in face[:3]), face[3])
        self.models, model_of = eng.models_of_runs()  # kept alive: the kernel holds their addresses
        self.addrs = np.array([mjc.model_pointer(mm) for mm in self.models], dtype=np.int64)
        self.model_of = np.asarray(model_of, dtype=np.int64)
        self.threads = max(1, min(threads if threads > 0 else (os.cpu_count() or 1), plant.n))
        self.datas = [mujoco.MjData(self.models[0]) for _ in range(self.threads)]
        warm = plant._warm
        warmstart = eng.warmstart if warm else np.zeros((0, 0))
        self.mj = [
            (mjc.data_pointer(d), d.qpos, d.qvel, d.qacc, d.qfrc_applied, d.qacc_warmstart, warmstart, warm, fwd, ipos)
            + (reads, fwdpos, fullM, np.zeros(plant.nv * (plant.nv + 2)), fwdvel, d.qfrc_bias, d.qfrc_passive)
            for d in self.datas
        ]
        self.work = [np.zeros((11, max(plant.nq, plant.nv))) for _ in range(self.threads)]
        self.quat = np.array([va for _, va in plant.layout.quats], dtype=np.int64)
        self.hold = plant.hold
        self.nv = plant.nv

    def _chunk(
        self, c: int, sl: slice, inputs: tuple[np.ndarray, ...], when: tuple[Any, ...], out: tuple[np.ndarray, ...]
    ) -> None:
        if sl.start is None and sl.stop is None:  # the whole call on this thread: no views
            rows, Q, V = inputs
            Qo, Vo, F, bad, evals, done = out
        else:
            rows, Q, V = (x[sl] for x in inputs)
            Qo, Vo, F, bad, evals, done = (x[sl] for x in out)
        step0, nsteps, dt, switched = when
        self.kern(
            *self.face, rows, Q, V, int(step0), int(nsteps), float(dt), self.hold, bool(switched), DISCONTINUITY_TOL,
            self.addrs, self.model_of, self.mj[c], self.work[c], self.quat, Qo, Vo, F, bad, evals, done,
        )  # fmt: skip

    def forces(self, ids: np.ndarray, t: float, q: np.ndarray, v: np.ndarray, switched: bool) -> np.ndarray:
        """The law's forces (k, nv) of the runs ids at a recorded state (:func:`eqv.sim.kernel._forces_py`)."""
        force, _, select, rows = self.face
        out = np.empty((len(ids), self.nv))
        forces_kernel(
            force, select, rows, np.ascontiguousarray(ids, dtype=np.int64), float(t), np.ascontiguousarray(q),
            np.ascontiguousarray(v), bool(switched), self.addrs, self.model_of, self.mj[0], out,
        )  # fmt: skip
        return out

    def steps(
        self, ids: np.ndarray, q0: np.ndarray, v0: np.ndarray, step0: int, nsteps: int, dt: float, switched: bool
    ) -> tuple[np.ndarray, ...]:
        """(q, v, F, bad, evals, done) of the runs ids after nsteps steps dt from step step0 (each split at
        the law's switches with ``switched``); a run stops at its first failure. See the kernel."""
        k = len(ids)
        rows = np.ascontiguousarray(ids, dtype=np.int64)
        inputs = (rows, np.ascontiguousarray(q0), np.ascontiguousarray(v0))
        when = (step0, nsteps, dt, switched)
        out: tuple[np.ndarray, ...] = (np.empty_like(inputs[1]), np.empty_like(inputs[2]), np.zeros((k, self.nv)))
        out += (np.empty(k, np.int64), np.empty(k, np.int64), np.empty(k, np.int64))
        nt = min(self.threads, max(1, k // _ROWS_PER_THREAD))  # a few runs: one thread
        if nt == 1:
            self._chunk(0, slice(None), inputs, when, out)
        else:
            cuts = np.linspace(0, k, nt + 1).astype(int)
            pool = _pool(nt - 1)
            futures = [
                pool.submit(self._chunk, c, slice(cuts[c], cuts[c + 1]), inputs, when, out) for c in range(1, nt)
            ]
            self._chunk(0, slice(cuts[0], cuts[1]), inputs, when, out)
            for f in futures:
                f.result()
        return out


#: The MjData fields a batch face is given at each stage, by what it reads (a law whose ``needs`` are
#: among them can be stepped by its face).
_FACE_GIVES: dict[int, tuple[str, ...]] = {
    READS_NOTHING: (),
    READS_M: ("M",),
    READS_DYNAMICS: ("M", "qfrc_bias", "qfrc_passive"),
}

_POOL: Any = None
#: Fewest runs a thread of the compiled steps takes (a chunk of ~32 rigid-body steps is ~0.3 ms,
#: ten times the cost of handing it to a pool thread).
_ROWS_PER_THREAD = 32


def _pool(workers: int) -> Any:
    """The process's thread pool for compiled chunks (grown on demand; chunks of different batches
    never share an MjData, so batches in different threads may use it at once)."""
    global _POOL
    from concurrent.futures import ThreadPoolExecutor

    if _POOL is None or _POOL._max_workers < workers:
        _POOL = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="eqv-batch")
    return _POOL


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
        # the law's compiled batch face (one that reads nothing but q, v and perhaps M, or M and the bias
        # and passive forces): the steps of _CompiledRuns on their own threads; the Batch then only
        # forwards the recorded states
        face_law = law  # the law whose compiled variant may step the runs (started by _prepare_law)
        if isinstance(law, _ScalarLaws) and len(law.laws) == 1 and isinstance(law.laws[0], _OneStateLaw):
            face_law = law.laws[0].law  # one run of a law(t, s)
        elif isinstance(law, _StateLaws):
            face_law = law.law
        get_face = None
        reads = (
            READS_DYNAMICS
            if getattr(face_law, "face_reads_dynamics", False)
            else (READS_M if getattr(face_law, "face_reads_M", False) else READS_NOTHING)
        )
        needs = set(getattr(face_law, "needs", ()) or ())
        if face_law is not None and needs <= set(_FACE_GIVES[reads]):  # what the kernel gives the face
            get_face = getattr(face_law, "compiled_batch", None)
        face = get_face() if get_face is not None else None
        kern = None if face is None else fused_batch_kernel()
        compiled = None if face is None or kern is None else (kern, face, reads)
        self._face_law = face_law if compiled is not None else None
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
            nthread = 1 if compiled is not None else threads
            self.engine = _BatchEngine(self.model, n, nthread, self._fields, model_fields, run_models)
        self.q = np.zeros((n, self.nq))
        self.v = np.zeros((n, self.nv))
        self.evaluations = np.zeros(n, dtype=np.int64)
        self._held: np.ndarray | None = None
        self._fail: dict[int, BaseException] = {}
        self._fail_at: dict[int, int] = {}
        self._held_sub: np.ndarray | None = None
        self._zero = np.zeros((n, self.nv))
        self._dts = np.full(n, float(dt))
        self._zeros_t = np.zeros(n)
        self._one: _OneRun | None = None
        self._scalar: Any = None
        self.stepped = 0  # the steps the last :meth:`advance` completed (when it raised)
        if isinstance(self.engine, _DataEngine) and (
            law is None or (isinstance(law, _ScalarLaws) and len(law.laws) == 1)
        ):
            self._scalar = None if law is None else law.laws[0]
            self._one = _OneRun(self, self._scalar)
        self._warm = _may_constrain(self.model)
        self._mp: int | None = None  # the model's address for the compiled stages, on first use
        self._quat_dofs = np.array([va for _, va in self.layout.quats], dtype=np.int64)
        self._compiled = None if compiled is None else _CompiledRuns(self, *compiled, threads)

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
        ``rkCorrectVel`` before they enter the position sums, then the B-weighted combination: each
        stage's arithmetic for every run in one compiled call (:func:`eqv.sim.kernel.stage_kernels`, the
        arithmetic of a run stepped alone, so a run of a batch is the run alone bit for bit), or the
        numpy reference (:meth:`_rk4_reference`) without the compiled stages.
        """
        global _STAGES
        if isinstance(_STAGES, str):
            _STAGES = stage_kernels()
        k = len(ids)
        hr = self._dts[:k] if not isinstance(h, np.ndarray) else h
        t0 = t0 + self._zeros_t[:k]
        if _STAGES is None:
            return self._rk4_reference(ids, full, q0, v0, t0, hr)
        _, rows, ipos = _STAGES
        if self._mp is None:
            self._mp = mjc.model_pointer(self.model)  # mj_integratePos reads the joints: one for every run
        nq, nv = self.nq, self.nv
        W = np.empty((k, 11, max(nq, nv)))  # every entry the stages read is written first
        W[:, 0, :nq], W[:, 1, :nv] = q0, v0
        Q, V = np.array(q0, dtype=float, order="C"), np.array(v0, dtype=float, order="C")
        quat = self._quat_dofs
        for i, c in enumerate(rk4.C):  # the one tableau
            F = self._accel(ids, full, t0 + c * hr, Q.copy(), V.copy(), first=i == 0)
            F = np.ascontiguousarray(F, dtype=float)
            rows(i, W, Q, V, F, np.ascontiguousarray(hr, dtype=float), self._mp, quat, ipos)
        if self._warm:  # MuJoCo 4 warm-starts the next step's constraint solve from the last stage
            self.engine.warm(ids, full, W[:, 5, :nv])
        return Q, V

    def _rk4_reference(
        self, ids: np.ndarray, full: bool, q0: np.ndarray, v0: np.ndarray, t0: np.ndarray, hr: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`rk4` in numpy (``mujoco.mj_integratePos`` per run): the arithmetic of
        :meth:`_OneRun.advance`'s numpy reference on rows."""
        m, quat = self.model, self._quat_dofs
        (a1, a2, a3), (_, n1, n2, n3), (b0, b1, b2, b3) = rk4.A_SUB, rk4.C, rk4.B  # the one tableau
        h = hr[:, None]

        def integrate(q: np.ndarray, dv: np.ndarray) -> np.ndarray:
            out = np.array(q, dtype=float)
            for r in range(len(out)):
                mujoco.mj_integratePos(m, out[r], dv[r], float(hr[r]))
            return out

        def correct(v: np.ndarray, dv: np.ndarray) -> np.ndarray:
            if not quat.size:
                return v
            return np.stack([rk_correct(v[r], dv[r], float(hr[r]), quat) for r in range(len(v))])

        F0 = self._accel(ids, full, t0, q0, v0, first=True)
        dv = a1 * v0
        v1 = v0 + (a1 * F0) * h
        F1 = self._accel(ids, full, t0 + n1 * hr, integrate(q0, dv), v1)
        c1 = correct(v1, dv)
        dv = a2 * c1
        v2 = v0 + (a2 * F1) * h
        F2 = self._accel(ids, full, t0 + n2 * hr, integrate(q0, dv), v2)
        c2 = correct(v2, dv)
        dv = a3 * c2
        v3 = v0 + (a3 * F2) * h
        F3 = self._accel(ids, full, t0 + n3 * hr, integrate(q0, dv), v3)
        c3 = correct(v3, dv)
        if self._warm:
            self.engine.warm(ids, full, F3)
        return integrate(q0, v0 * b0 + c1 * b1 + c2 * b2 + c3 * b3), v0 + (F0 * b0 + F1 * b1 + F2 * b2 + F3 * b3) * h

    @property
    def multi_step(self) -> bool:
        """Whether :meth:`advance` takes many steps in one call: a law with a compiled batch face, or a
        single run without a law (MuJoCo's own RK4)."""
        return self._compiled is not None or self._one is not None

    def advance(self, ids: np.ndarray, step0: int, nsteps: int, dt: float, switched: bool) -> None:
        """Advance the runs ids by nsteps steps dt from step step0 in one compiled call (the law's
        compiled batch face, :class:`_CompiledRuns`): a run stops at its first failure, collected for
        :meth:`take_failures` with the steps it completed (:meth:`take_failure_steps`)."""
        self.stepped = 0
        one = self._one
        if self._compiled is None:  # one run: nsteps of mj_step in one call without a law, else a loop
            assert one is not None
            if one.law is None:
                one._advance_free(dt, nsteps)
                one.check(step0 * dt + nsteps * dt)
            else:
                try:  # errors propagate to the single-run loop, with the steps completed
                    one.run(step0, nsteps, dt, self._scalar if switched else None)
                finally:
                    self.stepped = one.stepped
                    self.q, self.v = one.q0[None, :], one.v0[None, :]
            self.q, self.v = one.q0[None, :], one.v0[None, :]
            return
        full = len(ids) == self.n
        q0 = self.q if full else self.q[ids]
        v0 = self.v if full else self.v[ids]
        q1, v1, F, bad, evals, done = self._compiled.steps(ids, q0, v0, step0, nsteps, dt, switched)
        if full:
            self.evaluations += evals
            self.q, self.v = q1, v1
        else:
            self.evaluations[ids] += evals
            q, v = self.q.copy(), self.v.copy()
            q[ids], v[ids] = q1, v1
            self.q, self.v = q, v
        if self._one is not None:  # stepped by the compiled face, recorded by the scalar one
            self._one.q0, self._one.v0 = self.q[0], self.v[0]
        if bad.max() < 0:
            return
        for k in np.flatnonzero(bad >= 0):
            i, at = int(ids[k]), step0 + int(done[k])
            t = at * dt
            why = self._face_failure(i)
            if bad[k] == 4:
                msg = f"the state became non-finite at t = {t + dt:.6g}"
            elif why:
                msg = f"{why} (in the step from t = {t:.6g})"
            else:
                msg = f"controller returned a non-finite force {F[k].tolist()} in the step from t = {t:.6g}"
            self._fail.setdefault(i, SimulationError(msg))
            self._fail_at.setdefault(i, at)

    def _face_failure(self, run: int) -> str | None:
        """Why the batch face failed for a run (the law's ``face_failure`` of its row), or None."""
        why = getattr(self._face_law, "face_failure", None)
        return None if why is None or self._compiled is None else why(self._compiled.face[3][run])

    def _observe_compiled(self, ids: np.ndarray, t: float, switched: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`observe` with the law's batch face: its forces at the recorded states in one compiled
        call (a non-finite one fails its run), then the forward of the recorded runs."""
        assert self._compiled is not None
        full = len(ids) == self.n
        q = self.q if full else self.q[ids]
        v = self.v if full else self.v[ids]
        tau = self._compiled.forces(ids, t, q, v, switched)
        if full:
            self.evaluations += 1
        else:
            self.evaluations[ids] += 1
        finite = np.isfinite(tau.sum(axis=1))
        if not finite.all():
            for k in np.flatnonzero(~finite):
                i = int(ids[k])
                msg = self._face_failure(i) or f"controller returned a non-finite force {tau[k].tolist()}"
                self._fail.setdefault(i, SimulationError(f"{msg} at t = {t:.6g}"))
            tau = np.where(finite[:, None], tau, 0.0)
        one = self._one
        if one is not None:
            one.qpos[:], one.qvel[:], one.qfrc[:] = q[0], v[0], tau[0]
            one.d.time = t
            mujoco.mj_forward(one.m, one.d)
        else:
            self.engine.set(ids, full, q, v)
            self.engine.accel(ids, full, tau, sensors=True)
        return q, v, tau

    def take_failure_steps(self) -> dict[int, int]:
        """The completed steps of the runs that failed inside :meth:`advance` (others: the current step)."""
        out, self._fail_at = self._fail_at, {}
        return out

    # -------------------------------------------------------------- state, steps, records
    def set_state(self, q: np.ndarray, v: np.ndarray) -> None:
        self.q = np.array(q, dtype=float).reshape(self.n, self.nq)
        self.v = np.array(v, dtype=float).reshape(self.n, self.nv)
        prime = getattr(self._face_law, "prime_face", None)
        if prime is not None and self._compiled is not None:  # a face with state from the initial states
            prime(self._compiled.face[3], self.q)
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
        if self._compiled is not None:
            return self._observe_compiled(ids, t, switched)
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
