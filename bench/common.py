"""What the benchmarks share: the bare MuJoCo step every ratio is measured against."""

from __future__ import annotations

import copy
import time
from typing import Callable

import mujoco
import numpy as np


def bare_step(
    model: mujoco.MjModel,
    q: np.ndarray,
    v: np.ndarray,
    *,
    dt: float | None = None,
    steps: int = 2000,
    repeats: int = 5,
    clock: Callable[[], float] = time.process_time,
) -> float:
    """Seconds per bare single-thread RK4 ``mj_step`` of a copy of ``model`` from (q, v), at step ``dt``
    (default the model's): the minimum over ``repeats`` runs of ``steps`` steps, timed by ``clock``
    (CPU time of this process by default: what the step costs, whatever else a shared machine runs)."""
    model = copy.deepcopy(model)
    if dt is not None:
        model.opt.timestep = dt
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    d = mujoco.MjData(model)
    best = np.inf
    for _ in range(repeats):
        d.qpos[:], d.qvel[:] = q, v
        t0 = clock()
        mujoco.mj_step(model, d, steps)
        best = min(best, (clock() - t0) / steps)
    return float(best)
