"""MuJoCo evaluations of the hand-written RK4 (:class:`eqv.sim.batch.BatchPlant`): one simulation on one
``MjData`` (:class:`_DataEngine`) or B simulations in a ``mujoco.batch.Batch`` (:class:`_BatchEngine`),
the MjData fields a law or a signal function reads (:class:`StageData`, dense M), and where a model's
joints sit in qpos/qvel (:class:`_Layout`).
"""

from __future__ import annotations

from typing import Any, Sequence

import mujoco
import numpy as np

from eqv.errors import InputError

# ----------------------------------------------------------------------------- batched MuJoCo runs
#: MjData fields a law may ask for at each stage (``needs``) that the position stage computes;
#: any other field is computed by the position and velocity stages (e.g. ``qfrc_bias``, ``qfrc_spring``).
POSITION_FIELDS = frozenset({"M", "xpos", "xquat", "xmat", "site_xpos", "ten_length", "subtree_com"})

#: Derived fields a batched recording binds by default (more are bound on first use by ``signals``).
RECORD_FIELDS = ("xpos", "xquat", "energy", "qacc")


class StageData:
    """MjData fields at the states of one law evaluation, leading axis = run (``M`` dense (k, nv, nv))."""

    def __init__(self, fields: dict[str, np.ndarray]) -> None:
        self.__dict__.update(fields)

    def __getattr__(self, name: str) -> np.ndarray:
        raise AttributeError(f"{name!r} was not computed for the law: add it to the law's `needs`")


class _Layout:
    """Where a model's joints sit in qpos/qvel, for MuJoCo's ``mj_integratePos`` and the RKMK correction."""

    def __init__(self, model: mujoco.MjModel) -> None:
        lin_q: list[int] = []
        lin_v: list[int] = []
        self.quats: list[tuple[int, int]] = []  # (qpos address of a quaternion, dof address of its rates)
        J = mujoco.mjtJoint
        for j in range(model.njnt):
            qa, va, jt = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), model.jnt_type[j]
            if jt == J.mjJNT_FREE:
                lin_q += [qa, qa + 1, qa + 2]
                lin_v += [va, va + 1, va + 2]
                self.quats.append((qa + 3, va + 3))
            elif jt == J.mjJNT_BALL:
                self.quats.append((qa, va))
            else:
                lin_q.append(qa)
                lin_v.append(va)
        self.nq, self.nv = model.nq, model.nv
        self.lin_q, self.lin_v = np.array(lin_q, int), np.array(lin_v, int)
        self.lin = np.array([lin_q, lin_v], dtype=np.int64).reshape(2, -1)
        self.quat = np.array(self.quats, dtype=np.int64).reshape(-1, 2).T.copy()
        self.plain = not self.quats and lin_q == list(range(self.nq)) and lin_v == list(range(self.nv))
        self.lin_slice = (
            (slice(lin_q[0], lin_q[-1] + 1), slice(lin_v[0], lin_v[-1] + 1))
            if lin_q and lin_q == list(range(lin_q[0], lin_q[-1] + 1)) and lin_v == list(range(lin_v[0], lin_v[-1] + 1))
            else None
        )


