"""The law interface of the MuJoCo loop: a law ``law(t, s)`` of the runs' :class:`State` on leading
batch axes (:class:`Law`: the one shape of every law, the library's and a user's), and its adapters to
the plant's private batch protocol (:class:`_BatchLaw`): :class:`_StateLaws` (k runs),
:class:`_OneStateLaw` (the single-run path), and plain functions ``(t, q, v)`` of one run each
(:class:`_ScalarLaws`), chosen by :func:`_prepare_law`.
"""

from __future__ import annotations

import inspect
from typing import Any, NamedTuple, Protocol, Sequence

import numpy as np

from eqv.errors import InputError
from eqv.sim.engines import StageData
from eqv.sim.switching import _is_switched


class _BatchLaw(Protocol):
    """What the plant evaluates (the adapters below; not a shape a law is written in): arrays with a
    leading run axis.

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


class State(NamedTuple):
    """The states of k runs at one law evaluation (an RK4 stage, or a recorded state), leading axis = run.

    Attributes
    ----------
    q, v : ndarray (k, nq), (k, nv)
        Generalised positions (MuJoCo's qpos: quaternions scalar first) and velocities.
    ids : ndarray (k,)
        The runs' indices in the batch (0 for a single run): for per-run gains or per-run law state.
    data : StageData or None
        MuJoCo's quantities at these states that the law names in its ``needs`` (e.g. ``("M",
        "qfrc_bias")``), computed by the same forward that evaluates the stage; read them as
        attributes of the state (``s.M`` (k, nv, nv) dense, ``s.qfrc_bias`` (k, nv)).
    """

    q: np.ndarray
    v: np.ndarray
    ids: np.ndarray
    data: StageData | None = None

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("__") or self.data is None:
            raise AttributeError(f"{name!r} is not part of the state: name it in the law's `needs`")
        return getattr(self.data, name)


class Law(Protocol):
    """A law of the MuJoCo loop as a user writes it: ``law(t, s) -> tau``.

    ``t`` (k,) and ``s`` (:class:`State`) hold k runs on a leading axis; the law returns their
    generalised forces (k, nv), added through ``qfrc_applied`` at every RK4 stage. One function serves a
    single run (k = 1) and a batch (k = B), with no compiled code. Optional attributes:

    - ``needs``: MjData fields the law reads from ``s`` (``"M"``, ``"qfrc_bias"`` ...);
    - ``switch(s) -> (k,) or (k, m)``: a function that changes sign where the law jumps or kinks; the loop
      splits a run's step at the earliest crossing (as for :class:`~eqv.sim.SwitchedLaw`);
    - ``select(s)``: fixes the law's branches from the states at the start of each (sub)step, so that
      every stage of the step uses one branch.
    """

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray: ...


def _is_state_law(law: Any) -> bool:
    """Whether ``law`` is called ``law(t, s)`` (two positional parameters without defaults)."""
    if not callable(law):
        return False
    try:
        params = list(inspect.signature(law).parameters.values())
    except (TypeError, ValueError):
        return False
    positional = [
        p
        for p in params
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is inspect.Parameter.empty
    ]
    return len(positional) == 2 and not any(p.kind is p.VAR_POSITIONAL for p in params)


class _StateLaws:
    """A :class:`Law` ``law(t, s)`` as a batch law: the loop's (t, q, v, ids, data) become a :class:`State`."""

    def __init__(self, law: Any, nv: int) -> None:
        self.law, self.nv = law, nv
        self.needs: tuple[str, ...] = tuple(getattr(law, "needs", ()) or ())
        self._switch = getattr(law, "switch", None)
        self._select = getattr(law, "select", None)
        if self._switch is not None:  # the batched SwitchedLaw methods of the plant
            self.switch_batch = self._switch_batch
            self.select_batch = self._select_batch

    def start(self, n: int) -> None:
        start = getattr(self.law, "start", None)
        if start is not None:
            start(n)

    def batch(self, t: np.ndarray, q: np.ndarray, v: np.ndarray, ids: np.ndarray, data: Any) -> np.ndarray:
        tau = self.law(t, State(q, v, ids, data))
        if not isinstance(tau, np.ndarray):
            tau = np.asarray(tau, dtype=float)
        if tau.shape != (len(ids), self.nv):  # never broadcast: a (nv,) force for k runs is a bug
            raise InputError(
                f"the law must return forces of shape ({len(ids)}, {self.nv}) for {len(ids)} runs, got {tau.shape}"
            )
        return tau

    def _switch_batch(self, q: np.ndarray, v: np.ndarray, ids: np.ndarray) -> np.ndarray:
        out = np.asarray(self._switch(State(q, v, ids)), dtype=float)  # type: ignore[misc, type-var]
        return out.reshape(len(ids), -1)

    def _select_batch(self, q: np.ndarray, v: np.ndarray, ids: np.ndarray) -> None:
        if self._select is not None:
            self._select(State(q, v, ids))


