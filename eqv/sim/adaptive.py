"""ODE models integrated adaptively: a ``scipy.integrate`` solver (``solve_ivp``'s methods) on the state
(q, y), recorded at ``t_eval`` (``simulate(..., method="DOP853")`` etc.).

The solver is stepped here as ``solve_ivp`` steps it (each accepted step's dense output evaluated at the
``t_eval`` points it covers, so the rows are ``solve_ivp``'s), which also counts the accepted steps:
the trajectory's ``steps`` (its mean step is ``t_final / steps``) and ``evaluations`` (right-hand sides).
A model with a compiled RK23 (``solve_rk23``, the constrained models of :mod:`eqv.constraints`) takes
``method="RK23"`` there: scipy's steps and rows without its Python per evaluation (:mod:`eqv.rk23`).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from eqv.errors import InputError, PartialRunError, RunInterrupted, SimulationError
from eqv.sim.plants import ODEPlant
from eqv.sim.records import Observation, Recorder, Trajectory
from eqv.sim.stops import StopRequest


def solver_class(method: str) -> type:
    """The ``scipy.integrate`` solver class of a ``solve_ivp`` method name (``"RK23"``, ``"DOP853"``, ...)."""
    import scipy.integrate as si

    cls = getattr(si, str(method), None)
    if not (isinstance(cls, type) and issubclass(cls, si.OdeSolver) and cls is not si.OdeSolver):
        raise InputError(f"method must be a solve_ivp method (RK23, RK45, DOP853, Radau, BDF, LSODA), got {method!r}")
    return cls


def _solve(
    f: Callable[[float, np.ndarray], np.ndarray],
    z0: np.ndarray,
    t_final: float,
    t_eval: np.ndarray,
    *,
    method: str,
    rtol: float,
    atol: float,
    max_step: float,
) -> tuple[list[tuple[float, np.ndarray]], int, int]:
    """``solve_ivp(f, (0, t_final), z0, method, t_eval=...)`` stepped by hand: the rows at ``t_eval``, the
    number of accepted steps and of right-hand-side evaluations."""
    solver = solver_class(method)(f, 0.0, z0, t_final, rtol=rtol, atol=atol, max_step=max_step)
    rows: list[tuple[float, np.ndarray]] = []
    k, steps = 0, 0
    while solver.status == "running":
        message = solver.step()
        if solver.status == "failed":
            raise SimulationError(f"{method} failed at t = {solver.t:.6g}: {message}")
        steps += 1
        j = int(np.searchsorted(t_eval, solver.t, side="right"))
        if j > k:  # the t_eval points this step covers, from its dense output (as solve_ivp)
            dense = solver.dense_output()
            rows += [(float(te), dense(te)) for te in t_eval[k:j]]
            k = j
    return rows, steps, int(solver.nfev)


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
    """An adaptive integration of an ODE model over [0, t_final] (quaternions as 4-vectors, normalised
    inside each evaluation), recorded at ``t_eval`` (:func:`_solve`). The (3.33) extrapolation needs
    accepted steps, which the right-hand side does not see: near-equal pairs get Omega_ij = 0 there."""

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
    solver_class(method)  # a bad method name is the caller's error, not a failed run
    try:
        solve_rk23 = getattr(ode, "solve_rk23", None) if method == "RK23" and not quats else None
        options = {"rtol": rtol, "atol": atol, "max_step": max_step}
        fast = None if solve_rk23 is None else solve_rk23(z0, t_final, t_eval, **options, request=request, label=label)
        rows, steps, nfev = fast if fast is not None else _solve(f, z0, t_final, t_eval, method=method, **options)
        stopped = False
        for t, z in rows:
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
    return recorder.trajectory(steps, complete=True, stopped_early=stopped, evaluations=nfev)
