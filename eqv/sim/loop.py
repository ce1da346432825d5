"""The entry points: :func:`simulate` (one run: a MuJoCo plant, or an ODE model by fixed-step RK4 or
``solve_ivp``) and :func:`simulate_batch` (B MuJoCo runs), with their argument validation and the
set-up of plant, law and recorder.
"""

from __future__ import annotations

import math
import os
import sys
from typing import Any, Callable, Sequence

import mujoco
import numpy as np

from eqv import validate as V
from eqv.errors import InputError, PartialRunError, RunInterrupted
from eqv.sim.adaptive import _adaptive
from eqv.sim.batch import BatchPlant
from eqv.sim.batch_law import Law, _one_run_law, _prepare_law
from eqv.sim.batch_loop import _batch_loop
from eqv.sim.plants import Controller, MujocoPlant, ODEModel, ODEPlant
from eqv.sim.records import (
    RESERVED_SIGNALS,
    Observation,
    Recorder,
    RunInfo,
    Sink,
    Trajectory,
    _BatchRecorder,
    _body_names,
    _check_budget,
    check_recording,
    count,
)
from eqv.sim.stops import STOP, StopRequest
from eqv.sim.switching import _step_across
from eqv.system import System

SignalFn = Callable[[float, np.ndarray, np.ndarray, np.ndarray, Any], dict[str, Any]]

StopFn = Callable[[float, np.ndarray, np.ndarray], bool]

#: Largest recording (bytes) a run may keep in memory; ``EQV_MEMORY_BUDGET`` (bytes) overrides it. Half
#: the memory available when a run starts caps it too (:mod:`eqv.sim.records`).
MEMORY_BUDGET = int(os.environ.get("EQV_MEMORY_BUDGET", 2 * 1024**3))

#: Most steps a run may take: more is hours of computing even at a microsecond a step (and a t_final /
#: dt of 1e302 would never end); refused up front naming t_final, dt and the count.
MAX_STEPS = 10**10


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
    nsteps, n_records = _steps(t_final, dt, record_every)
    n, qs, vs = _batched_states(system, n, q0, v0)
    budget = MEMORY_BUDGET if memory_budget is None else int(memory_budget)
    floor = n * (8 * (system.nq + 2 * system.nv) + 56 * system.model.nbody) + 8  # t, q, v, tau, body poses
    check_recording(
        label if n == 1 else f"{label} (batch of {n})",
        n_records,
        floor,
        budget,
        run=_run_words(nsteps, t_final, dt, record_every),
        floor=True,
    )
    _check_steps(nsteps, t_final, dt)
    if models is not None and len(models) != n:
        raise InputError(f"{len(models)} models given for {n} runs")
    law = _prepare_law(controller, n, system.nv, own_model=model_fields is None and models is None)
    plant = BatchPlant(
        system, law, n, dt=dt, hold=hold, threads=threads, model_fields=model_fields, models=models, engine=engine
    )
    plant.set_state(qs, vs)
    names = _body_names(plant.model)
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
    controller : Law, optional
        A law ``law(t, s)`` of the runs' states (:class:`~eqv.sim.Law`; the laws of :mod:`eqv.laws`
        are such laws), evaluated on the k runs of a stage at once with per-run state by ``s.ids``;
        or one plain function ``(t, q, v) -> tau`` per run (a list); or None. A law with a compiled
        variant (``compiled_batch``, e.g. :class:`eqv.laws.RigidBodyLoop` with the MRP laws) is
        stepped and recorded by it; with B = 1 (and no per-run model) the runs take the single-run
        path of :func:`simulate`: B = 1 costs what a single run costs and equals it bit for bit.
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


# ----------------------------------------------------------------------------- the loop
def _steps(t_final: float, dt: float, record_every: int) -> tuple[int, int]:
    """(steps, recorded samples) of a run, checked: positive finite ``t_final`` and ``dt``, a positive
    integer ``record_every``, at least one and at most :data:`MAX_STEPS` steps (messages name both
    ``t_final`` and ``dt`` and the step count)."""
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a positive number, got {dt!r}")
    if not (math.isfinite(t_final) and t_final > 0):
        raise InputError(f"t_final must be a positive number, got {t_final!r}")
    if not isinstance(record_every, (int, np.integer)) or isinstance(record_every, bool) or record_every < 1:
        raise InputError(f"record_every must be a positive integer, got {record_every!r}")
    ratio = t_final / dt
    if not math.isfinite(ratio):
        _check_steps(ratio, t_final, dt)
    nsteps = int(round(ratio))
    if nsteps < 1:
        raise InputError(f"t_final = {t_final!r} is shorter than one step dt = {dt!r}")
    return nsteps, nsteps // record_every + 1 + (1 if nsteps % record_every else 0)


