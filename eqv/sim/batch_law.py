"""The law interface of the MuJoCo loop: the :class:`BatchLaw` protocol (arrays with a leading run
axis), per-run scalar laws as a batch law (:class:`_ScalarLaws`), and the choice between them
(:func:`_prepare_law`).
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence

import numpy as np

from eqv.errors import InputError
from eqv.sim.engines import StageData
from eqv.sim.switching import _is_switched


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


def _is_batch_law(law: Any) -> bool:
    return hasattr(law, "batch") and hasattr(law, "start")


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


def _prepare_law(controller: Any, n: int, nv: int, own_model: bool) -> Any:
    """The batch law the plant evaluates: the controller's own batch methods, or its scalar call. One run
    on the system's own model (``own_model``: no per-run model) calls a law with both faces through its
    scalar face, the single-run path; a scalar face reads the system's model, not a dispersed one."""
    if controller is None:
        return None
    if isinstance(controller, (list, tuple)):
        law: Any = _ScalarLaws(controller, nv)
    elif _is_batch_law(controller) and not (own_model and n == 1 and callable(controller)):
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
