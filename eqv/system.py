"""The MuJoCo bridge: one object that hands a model's dynamics to our code at a state (q, v).

:class:`System` wraps an ``MjModel`` and a private ``MjData``. At a state (q, v) (``qpos``,
``qvel``) it gives the dense mass matrix M, its time derivative along v, the bias forces
(Coriolis/centripetal and gravity, MuJoCo's ``qfrc_bias``), the passive (spring, damper) forces,
potential and kinetic energy, site Jacobians, and for planar chains the map between MuJoCo's
relative joint angles q and the dissertation's absolute link angles theta = T q
(forces map as Q_q = T^T Q_theta, masses as M_theta = T^-T M_q T^-1).

The EQV layer asks it in *velocity coordinates* w = X v with a constant invertible X chosen at
construction (``coords``: MuJoCo's own, the declared theta map, or any matrix): ``M_x = X^-T M X^-1``
(:meth:`System.mass`, :meth:`System.mass_dot`), forces ``f_x = X^-T f`` (:meth:`System.evaluate`).

A ``System`` works on its own copy of the model: options it sets (autoreset off, and the
constraint solver off when asked with ``constraints=False``) never change a caller's ``MjModel``.

In MuJoCo's equations ``M(q) v-dot + c(q, v) = tau`` with ``tau = qfrc_passive + qfrc_applied +
qfrc_actuator + qfrc_constraint``; for ball/free joints v is a body-frame quasi-velocity, not
q-dot (positions advance with ``mj_integratePos``).

Pitfalls guarded here: autoreset on bad accelerations is disabled (a blow-up raises instead of
silently resetting the state), derived quantities are recomputed from the state on every query
(never read from an RK4 stage), states are checked for shape and finiteness: every public query
taking q, v (or tau) refuses a wrong shape, a nan or inf entry (:class:`~eqv.errors.InputError` naming
the argument) and complex input (:class:`~eqv.validate.InputTypeError`); integer arrays are cast to
float. The check costs well under a microsecond for small models (:func:`eqv.validate.state`). The
velocity-coordinate maps (:meth:`System.to_x` and friends), :meth:`System.normalize`,
:meth:`System.qdot` and the private ``_evaluate``, ``_mass_x``, ``_mass_dot_x`` are the unchecked
primitives of the right-hand sides' stages (whose states the integrators check).
"""

from __future__ import annotations

import copy
import math
import os
from typing import Any, overload

import mujoco
import numpy as np
import numpy.typing as npt

from eqv import mjc
from eqv import models as _models
from eqv import validate as V
from eqv.errors import InputError, InputTypeError, SimulationError
from eqv.nbcopy import copy1

#: Step (along the unit direction of v) of the five-point difference for Mdot: error ~1e-12
#: relative at 1e-3 (the three-point rule at its best step, 1e-5, gives ~1e-10; docs/mujoco-facts.md sec. 3).
MDOT_STEP = 1e-3
_FIVE_POINT = ((-1.0, 2.0), (8.0, 1.0), (-8.0, -1.0), (1.0, -2.0))


_JNT = mujoco.mjtJoint


def _mass_dot_py(
    m: int,
    d: int,
    qpos: np.ndarray,
    q: np.ndarray,
    u: np.ndarray,
    speed: float,
    h: float,
    qs: np.ndarray,
    out: np.ndarray,
    fns: np.ndarray,
) -> None:
    """:meth:`System._mass_dot` after its speed and direction: the five-point derivative of M along u,
    each M by libmujoco's ``mj_fwdPosition`` and ``mj_fullM`` (``fns``: :func:`eqv.mjc.table`), as
    :meth:`System._mass_at`, on the scratch MjData (``qpos`` its view), the arithmetic of the numpy path
    (acc += coef M, then (acc speed / 12 h) symmetrised)."""
    nv = out.shape[0]
    acc = np.zeros((nv, nv))
    M = np.empty((nv, nv))
    for p in range(4):
        coef, step = _FIVE_POINT[p]
        copy1(qs, q)
        mjc.call_pppd(fns[mjc.INTEGRATE_POS], m, qs.ctypes.data, u.ctypes.data, step * h)
        copy1(qpos, qs)
        mjc.call_pp(fns[mjc.FWD_POSITION], m, d)  # MuJoCo's position stage (M included)
        mjc.call_ppp(fns[mjc.FULL_M], m, d, M.ctypes.data)
        for i in range(nv):
            for j in range(nv):
                acc[i, j] += coef * M[i, j]
    scale = speed / (12.0 * h)
    for i in range(nv):
        for j in range(nv):
            out[i, j] = acc[i, j] * scale
    for i in range(nv):  # 0.5 (Md + Md^T); on the diagonal 0.5 (x + x) = x exactly
        for j in range(i + 1, nv):
            s = 0.5 * (out[i, j] + out[j, i])
            out[i, j] = s
            out[j, i] = s


