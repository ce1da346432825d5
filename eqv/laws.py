"""The laws of :mod:`controllers` as generalised forces on MuJoCo plants: adapters from a model's
state (q, v) to the laws' arguments (MRPs of the free joint's quaternion, absolute link angles,
eigenfactors of M), and back to a generalised force for :func:`eqv.sim.simulate`.

The laws themselves stay pure numpy functions in :mod:`controllers`; an adapter here only reads the
:class:`~eqv.system.System` (M, springs, coordinate maps) and declares the switches a law has.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import numpy as np

from controllers.mrp import MRPRegulator, SaturatedMRP, gain_matrix, tracking_torque
from controllers.velocity import (
    eqv_feedback,
    eqv_feedback_scalar,
    momentum_feedback,
    rate_feedback,
    velocity_feedback,
)
from eqv.eigenfactors import (
    EIGH_ABOVE_N,
    JACOBI_TOL,
    MAX_ROTATION,
    MAX_SWEEPS,
    Eigenfactors,
    _warm_kernel,  # the compiled sweep kernel of Appendix A
    eigenfactors,
)
from eqv.errors import InputError
from eqv.nbcopy import copy1, copy2
from eqv.sim.batch_law import State
from eqv.system import System
from eqv.trajectories import SlewingReference, relative_quat, relative_tracking_state

try:  # batched warm starts: one compiled loop over the runs
    import numba as _numba
except ImportError:  # pragma: no cover
    _numba = None  # type: ignore[assignment]

AttitudeLaw = Callable[[np.ndarray, np.ndarray], np.ndarray]


class RigidBodyLoop:
    """An MRP attitude law as a law ``law(t, s)`` (:class:`eqv.sim.Law`) on the free joint's rotational dofs.

    Parameters
    ----------
    system : System
        A model with one free joint (qpos[3:7] its quaternion, qvel[3:6] the body rates).
    law : MRPRegulator, SaturatedMRP or callable (sigma, omega) -> u
        The attitude law of :mod:`controllers.mrp`, or any function of (k, 3) MRPs and body rates
        returning (k, 3) body-frame torques.

    Each run's sigma is the MRP set of MuJoCo's quaternion beta chosen at the start of each step: the
    original set beta_i / (1 + beta_0) (2.31) while beta_0 >= 0, the shadow set -beta_i / (1 - beta_0)
    (2.35) otherwise. The switch function is beta_0 (zero exactly where |sigma| = 1), plus the kinks of
    (2.88) for a :class:`~controllers.mrp.SaturatedMRP`, whose branches are frozen per run at the start
    of each step (:meth:`select`); the loop splits a run's step at the earliest crossing, so every
    Runge-Kutta stage of a step uses one set and one branch per axis. At a step's start sigma is
    ``attitude.mrp_from_quat`` (tested). The law's compiled variant for MRPRegulator / SaturatedMRP is
    :meth:`compiled_batch`, tested bitwise against this numpy law.
    """

    needs: tuple[str, ...] = ()

    def __init__(self, system: System, law: AttitudeLaw | MRPRegulator | SaturatedMRP) -> None:
        if system.nq < 7 or system.nv < 6:
            raise InputError(f"an attitude law needs a free joint (nq >= 7, nv >= 6), got nq = {system.nq}")
        self.law, self.nv = law, system.nv
        self._saturated = isinstance(law, SaturatedMRP)
        self._per_run = bool(getattr(law, "per_run", False)) and isinstance(law, (MRPRegulator, SaturatedMRP))
        if self._saturated:
            self.switch = self._switch_saturated  # type: ignore[method-assign]
        self.start(1)

    def start(self, n: int) -> None:
        """Per-run MRP sets (and (2.88)'s branches) for n runs."""
        runs = getattr(self.law, "runs", None) if self._per_run else None
        if runs is not None and runs != n:
            raise InputError(f"per-run gains for {runs} runs, batch of {n}")
        self._sign = np.ones((n, 1))  # +1 original set, -1 shadow set
        self._modes = np.zeros((n, 3))  # (2.88): 0 unsaturated, +-1 saturated

    @property
    def shadows(self) -> np.ndarray:
        """(n,) whether each run of a batch is on the shadow set."""
        return self._sign[:, 0] < 0

    def sigma(self, q: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """(k, 3) MRPs of the runs ids (states q (k, nq)) on their selected sets (2.31)/(2.35)."""
        sg = self._sign if len(ids) == len(self._sign) else self._sign[ids]
        return (sg * q[:, 4:7]) / (1.0 + sg * q[:, 3:4])  # +-q_v / (1 +- b0), the same rounding as (2.31)/(2.35)

    def switch(self, s: State) -> np.ndarray:
        """beta_0 of each run: zero where |sigma| = 1."""
        return s.q[:, 3:4]

    def _switch_saturated(self, s: State) -> np.ndarray:
        law: Any = self.law
        runs = s.ids if self._per_run else None
        return np.column_stack([s.q[:, 3], law.kinks(self.sigma(s.q, s.ids), s.v[:, 3:6], runs)])

    def select(self, s: State) -> None:
        """Each run's MRP set (and (2.88)'s branches) from its state at the start of a (sub)step."""
        self._sign[s.ids, 0] = np.where(s.q[:, 3] < 0, -1.0, 1.0)
        if self._saturated:
            law: Any = self.law
            runs = s.ids if self._per_run else None
            self._modes[s.ids] = law.branches(self.sigma(s.q, s.ids), s.v[:, 3:6], runs)

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        ids = s.ids
        sigma, omega = self.sigma(s.q, ids), s.v[:, 3:6]
        law: Any = self.law
        if self._saturated:
            modes = self._modes if len(ids) == len(self._modes) else self._modes[ids]
            u = law.on_branches(sigma, omega, modes, ids if self._per_run else None)  # (2.88)
        elif self._per_run:
            u = law(sigma, omega, ids)  # (2.71)
        else:
            u = law(sigma, omega)
        tau = np.zeros((len(ids), self.nv))
        tau[:, 3:6] = u  # body-frame torque = rotational generalised force
        return tau

    def compiled_batch(self) -> tuple[Any, Any, Any, np.ndarray] | None:
        """The compiled variant of this law for the runs of a batch (after :meth:`start`), ``(force, switch,
        select, rows)`` for :func:`eqv.sim.kernel.fused_batch_kernel`: C functions of
        :data:`eqv.sim.kernel.FACE_SIGNATURES` for run r's force on its selected set and branches (the
        arithmetic of ``__call__``: bitwise equal for a diagonal [P]), its switch function and its branch
        selection (those of :meth:`switch` and :meth:`select`), and the runs' parameter rows (n, 18):
        sign, K, [P] row-major, the (2.88) branch of each axis, u_max, saturated. A single run is stepped
        by this variant too. None for other laws."""
        law: Any = self.law
        face = _batch_face()
        if face is None or type(law) not in (MRPRegulator, SaturatedMRP):
            return None
        n = len(self._sign)
        K, P = law.run_gains(n)
        rows = np.zeros((n, _ROW))
        rows[:, 0] = self._sign[:, 0]
        rows[:, 1] = K
        rows[:, 2:11] = P.reshape(n, 9)
        if self._saturated:
            rows[:, 11:14] = self._modes
            rows[:, 14:17] = law.run_limits(n)
            rows[:, 17] = 1.0
        return (*face, rows)


class TrackingLoop:
    """The MRP tracking law (2.70) as a law ``law(t, s)`` on a free joint, following a moving reference.

    Parameters
    ----------
    system : System
        A model with one free joint (qpos[3:7] its quaternion beta_{B/N}, qvel[3:6] the body rates).
    reference : SlewingReference
        The reference attitude sigma_r(t) with omega_r(t), omega_r-dot(t).
    K : float
        Attitude gain (> 0).
    P : float, (3,) or (3, 3)
        Rate gain, positive definite.
    inertia : (3, 3)
        The body inertia [I] the law uses (the model's, for exact cancellation of (2.59)).

    sigma is sigma_{B/R} on each run's MRP set, chosen at the start of each (sub)step as the short set
    (:meth:`select`), so every Runge-Kutta stage of a step uses one set; omega_r and omega_r-dot are the
    reference's in body components (:func:`eqv.trajectories.relative_tracking_state`). The law jumps
    where |sigma_{B/R}| = 1, i.e. where beta_0 of beta_{B/R} is zero: that is the switch function, located
    by the loop like RigidBodyLoop's. The loop hands :meth:`switch` and :meth:`select` states without
    their times, and the reference depends on time: each run's time is the one of its latest law
    evaluation, the last Runge-Kutta stage of the (sub)step whose end state is then tested (the stage of
    a step from t to t + h is evaluated at t + h), or the recorded state's own.
    """

    needs: tuple[str, ...] = ()

    def __init__(
        self,
        system: System,
        reference: SlewingReference,
        *,
        K: float,
        P: float | np.ndarray,
        inertia: np.ndarray,
    ) -> None:
        if system.nq < 7 or system.nv < 6:
            raise InputError(f"a tracking law needs a free joint (nq >= 7, nv >= 6), got nq = {system.nq}")
        if not (np.isfinite(K) and K > 0):
            raise InputError(f"K must be a positive number, got {K!r}")
        I = np.asarray(inertia, float)
        if I.shape != (3, 3) or not np.all(np.isfinite(I)):
            raise InputError(f"inertia must be a finite 3x3 matrix, got shape {I.shape}")
        try:
            Pm = gain_matrix(P)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        self.system, self.reference, self.nv = system, reference, system.nv
        self.K, self.P, self.inertia = float(K), Pm, I
        self.start(1)

    def start(self, n: int) -> None:
        """Per-run MRP sets (all the original set) and latest evaluation times (0) for n runs."""
        self._sign = np.ones((n, 1))
        self._t = np.zeros(n)

    def errors(self, t: np.ndarray, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """sigma_{B/R} (short set), omega_r, omega_r-dot (body components) and delta omega of rows
        (t (k,), q, v)."""
        return relative_tracking_state(q[:, 3:7], v[:, 3:6], self.reference, np.asarray(t, float))

    def _beta0(self, s: State) -> np.ndarray:
        """beta_0 of beta_{B/R} of the runs s.ids at their latest evaluation times, (k, 1)."""
        return relative_quat(s.q[:, 3:7], self.reference, self._t[s.ids])[:, :1]

    def switch(self, s: State) -> np.ndarray:
        """beta_0 of beta_{B/R}: zero where |sigma_{B/R}| = 1."""
        return self._beta0(s)

    def select(self, s: State) -> None:
        """Each run's MRP set from its state at the start of a (sub)step: the short set there."""
        self._sign[s.ids] = np.where(self._beta0(s) < 0, -1.0, 1.0)

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        tt = np.broadcast_to(np.asarray(t, float), (len(s.q),))
        self._t[s.ids] = tt
        sign = self._sign if len(s.ids) == len(self._sign) else self._sign[s.ids]
        sigma, w_r, wd_r, _ = relative_tracking_state(s.q[:, 3:7], s.v[:, 3:6], self.reference, tt, sign)
        tau = np.zeros((len(s.q), self.nv))
        tau[:, 3:6] = tracking_torque(sigma, s.v[:, 3:6], w_r, wd_r, K=self.K, P=self.P, inertia=self.inertia)  # (2.70)
        return tau


def _warm_batch_py(
    M: np.ndarray, C0: np.ndarray, tol: float, max_sweeps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Warm-started Jacobi (Appendix A) of k matrices: (C (k, n, n), lam (k, n), sweeps (k,))."""
    k, n = M.shape[0], M.shape[1]
    C = np.empty((k, n, n))
    lam = np.empty((k, n))
    sweeps = np.empty(k, dtype=np.int64)
    for r in range(k):
        c, lm, sw = _warm_kernel(M[r], C0[r], tol, max_sweeps)  # (A.5)-(A.7)
        copy2(C[r], c)
        copy1(lam[r], lm)
        sweeps[r] = sw
    return C, lam, sweeps


_warm_batch = _numba.njit(cache=True, nogil=True)(_warm_batch_py) if _numba is not None else _warm_batch_py


def _mrp_torque_py(
    sign: float,
    K: float,
    P: np.ndarray,
    mode: np.ndarray,
    u_max: np.ndarray,
    saturated: bool,
    q: np.ndarray,
    v: np.ndarray,
    out: np.ndarray,
) -> None:
    """RigidBodyLoop's force with the regulator (2.71) or the saturated law (2.88) on frozen branches
    ([P] row-major, (9,))."""
    b0 = q[3]
    for j in range(out.shape[0]):
        out[j] = 0.0
    for k in range(3):
        s = q[4 + k] / (1.0 + b0) if sign > 0 else -q[4 + k] / (1.0 - b0)  # (2.31) / (2.35)
        u = -K * s - (P[3 * k] * v[3] + P[3 * k + 1] * v[4] + P[3 * k + 2] * v[5])  # (2.71), (2.87)
        if saturated and mode[k] != 0:
            u = mode[k] * u_max[k]  # (2.88)
        out[3 + k] = u


def _unsaturated_py(row: np.ndarray, sg: float, k: int, q: np.ndarray, v: np.ndarray) -> float:
    """Axis k of (2.87) on the MRP set sg, a batch-face row: the arithmetic of RigidBodyLoop.sigma_batch
    and MRPRegulator.batch."""
    s = (sg * q[4 + k]) / (1.0 + sg * q[3])  # (2.31) / (2.35)
    return -row[1] * s - (row[2 + 3 * k] * v[3] + row[3 + 3 * k] * v[4] + row[4 + 3 * k] * v[5])  # (2.87)


#: Width of a RigidBodyLoop batch-face row: sign, K, [P] (9, row-major), mode (3), u_max (3), saturated.
_ROW = 18


def _attitude_force_row_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face's force (eqv.sim.kernel.FACE_SIGNATURES) of a RigidBodyLoop row."""
    row = _numba.carray(row_p, (_ROW,), np.float64)
    q, v = _numba.carray(q_p, (nq,), np.float64), _numba.carray(v_p, (nv,), np.float64)
    out = _numba.carray(out_p, (nv,), np.float64)
    _mrp_torque(row[0], row[1], row[2:11], row[11:14], row[14:17], row[17] != 0.0, q, v, out)


def _attitude_switch_row_py(row_p: Any, nq: int, nv: int, q_p: Any, v_p: Any, out_p: Any) -> int:
    """The batch face's switch function of :meth:`RigidBodyLoop.switch`: beta_0, then the kinks of (2.88)."""
    row = _numba.carray(row_p, (_ROW,), np.float64)
    q, v = _numba.carray(q_p, (nq,), np.float64), _numba.carray(v_p, (nv,), np.float64)
    out = _numba.carray(out_p, (4,), np.float64)
    out[0] = q[3]
    if row[17] == 0.0:
        return 1
    for k in range(3):
        out[1 + k] = abs(_unsaturated(row, row[0], k, q, v)) - row[14 + k]
    return 4


def _attitude_select_row_py(row_p: Any, nq: int, nv: int, q_p: Any, v_p: Any) -> None:
    """The batch face's selection of :meth:`RigidBodyLoop.select`: the MRP set, then (2.88)'s branches."""
    row = _numba.carray(row_p, (_ROW,), np.float64)
    q, v = _numba.carray(q_p, (nq,), np.float64), _numba.carray(v_p, (nv,), np.float64)
    sg = -1.0 if q[3] < 0 else 1.0
    row[0] = sg
    if row[17] != 0.0:
        for k in range(3):
            u = _unsaturated(row, sg, k, q, v)
            row[11 + k] = 0.0 if abs(u) <= row[14 + k] else (1.0 if u > 0 else (-1.0 if u < 0 else 0.0))


if _numba is not None:
    _mrp_torque = _numba.njit(cache=True, nogil=True)(_mrp_torque_py)
    _unsaturated = _numba.njit(cache=True, nogil=True)(_unsaturated_py)


def _chain_xdot_force_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face's force of ChainLaw (3.89): Q_q = T^T (-P^xdot theta-dot), theta-dot = T q-dot."""
    row = _numba.carray(row_p, (2 * nv * nv + 1,), np.float64)
    v, out = _numba.carray(v_p, (nv,), np.float64), _numba.carray(out_p, (nv,), np.float64)
    T, G = row[: nv * nv], row[nv * nv : 2 * nv * nv]
    td = _theta_dot(T, v)
    Qt = np.zeros(nv)
    for i in range(nv):
        for j in range(nv):
            Qt[i] += G[i * nv + j] * td[j]
    _to_q(T, -Qt, out)  # Q_theta = -P^xdot theta-dot (3.89)


def _chain_scalar_force_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face's force of ChainLaw (3.88): Q_q = T^T (-P^eta M_theta theta-dot),
    M_theta = T^-T M_q T^-1 (the products in ChainLaw's order)."""
    row = _numba.carray(row_p, (2 * nv * nv + 1,), np.float64)
    v, out = _numba.carray(v_p, (nv,), np.float64), _numba.carray(out_p, (nv,), np.float64)
    M = _numba.carray(M_p, (nv, nv), np.float64)
    T, Ti, g = row[: nv * nv], row[nv * nv : 2 * nv * nv], row[2 * nv * nv]
    td = _theta_dot(T, v)
    Mt = _theta_mass(Ti, M)
    Qt = np.zeros(nv)
    for i in range(nv):
        for j in range(nv):
            Qt[i] += Mt[i, j] * td[j]
    _to_q(T, -g * Qt, out)  # Q_theta = -P^eta M_theta theta-dot (3.88)


def _chain_eqv_force_py(row_p: Any, t: float, nq: int, nv: int, q_p: Any, v_p: Any, M_p: Any, out_p: Any) -> None:
    """The batch face's force of ChainLaw (3.87): the run's factors of M_theta warm-started from its
    last evaluation (A.5)-(A.7), eta = S C theta-dot (3.20), Q_theta = -C^T S P^eta eta, Q_q = T^T Q_theta;
    a failed warm start writes its error code and a NaN force."""
    n2 = nv * nv
    row = _numba.carray(row_p, (4 * n2 + 3,), np.float64)
    v, out = _numba.carray(v_p, (nv,), np.float64), _numba.carray(out_p, (nv,), np.float64)
    M = _numba.carray(M_p, (nv, nv), np.float64)
    T, Ti, G, Cp = row[:n2], row[n2 : 2 * n2], row[2 * n2 : 3 * n2], row[3 * n2 : 4 * n2]
    td = _theta_dot(T, v)
    Mt = _theta_mass(Ti, M)
    C0 = np.empty((nv, nv))
    for i in range(nv):
        for j in range(nv):
            C0[i, j] = Cp[i * nv + j]
    cap: Any = np.int64(MAX_SWEEPS)  # a runtime int64, not a literal: the Python path's compile of _warm_kernel
    C, lam, sweeps = _warm_kernel(Mt, C0, JACOBI_TOL, cap)  # (A.5)-(A.7)
    worst = 1.0
    for i in range(nv):
        c = 0.0
        for j in range(nv):
            c += C[i, j] * C0[i, j]
        worst = min(worst, abs(c))
    code = 0.0
    if sweeps < 0:
        code = 1.0
    elif not lam.min() > 0:
        code = 2.0
    elif np.arccos(min(max(worst, -1.0), 1.0)) > MAX_ROTATION:
        code = 3.0
    if code != 0.0:
        row[4 * n2 + 2] = code
        for j in range(nv):
            out[j] = np.nan
        return
    S = np.sqrt(lam)
    Pe = np.zeros(nv)
    eta = np.zeros(nv)
    for i in range(nv):
        acc = 0.0
        for j in range(nv):
            acc += C[i, j] * td[j]
        eta[i] = S[i] * acc  # (3.20)
    for i in range(nv):
        for j in range(nv):
            Pe[i] += G[i * nv + j] * eta[j]
    Qt = np.zeros(nv)
    for i in range(nv):
        acc = 0.0
        for j in range(nv):
            acc += C[j, i] * (S[j] * Pe[j])
        Qt[i] = -acc  # (3.87)
    for i in range(nv):
        for j in range(nv):
            Cp[i * nv + j] = C[i, j]
    row[4 * n2 + 1] = max(row[4 * n2 + 1], float(sweeps))
    _to_q(T, Qt, out)


def _theta_mass_py(Ti: np.ndarray, M: np.ndarray) -> np.ndarray:
    """M_theta = (T^-T M_q) T^-1 (T^-1 row-major, (nv^2,)), in ChainLaw's order of products."""
    nv = M.shape[0]
    A = np.zeros((nv, nv))
    for i in range(nv):
        for k in range(nv):
            for j in range(nv):
                A[i, j] += Ti[k * nv + i] * M[k, j]  # T^-T M_q
    Mt = np.zeros((nv, nv))
    for i in range(nv):
        for k in range(nv):
            for j in range(nv):
                Mt[i, j] += A[i, k] * Ti[k * nv + j]  # (T^-T M_q) T^-1
    return Mt


def _theta_dot_py(T: np.ndarray, v: np.ndarray) -> np.ndarray:
    """theta-dot = T q-dot (T row-major, (nv^2,))."""
    nv = v.shape[0]
    td = np.zeros(nv)
    for i in range(nv):
        for j in range(nv):
            td[i] += T[i * nv + j] * v[j]  # theta-dot = T q-dot
    return td


def _to_q_py(T: np.ndarray, Qt: np.ndarray, out: np.ndarray) -> None:
    """out = T^T Q_theta (T row-major, (nv^2,))."""
    nv = out.shape[0]
    for j in range(nv):
        out[j] = 0.0
    for i in range(nv):
        for j in range(nv):
            out[j] += T[i * nv + j] * Qt[i]  # Q_q = T^T Q_theta


if _numba is not None:
    _to_q = _numba.njit(cache=True, nogil=True)(_to_q_py)
    _theta_dot = _numba.njit(cache=True, nogil=True)(_theta_dot_py)
    _theta_mass = _numba.njit(cache=True, nogil=True)(_theta_mass_py)


def _chain_width(kind: str, nv: int) -> int:
    """Width of a ChainLaw batch-face row."""
    return 4 * nv * nv + 3 if kind == "eqv" else 2 * nv * nv + 1


@functools.lru_cache(maxsize=3)
def _chain_face(kind: str) -> Any:
    """ChainLaw's batch-face force of (3.87), (3.88) or (3.89), a ctypes function compiled (and cached) on
    first use."""
    if _numba is None:
        return None
    from eqv.sim.kernel import FACE_SIGNATURES as sig

    fn = {"xdot": _chain_xdot_force_py, "eqv_scalar": _chain_scalar_force_py, "eqv": _chain_eqv_force_py}[kind]
    return _numba.cfunc(sig["force"], cache=True)(fn).ctypes


@functools.lru_cache(maxsize=1)
def _batch_face() -> tuple[Any, Any, Any] | None:
    """RigidBodyLoop's batch face, the ctypes functions (force, switch, select) of C functions compiled
    (and cached on disk) on first use; None without numba."""
    if _numba is None:
        return None
    from eqv.sim.kernel import FACE_SIGNATURES as sig

    fns = (("force", _attitude_force_row_py), ("switch", _attitude_switch_row_py), ("select", _attitude_select_row_py))
    force, switch, select = (_numba.cfunc(sig[name], cache=True)(fn).ctypes for name, fn in fns)
    return force, switch, select


class ChainLaw:
    """A velocity-feedback law on a planar chain in absolute link angles, as a MuJoCo controller.

    Parameters
    ----------
    system : System
        A hinge/slide chain with its theta map ``system.T``.
    kind : {"eqv", "eqv_scalar", "xdot"}
        ``eqv``: (3.87) from warm-started eigenfactors of M_theta; ``eqv_scalar``: (3.88);
        ``xdot``: (3.89) on theta-dot.
    gain : float or ndarray
        P^eta (scalar, per-mode (n,), or (n, n)) or P^xdot.
    cancel_potential : bool
        Add V_x = -qfrc_spring (the model's springs) as (3.87)-(3.89) do.

    A law ``law(t, s)`` (:class:`eqv.sim.Law`) of k runs: Q_q (k, nv) from s.q, s.v and MuJoCo's M
    (``needs``), each run's eigenfactors warm-started from its previous evaluation. Its compiled
    variant is :meth:`compiled_batch`.
    """

    def __init__(self, system: System, kind: str, gain: float | np.ndarray, *, cancel_potential: bool = True) -> None:
        if kind not in ("eqv", "eqv_scalar", "xdot"):
            raise InputError(f"kind must be 'eqv', 'eqv_scalar' or 'xdot', got {kind!r}")
        if kind == "eqv_scalar" and np.ndim(gain) != 0:
            raise InputError("kind 'eqv_scalar' (3.88) needs a scalar gain")
        self.system, self.kind, self.gain = system, kind, gain
        self.T = system.T
        self.Ti = np.linalg.inv(self.T)
        m = system.model
        self._springs = cancel_potential and bool(np.any(m.jnt_stiffness) or np.any(m.tendon_stiffness))
        self._sweeps = 0  # most sweeps of the numpy law's evaluations
        self._face_rows: np.ndarray | None = None
        self.start(1)

    @property
    def face_reads_M(self) -> bool:
        """Whether the compiled batch face reads the mass matrix ((3.87), (3.88))."""
        return self.kind != "xdot"

    def compiled_batch(self) -> tuple[Any, Any, Any, np.ndarray] | None:
        """The compiled batch face (:func:`eqv.sim.kernel.fused_batch_kernel`) of (3.87)-(3.89) without
        springs: ``(force, switch, select, rows)``, rows row-major: T, then P^xdot as a full matrix
        (3.89); T^-1 and the scalar P^eta (3.88); T^-1, P^eta as a full matrix, the run's factors C
        (warm-started at every evaluation by the sweeps of Appendix A, primed by :meth:`prime_face`),
        and the most sweeps, an error code (3.87). The kernel gives (3.87) and (3.88) M at each stage.
        None for (3.87) above ``EIGH_ABOVE_N`` dofs (its warm start is not a cyclic sweep)."""
        from eqv.sim.kernel import no_switches

        face, none = _chain_face(self.kind), no_switches()
        nv = self.T.shape[0]
        if self._springs or face is None or none is None or (self.kind == "eqv" and nv > EIGH_ABOVE_N):
            return None
        n, n2 = len(self.previous_C), nv * nv
        g = np.asarray(self.gain, dtype=float)
        G = g * np.eye(nv) if g.ndim == 0 else (np.diag(g) if g.ndim == 1 else g)
        rows = np.zeros((n, _chain_width(self.kind, nv)))
        rows[:, :n2] = self.T.reshape(-1)
        if self.kind == "xdot":
            rows[:, n2 : 2 * n2] = G.reshape(-1)
        elif self.kind == "eqv_scalar":
            rows[:, n2 : 2 * n2] = self.Ti.reshape(-1)
            rows[:, -1] = float(g)
        else:
            rows[:, n2 : 2 * n2] = self.Ti.reshape(-1)
            rows[:, 2 * n2 : 3 * n2] = G.reshape(-1)
        self._face_rows = rows
        return (face, *none, rows)

    def prime_face(self, rows: np.ndarray, q: np.ndarray) -> None:
        """(3.87): each run's first factors, ``eigh`` of M_theta at its initial state (q (n, nq)), as the
        first evaluation of the Python law takes them; the face warm-starts from there."""
        if self.kind != "eqv":
            return
        n2 = self.T.shape[0] ** 2
        for r in range(len(rows)):
            rows[r, 3 * n2 : 4 * n2] = eigenfactors(self.mass_matrix_theta(q[r])).C.reshape(-1)

    def face_failure(self, row: np.ndarray) -> str | None:
        """Why (3.87)'s face failed for a run (its row's error code), or None."""
        if self.kind != "eqv":
            return None
        code = int(row[-1])
        return {
            1: f"Jacobi sweeps did not converge in {MAX_SWEEPS} sweeps; the eigenvectors cannot be continued",
            2: "the eigenvalues of M_theta are not all positive (M not positive definite, or non-finite factors)",
            3: f"eigenvectors cannot be continued: an eigenvector turned by more than "
            f"{np.degrees(MAX_ROTATION):.1f} deg in one update; use a smaller step",
        }.get(code)

    def mass_matrix_theta(self, q: np.ndarray) -> np.ndarray:
        """M_theta = T^-T M_q T^-1 at one state q (nq,)."""
        return self.Ti.T @ self.system.mass_matrix(q) @ self.Ti

    @property
    def needs(self) -> tuple[str, ...]:
        """MjData fields the law reads at each stage: M (not for 3.89), qfrc_spring with springs."""
        out = () if self.kind == "xdot" else ("M",)
        return out + (("qfrc_spring",) if self._springs else ())

    @property
    def max_sweeps(self) -> int:
        """Most Jacobi sweeps any evaluation took, over every run (Python faces and the compiled one)."""
        rows = self._face_rows
        face = int(rows[:, -2].max()) if rows is not None and self.kind == "eqv" and len(rows) else 0
        return max(self._sweeps, face)

    def sweeps_of(self, run: int) -> int:
        """Most Jacobi sweeps one evaluation of a run took (its batch index; a single run: 0): the
        compiled variant's count where it stepped and recorded the run, else the numpy law's."""
        rows = self._face_rows
        if rows is not None and self.kind == "eqv":
            return int(rows[run, -2])
        return int(self.run_sweeps[run])

    def start(self, n: int) -> None:
        """Per-run warm starts for n runs (factors from ``eigh`` at each run's first evaluation)."""
        k = self.T.shape[0]
        self.previous_C = np.zeros((n, k, k))
        self.have_previous = np.zeros(n, dtype=bool)
        self.run_sweeps = np.zeros(n, dtype=np.int64)

    def factors_batch(self, M_theta: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C (k, n, n), S (k, n)) of M_theta (k, n, n), warm-started per run from its previous factors."""
        have = self.have_previous[ids]
        k, n = M_theta.shape[0], M_theta.shape[1]
        C = np.empty((k, n, n))
        lam = np.empty((k, n))
        if n > EIGH_ABOVE_N or not have.all():  # first evaluations (and large n): the single-run code
            for r in range(k):
                i = ids[r]
                prev = Eigenfactors(self.previous_C[i], np.ones(n), np.ones(n)) if self.have_previous[i] else None
                f = eigenfactors(M_theta[r], prev)
                C[r], lam[r] = f.C, f.lam
                self.run_sweeps[i] = max(self.run_sweeps[i], f.sweeps)
        else:
            C0 = self.previous_C[ids]
            C, lam, sw = _warm_batch(np.ascontiguousarray(M_theta), C0, JACOBI_TOL, MAX_SWEEPS)  # (A.5)-(A.7)
            if (sw < 0).any() or (lam <= 0).any():
                bad = ids[(sw < 0) | np.any(lam <= 0, axis=1)]
                raise InputError(f"the eigenvectors cannot be continued for runs {bad.tolist()}")
            worst = np.arccos(np.clip(np.abs(np.einsum("kij,kij->ki", C, C0)).min(axis=1), -1.0, 1.0))
            if (worst > MAX_ROTATION).any():
                raise InputError(
                    f"eigenvectors cannot be continued for runs {ids[worst > MAX_ROTATION].tolist()}: an "
                    f"eigenvector turned by more than {np.degrees(MAX_ROTATION):.1f} deg in one update"
                )
            np.maximum.at(self.run_sweeps, ids, sw)
        self.previous_C[ids] = C
        self.have_previous[ids] = True
        self._sweeps = max(self._sweeps, int(self.run_sweeps[ids].max()))
        return C, np.sqrt(lam)

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        thetadot = s.v @ self.T.T  # theta-dot = T q-dot
        if self.kind == "xdot":
            Qt = velocity_feedback(thetadot, gain=self.gain)  # (3.89)
        else:
            Mt = self.Ti.T @ s.M @ self.Ti  # M_theta = T^-T M_q T^-1
            if self.kind == "eqv":
                C, S = self.factors_batch(Mt, s.ids)
                Qt = eqv_feedback(C, S, thetadot, gain=self.gain)  # (3.87)
            else:
                Qt = eqv_feedback_scalar(Mt, thetadot, gain=float(self.gain))  # (3.88)
        Q = Qt @ self.T  # Q_q = T^T Q_theta
        if self._springs:
            Q = Q - s.qfrc_spring  # V_x = -qfrc_spring
        return Q


class RigidBodyLaw:
    """Momentum (3.107) or rate (3.76) feedback on MuJoCo's free joint (torque on qvel[3:6] = omega), a law
    ``law(t, s)`` (:class:`eqv.sim.Law`); (3.107) reads the body inertia from MuJoCo's M (``needs``)."""

    def __init__(self, system: System, kind: str, gain: float) -> None:
        if kind not in ("eqv", "rate"):
            raise InputError(f"kind must be 'eqv' (momentum, 3.107) or 'rate' (3.76), got {kind!r}")
        if system.nv != 6:
            raise InputError(f"rigid-body laws need a single free joint (nv = 6), got nv = {system.nv}")
        self.system, self.kind, self.gain = system, kind, gain
        self.needs: tuple[str, ...] = ("M",) if kind == "eqv" else ()

    def inertia(self, q: np.ndarray) -> np.ndarray:
        """The rotational block of MuJoCo's M (the body-frame inertia) at one state q (7,)."""
        return self.system.mass_matrix(q)[3:6, 3:6]

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        omega = s.v[:, 3:6]
        tau = np.zeros((len(s.ids), 6))
        if self.kind == "eqv":
            tau[:, 3:6] = momentum_feedback(s.M[:, 3:6, 3:6], omega, gain=self.gain)  # (3.107)
        else:
            tau[:, 3:6] = rate_feedback(omega, gain=self.gain)  # (3.76)
        return tau
