"""ODE models integrated adaptively: ``scipy.integrate.solve_ivp`` on the state (q, y), recorded at
``t_eval`` (``simulate(..., method="DOP853")`` etc.).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from eqv.errors import PartialRunError, RunInterrupted, SimulationError
from eqv.sim.plants import ODEPlant
from eqv.sim.records import Observation, Recorder, Trajectory
from eqv.sim.stops import StopRequest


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