try:  # compiled, with libmujoco's functions as arguments (cached on disk)
    import numba as _numba

    _mass_dot_kernel: Any = _numba.njit(cache=True, nogil=True)(_mass_dot_py)
except ImportError:  # pragma: no cover
    _mass_dot_kernel = None


def _forces_py(
    m: int, d: int, dv: Any, fns: np.ndarray, q: np.ndarray, v: np.ndarray, tau: np.ndarray, need_mass: bool,
    M: np.ndarray, f: np.ndarray,
) -> None:  # fmt: skip
    """:meth:`System.evaluate` compiled: f = tau + passive + actuator - bias at (q, v) (q coordinates), and
    M when ``need_mass``, by the same libmujoco calls (``mj_fwdPosition``, ``mj_fullM``, ``mj_fwdVelocity``,
    ``mj_fwdActuation``) on the MjData at ``d`` whose arrays are ``dv`` = (qpos, qvel, qfrc_applied,
    qfrc_bias, qfrc_passive, qfrc_actuator); ``fns`` is :func:`eqv.mjc.table`."""
    qpos, qvel, applied, bias, passive, act = dv
    copy1(qpos, q)
    copy1(qvel, v)
    copy1(applied, tau)
    mjc.call_pp(fns[mjc.FWD_POSITION], m, d)
    if need_mass:
        mjc.call_ppp(fns[mjc.FULL_M], m, d, M.ctypes.data)
    mjc.call_pp(fns[mjc.FWD_VELOCITY], m, d)
    mjc.call_pp(fns[mjc.FWD_ACTUATION], m, d)
    for i in range(f.shape[0]):
        f[i] = applied[i] + passive[i] + act[i] - bias[i]
    applied[:] = 0.0


def _site_rows_py(
    m: int, d: int, sv: Any, fns: np.ndarray, q: np.ndarray, v: np.ndarray, sites: np.ndarray, jp: np.ndarray,
    A: np.ndarray, Ad: np.ndarray, g: np.ndarray,
) -> None:  # fmt: skip
    """:meth:`System.site_rows` compiled (``mj_fwdPosition``, ``mj_fwdVelocity``, then ``mj_jacSite`` and
    ``mj_jacDot`` per row), on the MjData at ``d`` whose arrays are ``sv`` = (qpos, qvel, site_xpos
    raveled); ``sites`` rows are (site id, axis, body id), ``jp`` a (3, nv) scratch."""
    qpos, qvel, site_xpos = sv
    copy1(qpos, q)
    copy1(qvel, v)
    mjc.call_pp(fns[mjc.FWD_POSITION], m, d)
    mjc.call_pp(fns[mjc.FWD_VELOCITY], m, d)  # cvel and cdof_dot for mj_jacDot
    for r in range(sites.shape[0]):
        sid, axis, body = sites[r, 0], sites[r, 1], sites[r, 2]
        mjc.call_ppppi(fns[mjc.JAC_SITE], m, d, jp.ctypes.data, 0, sid)
        copy1(A[r], jp[axis])
        mjc.call_pppppi(fns[mjc.JAC_DOT], m, d, jp.ctypes.data, 0, site_xpos[3 * sid :].ctypes.data, body)
        copy1(Ad[r], jp[axis])
        g[r] = site_xpos[3 * sid + axis]


def _unpack_context_py(ctx: np.ndarray) -> tuple[Any, ...]:
    """:meth:`System.kernel_context` inside a kernel: ``(m, d, s, dv, sv, fns)``, the data's arrays dv =
    (qpos, qvel, qfrc_applied, qfrc_bias, qfrc_passive, qfrc_actuator) and the scratch's sv = (qpos,
    qvel, site_xpos raveled) as views, and the function table."""
    nq, nv = ctx[3], ctx[4]
    dv = (
        mjc.doubles(ctx[6], nq), mjc.doubles(ctx[7], nv), mjc.doubles(ctx[8], nv), mjc.doubles(ctx[9], nv),
        mjc.doubles(ctx[10], nv), mjc.doubles(ctx[11], nv),
    )  # fmt: skip
    sv = (mjc.doubles(ctx[12], nq), mjc.doubles(ctx[13], nv), mjc.doubles(ctx[14], 3 * ctx[5]))
    return ctx[0], ctx[1], ctx[2], dv, sv, ctx[15:]


def _momentum_energy_py(
    ctx: np.ndarray, body: int, q: np.ndarray, v: np.ndarray, angmom: np.ndarray, energy: np.ndarray,
    H: np.ndarray, T: np.ndarray,
) -> None:  # fmt: skip
    """:meth:`System.momentum_and_energy_rows` compiled: per row ``mj_fwdPosition``, ``mj_fwdVelocity``,
    ``mj_subtreeVel``, ``mj_energyVel`` on the scratch data (``angmom``, ``energy``: its subtree_angmom and
    energy), then H[r] = subtree_angmom[body], T[r] = energy[1]."""
    m, _, s, _, sv, fns = _unpack_context(ctx)
    qpos, qvel = sv[0], sv[1]
    for r in range(q.shape[0]):
        copy1(qpos, q[r])
        copy1(qvel, v[r])
        mjc.call_pp(fns[mjc.FWD_POSITION], m, s)
        mjc.call_pp(fns[mjc.FWD_VELOCITY], m, s)
        mjc.call_pp(fns[mjc.SUBTREE_VEL], m, s)
        mjc.call_pp(fns[mjc.ENERGY_VEL], m, s)
        for k in range(3):
            H[r, k] = angmom[body, k]
        T[r] = energy[1]


