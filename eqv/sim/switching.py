"""Switch location for laws with jumps or kinks: the :class:`SwitchedLaw` protocol and the split of
one step at the law's switch (:func:`_step_across`; the batched version is
:meth:`eqv.sim.batch.BatchPlant._split`).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

#: Width (s) to which a crossing of the law's discontinuity is bracketed inside a step.
DISCONTINUITY_TOL = 1e-13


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


def _is_switched(law: Any, batch: bool) -> bool:
    if batch:
        return hasattr(law, "switch_batch") and hasattr(law, "select_batch")
    return hasattr(law, "switch_function") and hasattr(law, "select")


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