def _dense_index(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of MuJoCo's sparse lower-triangular M (``MjData.M``) in the dense (nv, nv) matrix."""
    rows = np.repeat(np.arange(model.nv), model.M_rownnz)
    return rows, np.asarray(model.M_colind, int)


def _dense_M(sparse: np.ndarray, index: tuple[np.ndarray, np.ndarray], nv: int) -> np.ndarray:
    rows, cols = index
    M = np.zeros((sparse.shape[0], nv, nv))
    M[:, rows, cols] = sparse
    M[:, cols, rows] = sparse
    return M


class _DataEngine:
    """MuJoCo evaluations of one simulation on one MjData (B = 1: no batch overhead).

    A stage of a law that reads MjData runs ``mj_fwdPosition`` (and ``mj_fwdVelocity``), the law, then
    ``mj_forwardSkip`` from there: the same work as one ``mj_forward`` with a control callback.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = d = mujoco.MjData(model)
        self.qpos, self.qvel = d.qpos[None, :], d.qvel[None, :]
        self.qfrc, self.qacc = d.qfrc_applied[None, :], d.qacc[None, :]
        self._index = _dense_index(model)
        self._staged = int(mujoco.mjtStage.mjSTAGE_NONE)
        self._bad = mujoco.mjtWarning.mjWARN_BADQACC
        self.warmstart = d.qacc_warmstart[None, :]

    def models_of_runs(self) -> tuple[list[mujoco.MjModel], np.ndarray]:
        """The run's model, and its index into the list."""
        return [self.model], np.zeros(1, dtype=np.int64)

    def set(self, ids: np.ndarray, full: bool, q: np.ndarray, v: np.ndarray) -> None:
        self.qpos[:] = q
        self.qvel[:] = v

    def stage(self, ids: np.ndarray, full: bool, needs: Sequence[str]) -> StageData:
        m, d = self.model, self.data
        mujoco.mj_fwdPosition(m, d)
        self._staged = int(mujoco.mjtStage.mjSTAGE_POS)
        if not POSITION_FIELDS.issuperset(needs):
            mujoco.mj_fwdVelocity(m, d)
            self._staged = int(mujoco.mjtStage.mjSTAGE_VEL)
        out = {}
        for name in needs:
            out[name] = _dense_M(d.M[None, :], self._index, m.nv) if name == "M" else getattr(d, name)[None, ...].copy()
        return StageData(out)

    def accel(self, ids: np.ndarray, full: bool, tau: np.ndarray, sensors: bool = False) -> np.ndarray:
        self.qfrc[:] = tau
        if sensors:
            mujoco.mj_forward(self.model, self.data)
        else:
            mujoco.mj_forwardSkip(self.model, self.data, self._staged, 1)
        self._staged = int(mujoco.mjtStage.mjSTAGE_NONE)
        return self.qacc.copy()

    def warm(self, ids: np.ndarray, full: bool, acc: np.ndarray) -> None:
        self.data.qacc_warmstart[:] = acc[0]

    def failed(self, ids: np.ndarray) -> list[tuple[int, str]]:
        if self.data.warning[self._bad].number > 0:
            return [(int(ids[0]), f"MuJoCo reported a non-finite or huge acceleration at t = {self.data.time:.6g}")]
        return []

    def fields(self, ids: np.ndarray) -> Any:
        return self.data

    def batch_fields(self, ids: np.ndarray) -> "_OneFields":
        return _OneFields(self.data, ids, self._index)

    def poses(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.data.xpos[None], self.data.xquat[None]

    def model_of(self, i: int) -> mujoco.MjModel:
        return self.model

    def close(self) -> None:
        pass


class _OneFields:
    """The MjData fields of one run as the batched signals see them: a leading run axis of 1, ``ids``
    and the dense ``mass_matrix``."""

    def __init__(self, data: mujoco.MjData, ids: np.ndarray, index: tuple[np.ndarray, np.ndarray]) -> None:
        self._data, self.ids, self._index = data, ids, index

    @property
    def mass_matrix(self) -> np.ndarray:
        """Dense M, (1, nv, nv)."""
        return _dense_M(self._data.M[None], self._index, self._data.qvel.shape[0])

    def __getattr__(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self._data, name))[None]


class _BatchFields:
    """Bound MjData fields of the recorded runs, (k, ...) each; a field not yet bound is bound on first
    use and the recorded runs are forwarded again to fill it. ``ids`` are the runs' indices in the batch
    (for per-run state such as warm starts) and ``mass_matrix`` their dense M, (k, nv, nv)."""

    def __init__(self, engine: "_BatchEngine", ids: np.ndarray, full: bool) -> None:
        self._engine, self._ids, self._full = engine, ids, full
        self.ids = ids

    @property
    def mass_matrix(self) -> np.ndarray:
        return _dense_M(self.__getattr__("M"), self._engine._index, self._engine.model.nv)

    def __getattr__(self, name: str) -> np.ndarray:
        eng = self._engine
        if name not in eng.bound:
            eng.bound[name] = eng.batch.bind(name)
            eng.batch.forward(None if self._full else self._ids)
        arr = eng.bound[name]
        return arr if self._full else arr[self._ids]


class _BatchEngine:
    """MuJoCo evaluations of B simulations in a ``mujoco.batch.Batch`` (its thread pool, per-run models).

    Parameters
    ----------
    model : MjModel
        The runs' model (a private copy with the run's step and flags).
    n : int
        Number of simulations.
    nthread : int
        Batch threads (0: all cores).
    needs : sequence of str
        MjData fields the law reads at each stage (bound before the first call).
    model_fields : dict of str -> ndarray (n, ...), optional
        Per-run values of MjModel fields (``Batch.expand``), then ``mj_setConst`` per run.
    models : sequence of MjModel, optional
        One model per run of the same sizes (``Batch.set_models``), for dispersions of fields that
        cannot be expanded.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        n: int,
        nthread: int,
        needs: Sequence[str],
        model_fields: dict[str, np.ndarray] | None,
        models: Sequence[mujoco.MjModel] | None,
    ) -> None:
        from mujoco import batch as mjbatch

        self.model = model
        self.batch = b = mjbatch.Batch(model, n, nthread=nthread)
        self.errors = mjbatch.SimulationError
        self.run_models = None if models is None else list(models)
        self._dispersed = bool(model_fields)
        if models is not None:
            b.set_models(list(models))
        if model_fields:
            for name, values in model_fields.items():
                try:
                    target = b.expand(name)
                except ValueError as exc:
                    raise InputError(f"model field {name!r} cannot be given per run: {exc}") from None
                vals = np.asarray(values, dtype=target.dtype)
                if vals.shape != target.shape:
                    raise InputError(
                        f"model field {name!r} needs per-run values of shape {target.shape}, got {vals.shape}"
                    )
                target[...] = vals
            b.set_const()
        self.qpos, self.qvel, self.qfrc = b.bind("qpos"), b.bind("qvel"), b.bind("qfrc_applied")
        self.qacc = b.bind("qacc")
        self.warmstart = b.bind("qacc_warmstart")
        self.bound: dict[str, np.ndarray] = {name: b.bind(name) for name in RECORD_FIELDS}
        self.needs = tuple(needs)
        for name in self.needs:
            self.bound[name] = b.bind(name)
        self._stage = (
            int(mujoco.mjtStage.mjSTAGE_POS)
            if POSITION_FIELDS.issuperset(self.needs)
            else int(mujoco.mjtStage.mjSTAGE_VEL)
        )
        self._index = _dense_index(model)
        self._bad = int(mujoco.mjtWarning.mjWARN_BADQACC)
        self._failed: dict[int, str] = {}
        self._acc = int(mujoco.mjtStage.mjSTAGE_ACC)

    def set(self, ids: np.ndarray, full: bool, q: np.ndarray, v: np.ndarray) -> None:
        if full:
            self.qpos[:] = q
            self.qvel[:] = v
        else:
            self.qpos[ids] = q
            self.qvel[ids] = v

    def _forward(self, ids: np.ndarray, full: bool, stage: int) -> None:
        """The public ``Batch.forward(ids, stage=...)`` on the runs ids (None: all); the simulations MuJoCo
        failed in (``SimulationError.ids``) are remembered, the others finished."""
        sel = None if full else ids.astype(np.int32)
        try:
            self.batch.forward(sel, stage=stage)
        except self.errors as exc:
            for i in exc.ids:
                self._failed.setdefault(int(i), self.batch.error(int(i)) or str(exc))

    def stage(self, ids: np.ndarray, full: bool, needs: Sequence[str]) -> StageData:
        self._forward(ids, full, self._stage)
        out = {}
        for name in needs:
            raw = self.bound[name] if full else self.bound[name][ids]
            out[name] = _dense_M(raw, self._index, self.model.nv) if name == "M" else raw
        return StageData(out)

    def accel(self, ids: np.ndarray, full: bool, tau: np.ndarray, sensors: bool = False) -> np.ndarray:
        if full:
            self.qfrc[:] = tau
        else:
            self.qfrc[ids] = tau
        self._forward(ids, full, self._acc)
        return self.qacc.copy() if full else self.qacc[ids]

    def warm(self, ids: np.ndarray, full: bool, acc: np.ndarray) -> None:
        if full:
            self.warmstart[:] = acc
        else:
            self.warmstart[ids] = acc

    def failed(self, ids: np.ndarray) -> list[tuple[int, str]]:
        w = self.batch.warning
        bad = w[ids, self._bad, 1] > 0
        out = [(int(i), "MuJoCo reported a non-finite or huge acceleration") for i in ids[bad]]
        if self._failed:
            out += [(i, f"MuJoCo raised: {msg}") for i, msg in self._failed.items()]
            self._failed = {}
        return out

    def fields(self, ids: np.ndarray) -> Any:
        return _BatchFields(self, ids, len(ids) == self.batch.nsim)

    def batch_fields(self, ids: np.ndarray) -> Any:
        return self.fields(ids)

    def poses(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xpos, xquat = self.bound["xpos"], self.bound["xquat"]
        if len(ids) == self.batch.nsim:
            return xpos, xquat
        return xpos[ids], xquat[ids]

    def model_of(self, i: int) -> mujoco.MjModel:
        return self.batch.get_model(i)

    def models_of_runs(self) -> tuple[list[mujoco.MjModel], np.ndarray]:
        """The models the runs are simulated on and each run's index into them: the shared model, the
        caller's per-run models, or each run's model with its per-run fields (materialised)."""
        n = self.batch.nsim
        if self.run_models is not None:
            return self.run_models, np.arange(n)
        if self._dispersed:
            return [self.batch.get_model(i) for i in range(n)], np.arange(n)
        return [self.model], np.zeros(n, dtype=np.int64)

    def close(self) -> None:
        pass