try:
    _unpack_context: Any = _numba.njit(cache=True, inline="always")(_unpack_context_py)
    _forces_kernel: Any = _numba.njit(cache=True, nogil=True)(_forces_py)
    _site_rows_kernel: Any = _numba.njit(cache=True, nogil=True)(_site_rows_py)
    _momentum_energy_kernel: Any = _numba.njit(cache=True, nogil=True)(_momentum_energy_py)
except NameError:  # pragma: no cover  (no numba)
    _unpack_context = _forces_kernel = _site_rows_kernel = _momentum_energy_kernel = None


def _as_model(model: mujoco.MjModel | mujoco.MjSpec | str | os.PathLike, params: dict[str, Any]) -> mujoco.MjModel:
    """A private MjModel: a copy of a given MjModel, or compiled from a spec, name or path."""
    if isinstance(model, System):
        model = model.model
    if isinstance(model, mujoco.MjModel):
        if params:
            raise InputError("parameters can only be given with a built-in model name")
        return copy.deepcopy(model)
    if isinstance(model, mujoco.MjSpec):
        return model.compile()
    if isinstance(model, (str, os.PathLike)):
        return _models.load(model, **params)
    raise InputTypeError(f"model must be an MjModel, MjSpec, built-in name or MJCF path, got {type(model).__name__}")