def _check_steps(nsteps: float, t_final: float, dt: float) -> None:
    """Refuse a run of more than :data:`MAX_STEPS` steps (after its recording's size: that message says more)."""
    if not nsteps <= MAX_STEPS:
        raise InputError(
            f"t_final = {t_final:g} s at dt = {dt:g} s is {nsteps:.3g} steps, more than the {MAX_STEPS:.0e} a run may "
            f"take (hours even at a microsecond a step); raise dt or lower t_final"
        )


def _run_words(nsteps: int, t_final: float, dt: float, record_every: int) -> str:
    return f"{count(nsteps)} steps of dt = {dt:g} s to t_final = {t_final:g} s, recorded every {record_every}"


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
    controller: Law | Controller | None = None,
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
    controller : Law, optional
        MuJoCo plants: a law ``law(t, s)`` (:class:`~eqv.sim.Law`: ``t`` (1,), ``s.q`` (1, nq), ``s.v``
        (1, nv), the fields it ``needs``) returning the generalised force (1, nv) added through
        ``qfrc_applied`` (the library's laws in :mod:`eqv.laws` are such laws); a plain function
        ``(t, q, v) -> tau`` (nv,) is also accepted; None for an uncontrolled run. A law with a
        ``switch`` (and ``select``) has its jumps located: a fixed RK4 step across a jump of the
        right-hand side loses two orders of accuracy, so a step whose start and end lie on different
        sides is split at the crossing (bracketed by bisection to ``DISCONTINUITY_TOL`` s with the old
        branch), the law switches branch there, and the rest of the step is taken on the new branch.
        ODE models carry their own law (an ODE model that is a :class:`SwitchedLaw` has its switches
        located the same way).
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
        Checked between steps, at least every 256 steps and at every record (default: the
        process-wide :data:`STOP`); when set, the run ends with :class:`~eqv.errors.RunInterrupted` carrying the partial trajectory.
    memory_budget : int, optional
        Bytes the recording may take (default :data:`MEMORY_BUDGET`; never more than half the memory
        available, :mod:`eqv.sim.records`): before anything is allocated (from the samples to record
        and a floor of their size) and again after the first recorded row (from its real size) the
        whole recording is estimated, and a run that would exceed the budget is refused with
        :class:`~eqv.errors.InputError` naming the estimate and what to lower, before any step is
        taken. A run of more than :data:`MAX_STEPS` steps is refused the same way.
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
    nsteps, n_records = _steps(t_final, dt, record_every)
    if method != "rk4":
        V.positive(rtol, "rtol")
        V.positive(atol, "atol")
    if method != "rk4" and is_mujoco:
        raise InputError("MuJoCo plants step with MuJoCo's RK4; adaptive methods are for ODE models")
    if is_mujoco:
        kq, kv = plant.initial_state()  # type: ignore[union-attr]
        q0, v0 = plant.check_state(kq if q0 is None else q0, kv if v0 is None else v0)  # type: ignore[union-attr]
        one = _one_run_law(controller)
        p: Any = MujocoPlant(plant, one, dt=dt, hold=hold)  # type: ignore[arg-type]
        p.set(q0, v0)
        switched: Any = one if (hasattr(one, "switch_function") and hasattr(one, "select")) else None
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
    names = _body_names(p.model)
    info = RunInfo(label, p.model, names, dt, dt * record_every, n_records)
    budget = MEMORY_BUDGET if memory_budget is None else int(memory_budget)
    n_kept = n_records if method == "rk4" or t_eval is None else len(t_eval)
    floor = 8 * (1 + p.q().size + 2 * p.v().size) + 56 * len(names)  # t, q, v, tau, body poses
    if n_kept == n_records:
        check_recording(label, n_kept, floor, budget, run=_run_words(nsteps, t_final, dt, record_every), floor=True)
    else:
        run = f"{count(n_kept)} times in t_eval"
        check_recording(label, n_kept, floor, budget, run=run, floor=True, lower="record fewer times (t_eval)")
    _check_steps(nsteps if method == "rk4" else 0, t_final, dt)
    recorder = Recorder(info, sinks)
    request = STOP if stop_request is None else stop_request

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
                n_kept,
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
        many = getattr(p, "advance_steps", None) if switched is None else None  # the steps to the next record
        shown = 0
        while step < nsteps and not stopped:
            t = step * dt
            if many is not None:
                step += many(step, dt, min(record_every - step % record_every, nsteps - step))
            else:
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
            if bar is not None and step - shown >= 1000:
                bar.update(step - shown)
                shown = step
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
