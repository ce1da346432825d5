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
  thread-safe; kept to compare against. :mod:`eqv.sim.plants` is the only place that touches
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

The package, one module per concept (each imports only the ones above it):

- :mod:`eqv.sim.stops`: :class:`StopRequest` and the process-wide :data:`STOP`.
- :mod:`eqv.sim.records`: :class:`Trajectory`, :class:`RunInfo`, :class:`Chunk`, :class:`Sink`, the
  single-run :class:`Recorder` and the batch recorder, the memory-budget checks, ``RESERVED_SIGNALS``.
- :mod:`eqv.sim.switching`: :class:`SwitchedLaw`, ``DISCONTINUITY_TOL`` and the split of a step at a switch.
- :mod:`eqv.sim.plants`: :class:`ODEModel`, :class:`ODEPlant`, :func:`rk4_step`, and the legacy
  :class:`MujocoPlant` (``engine="callback"``).
- :mod:`eqv.sim.engines`: MuJoCo evaluations on one ``MjData`` or a ``mujoco.batch.Batch``,
  :class:`StageData`, dense M, the joint layout.
- :mod:`eqv.sim.kernel`: the compiled RK4 stage of the MuJoCo plant (one run or the rows of a batch; ctypes, numba)
  and the steps of many runs with a law's compiled variant.
- :mod:`eqv.sim.batch_law`: the law interface: :class:`Law` ``law(t, s)`` of the runs' :class:`State`
  (every law's shape), and its adapters to the plant (plain functions ``(t, q, v)`` of one run too).
- :mod:`eqv.sim.batch`: :class:`BatchPlant` (the hand-written RK4, B runs) and its single-run path.
- :mod:`eqv.sim.batch_loop`: the stepping loop of MuJoCo runs (records, stops, per-run failures).
- :mod:`eqv.sim.adaptive`: ``solve_ivp`` integration of ODE models.
- :mod:`eqv.sim.loop`: :func:`simulate` and :func:`simulate_batch`, their argument validation and
  ``MEMORY_BUDGET``.

The public names are imported here (``from eqv.sim import simulate, Trajectory, STOP, ...``); the
private helpers live in their modules only. A module attribute that is read at call time must be
changed where it is read: ``eqv.sim.loop.MEMORY_BUDGET``, ``eqv.sim.batch._STAGES`` (the
compiled stage kernel, built on first use).
"""

from eqv.errors import InputError, PartialRunError, RunInterrupted, SimulationError
from eqv.sim.batch import BatchPlant
from eqv.sim.batch_law import Law, State
from eqv.sim.engines import POSITION_FIELDS, RECORD_FIELDS, StageData
from eqv.sim.loop import MEMORY_BUDGET, SignalFn, StopFn, simulate, simulate_batch
from eqv.sim.plants import Controller, MujocoPlant, ODEModel, ODEPlant, Plant, rk4_step
from eqv.sim.records import RESERVED_SIGNALS, Chunk, Observation, Recorder, RunInfo, Sink, Trajectory
from eqv.sim.stops import STOP, StopRequest
from eqv.sim.switching import DISCONTINUITY_TOL, SwitchedLaw

__all__ = [
    "BatchPlant",
    "Chunk",
    "Controller",
    "DISCONTINUITY_TOL",
    "InputError",
    "Law",
    "MEMORY_BUDGET",
    "MujocoPlant",
    "ODEModel",
    "ODEPlant",
    "Observation",
    "POSITION_FIELDS",
    "PartialRunError",
    "Plant",
    "RECORD_FIELDS",
    "RESERVED_SIGNALS",
    "Recorder",
    "RunInfo",
    "RunInterrupted",
    "STOP",
    "SignalFn",
    "SimulationError",
    "Sink",
    "StageData",
    "State",
    "StopFn",
    "StopRequest",
    "SwitchedLaw",
    "Trajectory",
    "rk4_step",
    "simulate",
    "simulate_batch",
]