class System:
    """A MuJoCo model as a mechanical system queried at states (q, v).

    Parameters
    ----------
    model : MjModel, MjSpec, System, str or path
        The model (an ``MjModel`` or another ``System``'s model is copied), or a built-in model
        name / MJCF path passed to :func:`eqv.models.load`.
    coords : {"q", "theta"} or ndarray (nv, nv)
        Velocity coordinates w = X v of the ``*_x`` queries: MuJoCo's (identity), the model's declared
        theta map (absolute link angles, :func:`eqv.models.theta_map`), or any constant invertible X.
    constraints : bool
        False switches MuJoCo's constraint solver off (contacts, equalities, limits) on this System's
        copy of the model: the EQV layer integrates the unconstrained dynamics and adds Pfaffian
        constraints itself (:mod:`eqv.constraints`).
    **params
        Built-in model parameters (see :func:`eqv.models.parameters`).

    Notes
    -----
    ``autoreset_disabled`` is True: MuJoCo's silent state reset on bad accelerations is switched off
    on this System's model, and :meth:`check_warnings` raises :class:`SimulationError` instead.
    The queries call MuJoCo's own stage functions, never a replay of their steps: M is
    ``mj_fwdPosition`` then ``mj_fullM`` (on the scratch data), :meth:`evaluate` ``mj_fwdPosition,
    mj_fwdVelocity, mj_fwdActuation`` on the private ``data`` (no ``mj_forward``: no control callback,
    no constraint solve), :meth:`site_rows` ``mj_fwdPosition, mj_fwdVelocity``; the compiled kernels
    (:meth:`kernel_context`) call the same functions through :mod:`eqv.mjc`.
    Actuator activations (``act``) and controls (``ctrl``) are those held in ``data`` (zero by default).
    """

    def __init__(
        self,
        model: "mujoco.MjModel | mujoco.MjSpec | System | str | os.PathLike",
        *,
        coords: str | np.ndarray = "q",
        constraints: bool = True,
        **params: Any,
    ) -> None:
        self.model = _as_model(model, params)
        if self.model.nv == 0:
            raise InputError("the model has no degrees of freedom (nv = 0); nothing to simulate")
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
        if not constraints:
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        self.autoreset_disabled = True
        self.constraints = bool(constraints)
        self.data = mujoco.MjData(self.model)
        self.nq, self.nv = self.model.nq, self.model.nv
        self.T = _models.theta_map(self.model)
        self._scratch = mujoco.MjData(self.model)
        self._qs = np.zeros(self.nq)
        self._context: np.ndarray | None = None  # kernel_context(), built on first use
        self._context_for = 0  # id() of the MjData it was built for (a deep copy has new ones)
        self.quaternion_addresses = _quaternion_addresses(self.model)
        self._qdot_maps = _qdot_maps(self.model)
        self.X, self.Xi = self._velocity_coordinates(coords)
        self.identity = bool(np.array_equal(self.X, np.eye(self.nv)))

    def _velocity_coordinates(self, coords: str | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(coords, str):
            if coords == "q":
                X = np.eye(self.nv)
            elif coords == "theta":
                X = self.T
            else:
                raise InputError(f"coords must be 'q', 'theta' or an (nv, nv) matrix, got {coords!r}")
        else:
            X = np.asarray(coords, dtype=float)
        if X.shape != (self.nv, self.nv) or not np.isfinite(X).all():
            raise InputError(
                f"the coordinate map X must be a finite ({self.nv}, {self.nv}) matrix, got shape {X.shape}"
            )
        if np.linalg.cond(X) > 1e12:
            raise InputError("the coordinate map X must be invertible")
        # constant: computed once, not a mass-matrix inverse; C-contiguous, as compiled kernels take them
        return np.ascontiguousarray(X), np.linalg.inv(X)

    # ------------------------------------------------------------------ state handling
    @overload
    def check_state(self, q: npt.ArrayLike, v: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]: ...

    @overload
    def check_state(self, q: npt.ArrayLike, v: None = None) -> tuple[np.ndarray, None]: ...

    @overload
    def check_state(self, q: None, v: npt.ArrayLike) -> tuple[None, np.ndarray]: ...

    def check_state(
        self, q: npt.ArrayLike | None = None, v: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Validate shapes and finiteness of (q, v) (either may be None); returns float arrays.

        Refuses (InputError naming the argument) a wrong shape, a nan or inf entry, complex input
        (:class:`~eqv.validate.InputTypeError`) and a ball/free quaternion of zero norm."""
        qq = None if q is None else V.state(q, "q", self.nq)
        if qq is not None and self.quaternion_addresses:
            x = qq.tolist()
            for a in self.quaternion_addresses:
                n2 = x[a] * x[a] + x[a + 1] * x[a + 1] + x[a + 2] * x[a + 2] + x[a + 3] * x[a + 3]
                if n2 < 1e-18:  # norm below 1e-9
                    raise InputError(
                        f"q[{a}:{a + 4}] is a ball/free joint quaternion of norm {math.sqrt(n2):.3g}; "
                        "expected a unit quaternion (scalar first)"
                    )
        return qq, (None if v is None else V.state(v, "v", self.nv))

    def set_state(
        self, q: np.ndarray, v: np.ndarray | None = None, *, data: mujoco.MjData | None = None
    ) -> mujoco.MjData:
        """Write (q, v) into ``data`` (default: the private data) and run ``mj_forward``."""
        q, v = self.check_state(q, v)
        d = self.data if data is None else data
        d.qpos[:] = q
        d.qvel[:] = 0.0 if v is None else v
        mujoco.mj_forward(self.model, d)
        return d

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) of the model's keyframe ``initial`` (or qpos0 and rest)."""
        return _models.initial_state(self.model)

    def check_warnings(self, data: mujoco.MjData | None = None) -> None:
        """Raise :class:`SimulationError` if MuJoCo flagged a bad acceleration."""
        d = self.data if data is None else data
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
            raise SimulationError(f"MuJoCo reported a non-finite or huge acceleration at t = {d.time:.6g}")

    # ------------------------------------------------------------------ dynamics queries
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Dense M(q), shape (nv, nv) (the position stage ``mj_fwdPosition``, then ``mj_fullM``)."""
        q, _ = self.check_state(q, None)
        return self._mass_at(q)

    def _mass_at(self, q: np.ndarray) -> np.ndarray:
        d = self._scratch
        d.qpos[:] = q
        mujoco.mj_fwdPosition(self.model, d)  # MuJoCo's position stage, whatever it takes to make M
        M = np.empty((self.nv, self.nv))
        mujoco.mj_fullM(self.model, d, M)
        return M

    def mass_matrix_dot(self, q: np.ndarray, v: np.ndarray, *, h: float = MDOT_STEP) -> np.ndarray:
        """dM/dt along v: five-point central difference of M along u = v/|v| on the manifold
        (``mj_integratePos``, valid for ball and free joints), scaled by |v|; symmetric, error ~1e-12."""
        q, v = self.check_state(q, v)
        return self._mass_dot(q, v, h)

    def _mass_dot(self, q: np.ndarray, v: np.ndarray, h: float = MDOT_STEP) -> np.ndarray:
        # unvalidated: for callers that checked the state already (the EQV right-hand side)
        speed = math.sqrt(float(v @ v))
        if speed == 0.0:
            return np.zeros((self.nv, self.nv))
        u = v / speed
        ctx = None if _mass_dot_kernel is None else self.kernel_context()  # None where eqv.mjc's check failed
        if ctx is not None:  # the four M evaluations in one compiled call, the same arithmetic
            fns = mjc.table()
            Md = np.empty((self.nv, self.nv))
            _mass_dot_kernel(
                int(ctx[0]), int(ctx[2]), self._scratch.qpos, np.ascontiguousarray(q, dtype=float), u,
                float(speed), float(h), self._qs, Md, fns,
            )  # fmt: skip
            return Md
        acc = np.zeros((self.nv, self.nv))
        qs = self._qs
        for coef, step in _FIVE_POINT:
            qs[:] = q
            mujoco.mj_integratePos(self.model, qs, u, step * h)
            acc += coef * self._mass_at(qs)
        Md = acc * (speed / (12.0 * h))
        return 0.5 * (Md + Md.T)

    def kernel_context(self) -> np.ndarray | None:
        """What a compiled kernel needs to query this System without Python, as one int64 array (one
        argument: a tuple of views costs ~1.5 us of numba dispatch per call): the addresses of the model,
        the private data and the scratch data, nq, nv, nsite, the addresses of the data's qpos, qvel,
        qfrc_applied, qfrc_bias, qfrc_passive, qfrc_actuator and of the scratch's qpos, qvel, site_xpos,
        then :func:`eqv.mjc.table`. Kernels read it with ``_unpack_context``. None without numba or where
        :mod:`eqv.mjc`'s first-use check failed (then every query takes the public Python API). The
        addresses (:func:`eqv.mjc.model_pointer`, :func:`eqv.mjc.data_pointer`) stay valid while this
        System lives (it owns both MjData)."""
        table = None if _forces_kernel is None else mjc.table()
        if table is None:
            return None
        if self._context is None or self._context_for != id(self.data):  # (a copied System rebuilds it)
            m, d, s = self.model, self.data, self._scratch
            arrays: tuple[Any, ...] = (d.qpos, d.qvel, d.qfrc_applied, d.qfrc_bias, d.qfrc_passive, d.qfrc_actuator)
            arrays += (s.qpos, s.qvel, s.site_xpos)
            head = [mjc.model_pointer(m), mjc.data_pointer(d), mjc.data_pointer(s), m.nq, m.nv, m.nsite]
            self._context = np.concatenate([np.array(head + [a.ctypes.data for a in arrays], np.int64), table])
            self._context_for = id(d)
        return self._context

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """MuJoCo's ``qfrc_bias`` c(q, v): Coriolis, centripetal and gravity (no springs)."""
        return self.set_state(q, v).qfrc_bias.copy()

    def passive(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Spring and damper forces ``qfrc_passive`` (joint stiffness, tendon springs, damping)."""
        return self.set_state(q, v).qfrc_passive.copy()

    def dynamics(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray | None = None,
        *,
        ctrl: np.ndarray | None = None,
        act: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """M, bias, passive forces and MuJoCo's acceleration at (q, v) with extra generalised force tau
        (``mj_forward``). ``ctrl`` / ``act`` set the actuators' controls and activations (kept on the
        System's data for later queries); the default leaves them as they are."""
        q, v = self.check_state(q, v)
        tau = self.check_tau(tau)
        d = self.data
        if ctrl is not None:
            d.ctrl[:] = ctrl
        if act is not None:
            d.act[:] = act
        d.qpos[:] = q
        d.qvel[:] = v
        d.qfrc_applied[:] = 0.0 if tau is None else tau
        mujoco.mj_forward(self.model, d)
        M = np.zeros((self.nv, self.nv))
        mujoco.mj_fullM(self.model, d, M)
        out = {
            "M": M,
            "bias": d.qfrc_bias.copy(),
            "passive": d.qfrc_passive.copy(),
            "qacc": d.qacc.copy(),
            "constraint": d.qfrc_constraint.copy(),
            "actuator": d.qfrc_actuator.copy(),
        }
        d.qfrc_applied[:] = 0.0
        return out

    def energy(self, q: np.ndarray, v: np.ndarray) -> tuple[float, float]:
        """(potential, kinetic) energy from ``mj_energyPos`` / ``mj_energyVel`` at (q, v)."""
        d = self.set_state(q, v)
        mujoco.mj_energyPos(self.model, d)
        mujoco.mj_energyVel(self.model, d)
        return float(d.energy[0]), float(d.energy[1])

    def site_jacobian(self, site: str | int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(jacp, jacr), each (3, nv), of a site at q (world frame)."""
        sid = site if isinstance(site, int) else mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0 or sid >= self.model.nsite:
            raise InputError(
                f"unknown site {site!r}; the model has sites "
                f"{[self.model.site(i).name for i in range(self.model.nsite)]}"
            )
        self.set_state(q, None)
        jacp, jacr = np.zeros((3, self.nv)), np.zeros((3, self.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, jacr, sid)
        return jacp, jacr

    def site_position(self, site: str, q: np.ndarray) -> np.ndarray:
        """World position of a site at q."""
        return self.set_state(q, None).site(site).xpos.copy()

    def site_rows(
        self, sites: "list[tuple[int, int]]", q: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows of site velocity components and their time derivatives at (q, v), in q coordinates.

        ``sites`` is a list of (site id, world axis index). Returns (A, Adot, g): ``A[r] v`` is the
        velocity of site r along its axis (``mj_jacSite``), ``Adot[r]`` its derivative along the
        motion (``mj_jacDot``), ``g[r]`` the site's coordinate along the axis.
        """
        q, v = self.check_state(q, v)
        m, d = self.model, self._scratch
        d.qpos[:] = q
        d.qvel[:] = v
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)  # cvel and cdof_dot for mj_jacDot
        A, Ad, g = np.empty((len(sites), m.nv)), np.empty((len(sites), m.nv)), np.empty(len(sites))
        jp = np.zeros((3, m.nv))
        for r, (sid, axis) in enumerate(sites):
            mujoco.mj_jacSite(m, d, jp, None, sid)
            A[r] = jp[axis]
            mujoco.mj_jacDot(m, d, jp, None, d.site_xpos[sid], m.site_bodyid[sid])
            Ad[r] = jp[axis]
            g[r] = d.site_xpos[sid][axis]
        return A, Ad, g

    def spring_gradient(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """V_q = -qfrc_spring, the gradient of the model's spring potential (position/velocity stages)."""
        q, v = self.check_state(q, v)
        d = self._scratch
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_fwdPosition(self.model, d)
        mujoco.mj_fwdVelocity(self.model, d)
        return -d.qfrc_spring.copy()

    # ------------------------------------------------------------------ velocity coordinates w = X v
    def to_x(self, v: np.ndarray) -> np.ndarray:
        """w = X v."""
        return v if self.identity else self.X @ v

    def from_x(self, w: np.ndarray) -> np.ndarray:
        """v = X^-1 w."""
        return w if self.identity else self.Xi @ w

    def force_to_x(self, f: np.ndarray) -> np.ndarray:
        """f_x = X^-T f (power invariant: f . v = f_x . w)."""
        return f if self.identity else self.Xi.T @ f

    def matrix_to_x(self, A: np.ndarray) -> np.ndarray:
        """X^-T A X^-1 for a symmetric form (M, Mdot)."""
        return A if self.identity else self.Xi.T @ A @ self.Xi

    def mass(self, q: np.ndarray) -> np.ndarray:
        """M_x(q) = X^-T M(q) X^-1 (q checked, :meth:`check_state`; ``_mass_x`` is the unchecked one)."""
        q, _ = self.check_state(q, None)
        return self._mass_x(q)

    def _mass_x(self, q: np.ndarray) -> np.ndarray:
        """:meth:`mass` unchecked (for callers whose state is checked already)."""
        return self.matrix_to_x(self._mass_at(q))

    def mass_dot(self, q: np.ndarray, v: np.ndarray, *, h: float = MDOT_STEP) -> np.ndarray:
        """Mdot_x along the motion with MuJoCo velocity v (:meth:`mass_matrix_dot`, ~1e-12)."""
        q, v = self.check_state(q, v)
        return self._mass_dot_x(q, v, h)

    def _mass_dot_x(self, q: np.ndarray, v: np.ndarray, h: float = MDOT_STEP) -> np.ndarray:
        """:meth:`mass_dot` unchecked (the right-hand sides' stages)."""
        return self.matrix_to_x(self._mass_dot(np.asarray(q, float), np.asarray(v, float), h))

    def check_tau(self, tau: npt.ArrayLike | None) -> np.ndarray | None:
        """A generalised force: None, or finite real of shape (nv,) (InputError naming ``tau`` otherwise)."""
        return None if tau is None else V.state(tau, "tau", self.nv)

    def evaluate(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray | None = None,
        *,
        need_mass: bool = False,
        need_cv: bool = False,
    ) -> dict[str, np.ndarray]:
        """MuJoCo quantities at (q, v) with applied generalised force ``tau`` (q coordinates).

        Returns a dict with ``f`` = X^-T (tau + passive + actuator - bias) (the right-hand side
        M_x w-dot = f), ``bias``, ``passive``, ``actuator`` (q coordinates), and ``M`` (x coordinates)
        when ``need_mass``, ``cv`` = X^-T (c(q, v) - c(q, 0)) when ``need_cv``. q, v and tau are checked
        (``_evaluate`` is the unchecked one, for the right-hand sides' stages).
        """
        q, v = self.check_state(q, v)
        return self._evaluate(q, v, self.check_tau(tau), need_mass=need_mass, need_cv=need_cv)

    def _evaluate(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray | None = None,
        *,
        need_mass: bool = False,
        need_cv: bool = False,
    ) -> dict[str, np.ndarray]:
        """:meth:`evaluate` unchecked (the right-hand sides' stages, whose states the loop checks)."""
        m, d = self.model, self.data
        d.qpos[:] = q
        d.qvel[:] = v
        d.qfrc_applied[:] = 0.0 if tau is None else tau
        mujoco.mj_fwdPosition(m, d)
        out: dict[str, np.ndarray] = {}
        if need_mass:
            M = np.empty((self.nv, self.nv))
            mujoco.mj_fullM(m, d, M)
            out["M"] = self.matrix_to_x(M)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_fwdActuation(m, d)
        bias, passive, act = d.qfrc_bias.copy(), d.qfrc_passive.copy(), d.qfrc_actuator.copy()
        f = d.qfrc_applied + passive + act - bias
        out.update(f=self.force_to_x(f), bias=bias, passive=passive, actuator=act)
        if need_cv:
            g = np.zeros(self.nv)
            d.qvel[:] = 0.0
            mujoco.mj_rne(m, d, 0, g)  # c(q, 0): gravity only
            d.qvel[:] = v
            out["cv"] = self.force_to_x(bias - g)
        d.qfrc_applied[:] = 0.0
        return out

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """MuJoCo's kinetic energy (``mj_energyVel``) at (q, v).

        Position and velocity stages on the scratch data, no ``mj_forward``: no control callback runs,
        so it is safe inside a controller and in the signal functions of :func:`eqv.sim.simulate`.
        """
        q, v = self.check_state(q, v)
        m, d = self.model, self._scratch
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_energyVel(m, d)
        return float(d.energy[1])

    def potential_energy(self, q: np.ndarray) -> float:
        """MuJoCo's potential energy (springs, gravity; ``mj_energyPos``) at q."""
        q, _ = self.check_state(q, None)
        m, d = self.model, self._scratch
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_fwdPosition(m, d)  # MuJoCo's own position stage (not a replay of its steps)
        mujoco.mj_energyPos(m, d)
        return float(d.energy[0])

    def subtree_angular_momentum(self, body: str | int, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Angular momentum of a body's subtree about the subtree's centre of mass, world frame (3,).

        ``mj_subtreeVel`` after the position and velocity kinematics on the scratch data (no
        ``mj_forward``: safe inside a controller and in signal functions). For the root body of a free
        floating system it is the inertial angular momentum about the system centre of mass.

        Parameters
        ----------
        body : str or int
            Body name or id.
        q, v : ndarray, (nq,), (nv,)

        Returns
        -------
        ndarray, (3,)
        """
        bid = (
            body
            if isinstance(body, (int, np.integer))
            else mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
        )
        if bid < 0 or bid >= self.model.nbody:
            raise InputError(f"unknown body {body!r}")
        q, v = self.check_state(q, v)
        m, d = self.model, self._scratch
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_fwdPosition(m, d)  # MuJoCo's own position and velocity stages (not a replay of their steps)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_subtreeVel(m, d)
        return d.subtree_angmom[bid].copy()

    def momentum_and_energy_rows(self, body: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`subtree_angular_momentum` of ``body`` and :meth:`kinetic_energy` at k states in one pass.

        For each row: ``mj_fwdPosition``, ``mj_fwdVelocity``, then ``mj_subtreeVel`` and ``mj_energyVel``
        on the scratch data (one position and velocity stage for both queries: the same numbers as the
        two queries, bit for bit), in one compiled call over the rows where :mod:`eqv.mjc` is usable (else
        the same calls through the Python API). Without the queries' checks: for the float states the loop
        produces.

        Parameters
        ----------
        body : int
            Body id (the subtree's root).
        q, v : ndarray, (k, nq), (k, nv)

        Returns
        -------
        H : ndarray, (k, 3)
            Angular momentum of the subtree about its centre of mass, world frame.
        T : ndarray, (k,)
            Kinetic energy.
        """
        m, d = self.model, self._scratch
        H, T = np.empty((len(q), 3)), np.empty(len(q))
        ctx = self.kernel_context()
        if ctx is not None:  # the same calls from compiled code (eqv.mjc), no Python per row
            qq, vv = np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(v, dtype=float)
            _momentum_energy_kernel(ctx, int(body), qq, vv, d.subtree_angmom, d.energy, H, T)
            return H, T
        for r in range(len(q)):
            d.qpos[:], d.qvel[:] = q[r], v[r]
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_fwdVelocity(m, d)
            mujoco.mj_subtreeVel(m, d)
            mujoco.mj_energyVel(m, d)
            H[r], T[r] = d.subtree_angmom[body], d.energy[1]
        return H, T

    def body_com_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions of the bodies' centres of mass (``xipos``, (nbody, 3)) at q (``mj_kinematics``)."""
        q, _ = self.check_state(q)
        d = self._scratch
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        return d.xipos.copy()

    # ------------------------------------------------------------------ positions on the manifold
    def integrate(self, q: np.ndarray, v: np.ndarray, h: float = 1.0) -> np.ndarray:
        """The position reached from q moving at qvel ``v`` for time ``h`` (``mj_integratePos``, on a copy)."""
        out = np.array(q, dtype=float)
        mujoco.mj_integratePos(self.model, out, np.asarray(v, dtype=float), float(h))
        return out

    def difference(self, q_to: np.ndarray, q_from: np.ndarray) -> np.ndarray:
        """The qvel that takes ``q_from`` to ``q_to`` in unit time (``mj_differentiatePos``): q_to - q_from
        for hinges and slides, the rotation vector of the relative rotation for ball and free joints."""
        out = np.zeros(self.nv)
        mujoco.mj_differentiatePos(self.model, out, 1.0, np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float))
        return out

    def normalize(self, q: np.ndarray) -> np.ndarray:
        """q with its ball/free quaternions normalised (on a copy)."""
        q = np.array(q, dtype=float)
        for a in self.quaternion_addresses:
            q[a : a + 4] /= np.linalg.norm(q[a : a + 4])
        return q

    def qdot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """d/dt qpos for qvel v: hinge/slide q-dot = v; quaternions 1/2 q (x) (0, omega_local)."""
        if self.nq == self.nv:
            return np.array(v, dtype=float)
        lin_q, lin_v, quat_q, quat_v = self._qdot_maps
        out = np.empty(self.nq)
        out[lin_q] = v[lin_v]
        if quat_q.size:
            Q = q[quat_q]  # (k, 4) scalar-first quaternions
            W = v[quat_v]  # (k, 3) body-frame rates
            a, b, c, e = Q[:, 0], Q[:, 1], Q[:, 2], Q[:, 3]
            x, y, z = W[:, 0], W[:, 1], W[:, 2]
            out[quat_q] = 0.5 * np.stack(
                [-b * x - c * y - e * z, a * x + c * z - e * y, a * y - b * z + e * x, a * z + b * y - c * x], axis=1
            )
        return out

    # ------------------------------------------------------------------ dissertation coordinates
    def to_theta(self, q: np.ndarray) -> np.ndarray:
        """Dissertation coordinates theta = T q (leading axes allowed; hinge/slide models only)."""
        self._require_linear_map()
        return V.finite_array(q, "q", last=self.nv) @ self.T.T

    def from_theta(self, theta: np.ndarray) -> np.ndarray:
        """MuJoCo coordinates q = T^-1 theta."""
        self._require_linear_map()
        return np.linalg.solve(self.T, V.finite_array(theta, "theta", last=self.nv).T).T

    def force_to_q(self, Q_theta: np.ndarray) -> np.ndarray:
        """Generalised forces in MuJoCo's coordinates, Q_q = T^T Q_theta (power is invariant)."""
        return V.finite_array(Q_theta, "Q_theta", last=self.T.shape[0]) @ self.T

    def force_to_theta(self, Q_q: np.ndarray) -> np.ndarray:
        """Generalised forces in theta coordinates, Q_theta = T^-T Q_q."""
        return np.linalg.solve(self.T.T, V.finite_array(Q_q, "Q_q", last=self.T.shape[1]).T).T

    def mass_matrix_theta(self, q: np.ndarray) -> np.ndarray:
        """M in theta coordinates, T^-T M_q T^-1."""
        Ti = np.linalg.inv(self.T)
        return Ti.T @ self.mass_matrix(q) @ Ti

    def _require_linear_map(self) -> None:
        if self.nq != self.nv or self.T.shape != (self.nv, self.nv):
            raise InputError("theta = T q needs a model with only hinge/slide joints and a square theta map")


def _quat_rate(qu: np.ndarray, w: np.ndarray) -> np.ndarray:
    """1/2 q (x) (0, w) for a scalar-first quaternion and a body-frame rate."""
    a, b, c, e = qu
    x, y, z = w
    return 0.5 * np.array([-b * x - c * y - e * z, a * x + c * z - e * y, a * y - b * z + e * x, a * z + b * y - c * x])


def _qdot_maps(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Index maps for :meth:`System.qdot`: (qpos, dof) of the linear coordinates (hinge, slide, free
    position), and (k, 4) qpos / (k, 3) dof indices of the quaternions and their body rates."""
    lin_q: list[int] = []
    lin_v: list[int] = []
    quat_q: list[list[int]] = []
    quat_v: list[list[int]] = []
    for j in range(model.njnt):
        qa, va, jt = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), model.jnt_type[j]
        if jt == _JNT.mjJNT_FREE:
            lin_q += [qa, qa + 1, qa + 2]
            lin_v += [va, va + 1, va + 2]
            quat_q.append([qa + 3, qa + 4, qa + 5, qa + 6])
            quat_v.append([va + 3, va + 4, va + 5])
        elif jt == _JNT.mjJNT_BALL:
            quat_q.append([qa, qa + 1, qa + 2, qa + 3])
            quat_v.append([va, va + 1, va + 2])
        else:
            lin_q.append(qa)
            lin_v.append(va)
    as_int = lambda x, w: np.array(x, dtype=int).reshape(-1, w) if w else np.array(x, dtype=int)  # noqa: E731
    return as_int(lin_q, 0), as_int(lin_v, 0), as_int(quat_q, 4), as_int(quat_v, 3)


def _quaternion_addresses(model: mujoco.MjModel) -> tuple[int, ...]:
    """qpos addresses of the ball/free joints' quaternions."""
    out = []
    for j in range(model.njnt):
        if model.jnt_type[j] == _JNT.mjJNT_FREE:
            out.append(int(model.jnt_qposadr[j]) + 3)
        elif model.jnt_type[j] == _JNT.mjJNT_BALL:
            out.append(int(model.jnt_qposadr[j]))
    return tuple(out)