_new_state = tuple.__new__


class _OneStateLaw:
    """A :class:`Law` of one run as a scalar law ``(t, q, v) -> tau`` (with the :class:`SwitchedLaw`
    methods when it has ``switch``), for the single-run path: the law sees k = 1 rows."""

    _IDS = np.zeros(1, dtype=np.int64)

    def __init__(self, law: Any) -> None:
        self.law = law
        self._t = np.zeros(1)
        self._select_fn = getattr(law, "select", None)
        if getattr(law, "switch", None) is not None:
            self.switch_function = self._switch_function
            self.select = self._select

    def _state(self, q: np.ndarray, v: np.ndarray) -> State:
        return _new_state(State, (q[None], v[None], self._IDS, None))  # State(...) without its Python __new__

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        self._t[0] = t
        tau = self.law(self._t, self._state(q, v))
        if not isinstance(tau, np.ndarray):
            tau = np.asarray(tau, dtype=float)
        if tau.ndim != 2 or tau.shape[0] != 1:  # never broadcast: a (nv,) force for k runs is a bug
            raise InputError(f"the law must return forces of shape (1, {v.shape[0]}) for 1 run, got {tau.shape}")
        return tau[0]  # (nv,), checked by the single-run path

    def _switch_function(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.asarray(self.law.switch(self._state(q, v)), dtype=float).reshape(-1)

    def _select(self, q: np.ndarray, v: np.ndarray) -> None:
        if self._select_fn is not None:
            self._select_fn(self._state(q, v))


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


def _one_run_law(controller: Any) -> Any:
    """A law of one run as the legacy plant calls it, ``(t, q, v) -> tau`` (with the :class:`SwitchedLaw`
    methods when it switches): a law(t, s) through :class:`_OneStateLaw` (started for one run)."""
    if not _is_state_law(controller):
        return controller
    start = getattr(controller, "start", None)
    if start is not None:
        start(1)
    return _OneStateLaw(controller)


def _prepare_law(controller: Any, n: int, nv: int, own_model: bool) -> Any:
    """The batch law the plant evaluates: the controller's own batch methods, or its scalar call. One run
    on the system's own model (``own_model``: no per-run model) calls a law with both faces through its
    scalar face, the single-run path; a scalar face reads the system's model, not a dispersed one."""
    if controller is None:
        return None
    if isinstance(controller, (list, tuple)):
        law: Any = _ScalarLaws(controller, nv)
    elif _is_state_law(controller):
        if own_model and n == 1 and not getattr(controller, "needs", ()):
            law = _ScalarLaws([_one_run_law(controller)], nv)  # the single-run path (one MjData)
        else:
            law = _StateLaws(controller, nv)
    elif n == 1 and callable(controller):
        law = _ScalarLaws([controller], nv)
    else:
        raise InputError(
            "a batch of runs needs a law law(t, s) of the runs' states (eqv.sim.Law, e.g. eqv.laws.RigidBodyLoop) "
            "or a list of one plain function (t, q, v) -> tau per run"
        )
    law.start(n)
    return law
