"""EQV equations of motion on MuJoCo's mass matrix and forces, the two baselines, and integrators.

The EQV form on MuJoCo's velocities
-----------------------------------
MuJoCo's equations are ``M(q) v-dot + c(q, v) = tau`` where v is ``qvel`` (for ball/free joints a
body-frame quasi-velocity, not q-dot) and ``tau`` collects passive, actuator and applied forces. They
are the momentum balance ``d/dt (M v) = Mdot v + tau - c`` with ``Mdot = dM(q(t))/dt`` along the motion
(positions advance by ``mj_integratePos``), which needs no coordinate partials at all. Optionally the
equations are written in other velocity coordinates ``w = T v`` with a constant invertible T (e.g. the
dissertation's absolute link angles, theta = T q): ``M_x = T^-T M T^-1``, forces ``f_x = T^-T f``.

With M_x = C^T S^2 C, eta = S C w (3.18), w = C^T S^-1 eta (3.21) and Cdot = -Omega C (3.31),
``M_x w = C^T S eta``; differentiating and multiplying by C (C C^T = I, C Cdot^T = Omega) gives

    eta-dot = S^-1 [ C (f_x + Mdot_x w) - Omega S eta - Sdot eta ]                      (3.37)

with f_x = T^-T (tau - c). For holonomic coordinates ``Mdot w - c_v = 1/2 w^T (dM/dx) w``, so this is
(3.37) exactly; for quasi-velocities (ball/free joints) ``c_v`` also carries MuJoCo's gyroscopic (Hamel)
terms, which is what makes it right there too. No inverse or solve of M appears: only C^T, 1/S and
the MuJoCo evaluations (kinematics, RNE, passive forces, M by ``mj_makeM``, Mdot by central
differences of M along v on the manifold, error ~1e-10). The generalised Coriolis term (3.71) is
``H = S^-1 (Omega S + Sdot) eta - S^-1 C (Mdot_x w - c_v,x)`` with ``c_v = c(q, v) - c(q, 0)``; it
is non-working, eta^T H = 0 (3.83), because w^T c_v = 1/2 w^T Mdot w (energy balance).

Baselines on the same M and bias (state (q, v)): "spectral inverse" (3.5.1 method 2)
``w-dot = C^T S^-2 C f_x`` with fresh ``eigh`` factors at every evaluation, and "brute force" (method 3)
``w-dot = LU-solve(M_x, f_x)``.

Integrators: :func:`rk4` (fixed step, positions on the manifold with ``mj_integratePos`` exactly as
MuJoCo's own RK4 combines stages) and :func:`integrate_ivp` (``scipy.integrate.solve_ivp``, positions
as a flat vector with quaternion rates q-dot = 1/2 q (0, omega), re-normalised at each evaluation).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable

import mujoco
import numpy as np
import scipy.linalg

from eqv import eigenfactors as ef
from eqv.system import MDOT_STEP, System
from eqv.errors import InputError, SimulationError

Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]

_JNT = mujoco.mjtJoint


class Mechanics:
    """MuJoCo's M, Mdot, bias and applied forces at (q, v), in velocity coordinates w = T v.

    Parameters
    ----------
    model : System, MjModel, MjSpec, str or path
        The system (a built-in name or MJCF path is loaded with ``params``).
    coords : {"q", "theta"} or ndarray (nv, nv)
        Velocity coordinates: MuJoCo's (identity), the model's declared theta map (absolute link
        angles, :func:`eqv.models.theta_map`), or any constant invertible matrix T.
    disable_constraints : bool
        Switch MuJoCo's constraint solver off (contacts, equalities, limits) on this model's copy:
        the EQV layer integrates the unconstrained dynamics; Pfaffian constraints are added by
        :mod:`eqv.constraints`.

    Notes
    -----
    Evaluations call ``mj_kinematics, mj_comPos, mj_tendon, mj_transmission, mj_makeM,
    mj_fwdVelocity, mj_fwdActuation`` on a private ``MjData``; ``mj_factorM`` is never called.
    Actuator activations (``act``) are held at their value in the private data (zero by default).
    """

    def __init__(self, model: Any, *, coords: str | np.ndarray = "q", disable_constraints: bool = False,
                 **params: Any) -> None:
        self.system = model if isinstance(model, System) else System(model, **params)
        self.model = self.system.model
        if disable_constraints:
            self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
        self.nq, self.nv = self.model.nq, self.model.nv
        if isinstance(coords, str):
            if coords == "q":
                T = np.eye(self.nv)
            elif coords == "theta":
                T = self.system.T
            else:
                raise InputError(f"coords must be 'q', 'theta' or an (nv, nv) matrix, got {coords!r}")
        else:
            T = np.asarray(coords, dtype=float)
        if T.shape != (self.nv, self.nv) or not np.all(np.isfinite(T)):
            raise InputError(f"the coordinate map T must be a finite ({self.nv}, {self.nv}) matrix, got shape {T.shape}")
        if np.linalg.cond(T) > 1e12:
            raise InputError("the coordinate map T must be invertible")
        self.T = T
        self.Ti = np.linalg.inv(T)  # constant: computed once, not a mass-matrix inverse
        self.identity = bool(np.array_equal(T, np.eye(self.nv)))
        self.data = mujoco.MjData(self.model)
        self._Mbuf = np.zeros((self.nv, self.nv))
        self._qm = np.zeros(self.nq)
        self._quat = _quaternion_slices(self.model)

    # ------------------------------------------------------------------ coordinate maps
    def to_x(self, v: np.ndarray) -> np.ndarray:
        """w = T v."""
        return v if self.identity else self.T @ v

    def from_x(self, w: np.ndarray) -> np.ndarray:
        """v = T^-1 w."""
        return w if self.identity else self.Ti @ w

    def force_to_x(self, f: np.ndarray) -> np.ndarray:
        """f_x = T^-T f (power invariant: f . v = f_x . w)."""
        return f if self.identity else self.Ti.T @ f

    def matrix_to_x(self, A: np.ndarray) -> np.ndarray:
        """T^-T A T^-1 for a symmetric form (M, Mdot)."""
        return A if self.identity else self.Ti.T @ A @ self.Ti

    # ------------------------------------------------------------------ MuJoCo evaluations
    def check(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.system.check_state(q, v)  # shapes and finiteness

    def _mass_at(self, q: np.ndarray) -> np.ndarray:
        return self.system._mass_at(q)

    def mass(self, q: np.ndarray) -> np.ndarray:
        """M_x(q)."""
        return self.matrix_to_x(self._mass_at(q))

    def mass_dot(self, q: np.ndarray, v: np.ndarray, *, h: float = MDOT_STEP) -> np.ndarray:
        """Mdot_x along the motion with MuJoCo velocity v (:meth:`System.mass_matrix_dot`, ~1e-12)."""
        return self.matrix_to_x(self.system._mass_dot(np.asarray(q, float), np.asarray(v, float), h))

    def evaluate(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray | None = None, *,
                 need_mass: bool = False, need_cv: bool = False) -> dict[str, np.ndarray]:
        """MuJoCo quantities at (q, v) with applied generalised force ``tau`` (q coordinates).

        Returns a dict with ``f`` = T^-T (tau + passive + actuator - bias) (the right-hand side
        M_x w-dot = f), ``bias``, ``passive``, ``actuator`` (q coordinates), and ``M`` (x coordinates)
        when ``need_mass``, ``cv`` = T^-T (c(q, v) - c(q, 0)) when ``need_cv``.
        """
        m, d = self.model, self.data
        d.qpos[:] = q
        d.qvel[:] = v
        d.qfrc_applied[:] = 0.0 if tau is None else tau
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_tendon(m, d)
        mujoco.mj_transmission(m, d)
        out: dict[str, np.ndarray] = {}
        if need_mass:
            mujoco.mj_makeM(m, d)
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
        """MuJoCo's kinetic energy (``mj_energyVel``), for checks."""
        m, d = self.model, self.data
        d.qpos[:] = q
        d.qvel[:] = v
        mujoco.mj_forward(m, d)
        mujoco.mj_energyVel(m, d)
        return float(d.energy[1])

    def potential_energy(self, q: np.ndarray) -> float:
        """MuJoCo's potential energy (springs, gravity; ``mj_energyPos``)."""
        m, d = self.model, self.data
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_tendon(m, d)
        mujoco.mj_energyPos(m, d)
        return float(d.energy[0])

    def normalize(self, q: np.ndarray) -> np.ndarray:
        """q with its ball/free quaternions normalised (in place on a copy)."""
        q = np.array(q, dtype=float)
        for a in self._quat:
            q[a:a + 4] /= np.linalg.norm(q[a:a + 4])
        return q

    def qdot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """d/dt qpos for qvel v: hinge/slide q-dot = v; quaternions 1/2 q (0, omega_local)."""
        m = self.model
        if self.nq == self.nv:
            return np.array(v, dtype=float)
        out = np.zeros(self.nq)
        for j in range(m.njnt):
            qa, va, jt = m.jnt_qposadr[j], m.jnt_dofadr[j], m.jnt_type[j]
            if jt == _JNT.mjJNT_FREE:
                out[qa:qa + 3] = v[va:va + 3]
                out[qa + 3:qa + 7] = _quat_rate(q[qa + 3:qa + 7], v[va + 3:va + 6])
            elif jt == _JNT.mjJNT_BALL:
                out[qa:qa + 4] = _quat_rate(q[qa:qa + 4], v[va:va + 3])
            else:
                out[qa] = v[va]
        return out


def _quat_rate(qu: np.ndarray, w: np.ndarray) -> np.ndarray:
    """1/2 q (x) (0, w) for a scalar-first quaternion and a body-frame rate."""
    a, b, c, e = qu
    x, y, z = w
    return 0.5 * np.array([-b * x - c * y - e * z, a * x + c * z - e * y, a * y - b * z + e * x, a * z + b * y - c * x])


def _quaternion_slices(model: mujoco.MjModel) -> list[int]:
    out = []
    for j in range(model.njnt):
        if model.jnt_type[j] == _JNT.mjJNT_FREE:
            out.append(int(model.jnt_qposadr[j]) + 3)
        elif model.jnt_type[j] == _JNT.mjJNT_BALL:
            out.append(int(model.jnt_qposadr[j]))
    return out


# ----------------------------------------------------------------------------- EQV right-hand side
@dataclass(frozen=True)
class EQVRates:
    """Everything the EQV right-hand side computes at one state (x coordinates unless noted)."""

    v: np.ndarray          # MuJoCo velocity (q coordinates), the position rate
    w: np.ndarray          # x-velocity C^T S^-1 eta (3.21)
    eta_dot: np.ndarray    # (3.37)
    C_dot: np.ndarray      # (3.31)
    S_dot: np.ndarray      # (3.36)
    omega: np.ndarray      # (3.33)
    mu: np.ndarray         # (3.32)
    f: np.ndarray          # generalised force f_x = T^-T (tau - c)
    Mdot: np.ndarray       # Mdot_x
    near_equal: bool       # the (3.33) near-equal branch was used

    def acceleration(self, factors: ef.Eigenfactors, eta: np.ndarray) -> np.ndarray:
        """w-dot implied by the EQV rates: d/dt (C^T S^-1 eta) = Cdot^T S^-1 eta - C^T S^-2 Sdot eta + C^T S^-1 eta-dot."""
        S = factors.S
        return self.C_dot.T @ (eta / S) + factors.C.T @ ((self.eta_dot - self.S_dot * eta / S) / S)


def _core_py(C: np.ndarray, S: np.ndarray, Md: np.ndarray, f: np.ndarray, eta: np.ndarray, eps: float,
             fallback: np.ndarray, has_fallback: bool):
    """Fused (3.21), (3.31)-(3.37): returns (w, eta_dot, C_dot, S_dot, Omega, mu, near_equal)."""
    n = S.shape[0]
    w = np.zeros(n)
    for i in range(n):  # (3.21)
        a = eta[i] / S[i]
        for k in range(n):
            w[k] += C[i, k] * a
    MC = np.zeros((n, n))  # Md C^T
    for k in range(n):
        for j in range(n):
            acc = 0.0
            for l in range(n):
                acc += Md[k, l] * C[j, l]
            MC[k, j] = acc
    mu = np.zeros((n, n))  # (3.32) C Md C^T
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += C[i, k] * MC[k, j]
            mu[i, j] = acc
            mu[j, i] = acc
    lmax = 0.0
    for i in range(n):
        if S[i] * S[i] > lmax:
            lmax = S[i] * S[i]
    Om = np.zeros((n, n))
    near = False
    for i in range(n):  # (3.33)
        for j in range(i + 1, n):
            gap = S[j] * S[j] - S[i] * S[i]
            if abs(gap) < eps * lmax:
                near = True
                o = 0.5 * (fallback[i, j] - fallback[j, i]) if has_fallback else 0.0
            else:
                o = mu[i, j] / gap
            Om[i, j] = o
            Om[j, i] = -o
    Sd = np.zeros(n)
    for i in range(n):  # (3.36)
        Sd[i] = 0.5 * mu[i, i] / S[i]
    g = f + Md @ w
    Se = S * eta
    eta_dot = np.zeros(n)
    for i in range(n):  # (3.37)
        acc = 0.0
        for k in range(n):
            acc += C[i, k] * g[k] - Om[i, k] * Se[k]
        eta_dot[i] = (acc - Sd[i] * eta[i]) / S[i]
    Cd = -Om @ C  # (3.31)
    return w, eta_dot, Cd, Sd, Om, mu, near


try:
    import numba as _numba

    _core = _numba.njit(cache=True, nogil=True)(_core_py)
except ImportError:  # pragma: no cover
    _core = _core_py


def eqv_rates(mech: Mechanics, q: np.ndarray, eta: np.ndarray, factors: ef.Eigenfactors,
              tau: np.ndarray | None = None, *, eps: float = ef.OMEGA_EPS,
              fallback: np.ndarray | None = None) -> EQVRates:
    """The EQV right-hand side (3.21), (3.31)-(3.37) at (q, eta, C, S) with applied force tau (q coordinates).

    The algebra after the MuJoCo evaluations is one compiled kernel (numba); the tests check it
    against the numpy functions of :mod:`eqv.eigenfactors`.
    """
    C, S = factors.C, factors.S
    eta = np.ascontiguousarray(eta, dtype=float)
    w0 = (eta / S) @ C
    v = mech.from_x(w0)
    Md = mech.mass_dot(q, v)
    f = mech.evaluate(q, v, tau)["f"]
    w, eta_dot, Cd, Sd, Om, mu, near = _core(np.ascontiguousarray(C), np.ascontiguousarray(S), Md, f, eta,
                                             float(eps), np.zeros((S.size, S.size)) if fallback is None
                                             else np.ascontiguousarray(fallback, dtype=float),
                                             fallback is not None)
    return EQVRates(v=v, w=w, eta_dot=eta_dot, C_dot=Cd, S_dot=Sd, omega=Om, mu=mu, f=f, Mdot=Md, near_equal=bool(near))


def eqv_rates_reference(mech: Mechanics, q: np.ndarray, eta: np.ndarray, factors: ef.Eigenfactors,
                        tau: np.ndarray | None = None, *, eps: float = ef.OMEGA_EPS,
                        fallback: np.ndarray | None = None) -> EQVRates:
    """Same as :func:`eqv_rates` with the plain numpy functions of :mod:`eqv.eigenfactors` (for tests)."""
    w = ef.velocity_from_eqv(factors, eta)  # (3.21)
    v = mech.from_x(w)
    Md = mech.mass_dot(q, v)
    f = mech.evaluate(q, v, tau)["f"]
    mu = ef.mu_matrix(factors, Md)  # (3.32)
    mask = ef.near_equal(factors, eps=eps)
    Om = ef.omega_matrix(factors, mu, eps=eps, fallback=fallback)  # (3.33)
    Sd = ef.sdot(factors, mu)  # (3.36)
    S = factors.S
    eta_dot = (factors.C @ (f + Md @ w) - Om @ (S * eta) - Sd * eta) / S  # (3.37)
    return EQVRates(v=v, w=w, eta_dot=eta_dot, C_dot=ef.cdot(factors, Om), S_dot=Sd, omega=Om, mu=mu, f=f,
                    Mdot=Md, near_equal=bool(mask.any()))


def coriolis_H(mech: Mechanics, q: np.ndarray, eta: np.ndarray, factors: ef.Eigenfactors, *,
               eps: float = ef.OMEGA_EPS, terms: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Generalised Coriolis term H(x, eta) of (3.70)-(3.71): eta-dot = -H + eps_force.

    ``H = S^-1 (Omega S + Sdot) eta - S^-1 C (Mdot_x w - c_v,x)``, c_v the velocity part of MuJoCo's bias
    (for holonomic coordinates Mdot w - c_v = 1/2 w^T dM/dx w, as printed). Non-working: eta^T H = 0 (3.83).
    With ``terms=True`` also returns the three terms' norms (to judge eta^T H against the size of what
    cancels in H, which can be far larger than |H|).
    """
    w = ef.velocity_from_eqv(factors, eta)
    v = mech.from_x(w)
    Md = mech.mass_dot(q, v)
    cv = mech.evaluate(q, v, None, need_cv=True)["cv"]
    mu = ef.mu_matrix(factors, Md)
    Om = ef.omega_matrix(factors, mu, eps=eps)
    S = factors.S
    parts = (Om @ (S * eta) / S, ef.sdot(factors, mu) * eta / S, -factors.C @ (Md @ w - cv) / S)
    H = parts[0] + parts[1] + parts[2]  # (3.71)
    if terms:
        return H, np.array([np.linalg.norm(p) for p in parts])
    return H


def generalized_force_eqv(mech: Mechanics, q: np.ndarray, eta: np.ndarray, factors: ef.Eigenfactors,
                          tau: np.ndarray | None = None) -> np.ndarray:
    """Forcing term (3.72): S^-1 C (tau + passive + actuator - gravity), x coordinates."""
    v = mech.from_x(ef.velocity_from_eqv(factors, eta))
    e = mech.evaluate(q, v, tau, need_cv=True)
    return factors.C @ (e["f"] + e["cv"]) / factors.S  # (3.72)


# ----------------------------------------------------------------------------- state packing
class EQVState:
    """Packing of the EQV state (q, eta, C, S) into (q, y) with y = [eta, C.ravel(), S]."""

    def __init__(self, n: int) -> None:
        self.n = n

    def pack(self, eta: np.ndarray, factors: ef.Eigenfactors) -> np.ndarray:
        return np.concatenate([eta, factors.C.ravel(), factors.S])

    def unpack(self, y: np.ndarray) -> tuple[np.ndarray, ef.Eigenfactors]:
        n = self.n
        eta = y[:n]
        C = y[n:n + n * n].reshape(n, n)
        S = y[n + n * n:]
        if not (np.all(np.isfinite(y)) and np.all(S > 0)):
            raise SimulationError("EQV state became non-finite or lost positive S")
        return eta, ef.Eigenfactors(C=C, S=S, lam=S * S, sweeps=0)


class EQVModel:
    """EQV equations of motion of a MuJoCo model: state (q, eta, C, S), right-hand side, helpers.

    Parameters
    ----------
    mech : Mechanics
        The MuJoCo terms and velocity coordinates.
    controller : callable (t, q, v) -> tau, optional
        Applied generalised force in MuJoCo's q coordinates.
    eps : float
        Near-equal eigenvalue threshold of (3.33), relative to the largest eigenvalue.
    resweep : bool
        After a step that used the near-equal branch, replace (C, S) by a warm Jacobi sweep of
        M(q) from the integrated C and recompute eta so that v is unchanged (3.33 text).
    """

    def __init__(self, mech: Mechanics, controller: Controller | None = None, *, eps: float = ef.OMEGA_EPS,
                 resweep: bool = True) -> None:
        self.mech = mech
        self.controller = controller
        self.eps = float(eps)
        self.resweep = resweep
        self.layout = EQVState(mech.nv)
        self.branch_steps = 0
        self.resweeps = 0
        self._hist: list[tuple[float, np.ndarray]] = []
        self._branch_in_step = False

    def initial(self, q: np.ndarray, v: np.ndarray, previous: ef.Eigenfactors | None = None) -> np.ndarray:
        """y0 from (q, v): factors of M_x(q) (eigh, or warm from ``previous``) and eta = S C w."""
        q, v = self.mech.check(q, v)
        F = ef.eigenfactors(self.mech.mass(q), previous)
        return self.layout.pack(ef.eqv_velocity(F, self.mech.to_x(v)), F)

    def velocity(self, y: np.ndarray) -> np.ndarray:
        eta, F = self.layout.unpack(y)
        return self.mech.from_x(ef.velocity_from_eqv(F, eta))

    def tau(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        return None if self.controller is None else np.asarray(self.controller(t, q, v), dtype=float)

    def _fallback(self, t: float) -> np.ndarray | None:
        if not self._hist:
            return None
        if len(self._hist) == 1:
            return self._hist[-1][1]
        (t0, O0), (t1, O1) = self._hist[-2], self._hist[-1]
        if t1 == t0:
            return O1
        return O1 + (O1 - O0) / (t1 - t0) * (t - t1)  # (3.33) linear extrapolation from t1

    def rates(self, t: float, q: np.ndarray, y: np.ndarray, *, accepted: bool = False) -> EQVRates:
        eta, F = self.layout.unpack(y)
        v = self.mech.from_x(ef.velocity_from_eqv(F, eta))
        r = eqv_rates(self.mech, q, eta, F, self.tau(t, q, v), eps=self.eps, fallback=self._fallback(t))
        if r.near_equal:
            self._branch_in_step = True
        if accepted:
            self._hist = (self._hist + [(t, r.omega)])[-2:]
        return r

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(v, y-dot) for :func:`rk4`."""
        r = self.rates(t, q, y, accepted=stage == 0)
        return r.v, np.concatenate([r.eta_dot, r.C_dot.ravel(), r.S_dot])

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Hook after an accepted step: Jacobi re-sweep when the near-equal branch was used."""
        used, self._branch_in_step = self._branch_in_step, False
        if not (used and self.resweep):
            return y
        self.branch_steps += 1
        eta, F = self.layout.unpack(y)
        w = ef.velocity_from_eqv(F, eta)
        G = ef.eigenfactors(self.mech.mass(q), F)
        self.resweeps += 1
        return self.layout.pack(ef.eqv_velocity(G, w), G)

    # energies
    def kinetic(self, y: np.ndarray) -> float:
        """1/2 eta^T eta."""
        eta = y[: self.mech.nv]
        return 0.5 * float(eta @ eta)


class BaselineModel:
    """(q, v) dynamics with w-dot from the spectral inverse (method 2) or LU (method 3) of M_x."""

    METHODS = ("spectral", "lu")

    def __init__(self, mech: Mechanics, method: str, controller: Controller | None = None) -> None:
        if method not in self.METHODS:
            raise InputError(f"method must be one of {self.METHODS}, got {method!r}")
        self.mech, self.method, self.controller = mech, method, controller

    def initial(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        q, v = self.mech.check(q, v)
        return np.array(v, dtype=float)

    def velocity(self, y: np.ndarray) -> np.ndarray:
        return y

    def acceleration(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        tau = None if self.controller is None else np.asarray(self.controller(t, q, v), dtype=float)
        e = self.mech.evaluate(q, v, tau, need_mass=True)
        M, f = e["M"], e["f"]
        if self.method == "spectral":
            lam, E = np.linalg.eigh(M)  # C = E^T
            if lam.min() <= 0:
                raise InputError(f"M is not positive definite (smallest eigenvalue {lam.min():.3g})")
            wdot = E @ ((E.T @ f) / lam)  # C^T S^-2 C f
        else:
            wdot = scipy.linalg.lu_solve(scipy.linalg.lu_factor(M), f)
        return self.mech.from_x(wdot)

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        return y, self.acceleration(t, q, y)

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        return y

    def kinetic(self, y: np.ndarray, q: np.ndarray) -> float:
        w = self.mech.to_x(y)
        return 0.5 * float(w @ self.mech.mass(q) @ w)


# ----------------------------------------------------------------------------- integrators
@dataclass(frozen=True)
class Solution:
    """Integrated states at the recorded times."""

    t: np.ndarray
    q: np.ndarray
    y: np.ndarray
    nfev: int
    steps: int


def rk4(model: Any, q0: np.ndarray, y0: np.ndarray, *, dt: float, t_final: float, record_every: int = 1,
        t0: float = 0.0) -> Solution:
    """Fixed-step RK4 of ``model.rhs(t, q, y, stage) -> (v, ydot)``.

    Hinge/slide models: stage positions ``mj_integratePos(q0, sum a_ij v_j, h)`` (= q0 + sum a_ij v_j h).
    Models with quaternions: classical RK4 on [qpos, y] with q-dot = 1/2 q (0, omega) and normalisation
    (:func:`_rk4_flat`). ``model.after_step`` may modify y after each step.
    """
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(t_final) and t_final > 0):
        raise InputError(f"dt and t_final must be positive, got dt={dt!r}, t_final={t_final!r}")
    if record_every < 1:
        raise InputError("record_every must be a positive integer")
    mech = model.mech
    m = mech.model
    if mech._quat:
        return _rk4_flat(model, q0, y0, dt=dt, t_final=t_final, record_every=record_every, t0=t0)
    n = int(round(t_final / dt))
    q = np.array(q0, dtype=float)
    y = np.array(y0, dtype=float)
    ts, qs, ys = [t0], [q.copy()], [y.copy()]
    qs_ = np.empty_like(q)
    nfev = 0
    for k in range(n):
        t = t0 + k * dt
        v1, k1 = model.rhs(t, q, y, 0)
        qs_[:] = q
        mujoco.mj_integratePos(m, qs_, v1, dt / 2)
        v2, k2 = model.rhs(t + dt / 2, qs_, y + dt / 2 * k1, 1)
        qs_[:] = q
        mujoco.mj_integratePos(m, qs_, v2, dt / 2)
        v3, k3 = model.rhs(t + dt / 2, qs_, y + dt / 2 * k2, 2)
        qs_[:] = q
        mujoco.mj_integratePos(m, qs_, v3, dt)
        v4, k4 = model.rhs(t + dt, qs_, y + dt * k3, 3)
        nfev += 4
        mujoco.mj_integratePos(m, q, (v1 + 2 * v2 + 2 * v3 + v4) / 6.0, dt)
        y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(y))):
            raise SimulationError(f"the state became non-finite at t = {t + dt:.6g}")
        y = model.after_step(t + dt, q, y)
        if (k + 1) % record_every == 0 or k + 1 == n:
            ts.append(t0 + (k + 1) * dt)
            qs.append(q.copy())
            ys.append(y.copy())
    return Solution(np.array(ts), np.array(qs), np.array(ys), nfev, n)


def _rk4_flat(model: Any, q0: np.ndarray, y0: np.ndarray, *, dt: float, t_final: float, record_every: int,
              t0: float) -> Solution:
    """RK4 on [qpos, y] with quaternion rates 1/2 q (0, omega), quaternions normalised after each step.

    Used when the model has ball/free joints: stepping quaternions with ``mj_integratePos`` of combined
    body-frame stage velocities was measured to be only 2nd order (3.9e-6 -> 9.7e-7 on halving dt).
    """
    mech = model.mech
    nq = mech.nq

    def f(t: float, z: np.ndarray, stage: int) -> np.ndarray:
        q = mech.normalize(z[:nq])
        v, yd = model.rhs(t, q, z[nq:], stage)
        return np.concatenate([mech.qdot(q, v), yd])

    n = int(round(t_final / dt))
    z = np.concatenate([q0, y0]).astype(float)
    ts, qs, ys = [t0], [np.array(q0, dtype=float)], [np.array(y0, dtype=float)]
    for k in range(n):
        t = t0 + k * dt
        k1 = f(t, z, 0)
        k2 = f(t + dt / 2, z + dt / 2 * k1, 1)
        k3 = f(t + dt / 2, z + dt / 2 * k2, 2)
        k4 = f(t + dt, z + dt * k3, 3)
        z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not np.all(np.isfinite(z)):
            raise SimulationError(f"the state became non-finite at t = {t + dt:.6g}")
        z[:nq] = mech.normalize(z[:nq])
        z[nq:] = model.after_step(t + dt, z[:nq], z[nq:])
        if (k + 1) % record_every == 0 or k + 1 == n:
            ts.append(t0 + (k + 1) * dt)
            qs.append(z[:nq].copy())
            ys.append(z[nq:].copy())
    return Solution(np.array(ts), np.array(qs), np.array(ys), 4 * n, n)


def integrate_ivp(model: Any, q0: np.ndarray, y0: np.ndarray, *, t_final: float, rtol: float = 1e-10,
                  atol: float = 1e-12, method: str = "DOP853", t_eval: np.ndarray | None = None,
                  max_step: float = np.inf) -> Solution:
    """Variable-step integration with ``scipy.integrate.solve_ivp`` of the state [q, y].

    Quaternions are integrated as 4-vectors (q-dot = 1/2 q (0, omega)) and normalised inside each
    evaluation. The (3.33) extrapolation needs accepted steps, which solve_ivp does not expose: near-equal
    pairs get Omega_ij = 0 here.
    """
    from scipy.integrate import solve_ivp

    mech = model.mech
    nq = mech.nq

    def f(t: float, z: np.ndarray) -> np.ndarray:
        q = mech.normalize(z[:nq]) if mech._quat else z[:nq]
        v, yd = model.rhs(t, q, z[nq:], -1)
        return np.concatenate([mech.qdot(q, v), yd])

    z0 = np.concatenate([q0, y0])
    sol = solve_ivp(f, (0.0, t_final), z0, method=method, rtol=rtol, atol=atol, t_eval=t_eval, max_step=max_step)
    if sol.status < 0:
        raise SimulationError(f"solve_ivp failed: {sol.message}")
    Z = sol.y.T
    return Solution(sol.t, np.array([mech.normalize(z[:nq]) for z in Z]), Z[:, nq:], int(sol.nfev), int(sol.t.size))


# ----------------------------------------------------------------------------- MuJoCo reference
def mujoco_rk4(mech: Mechanics, q0: np.ndarray, v0: np.ndarray, *, dt: float, t_final: float,
               controller: Controller | None = None, record_every: int = 1) -> Solution:
    """MuJoCo's own RK4 (``mj_step``) from (q0, v0) on a copy of the data, for comparisons.

    The controller (if any) is applied at each RK4 stage through ``mjcb_control``.
    """
    m = mech.model
    d = mujoco.MjData(m)
    old_dt, old_int = m.opt.timestep, m.opt.integrator
    m.opt.timestep, m.opt.integrator = dt, mujoco.mjtIntegrator.mjINT_RK4
    d.qpos[:], d.qvel[:] = q0, v0
    prev = mujoco.get_mjcb_control()

    def cb(mm: mujoco.MjModel, dd: mujoco.MjData) -> None:
        dd.qfrc_applied[:] = controller(dd.time, dd.qpos.copy(), dd.qvel.copy())

    n = int(round(t_final / dt))
    ts, qs, vs = [0.0], [d.qpos.copy()], [d.qvel.copy()]
    try:
        mujoco.set_mjcb_control(cb if controller is not None else None)
        for k in range(n):
            mujoco.mj_step(m, d)
            if (k + 1) % record_every == 0 or k + 1 == n:
                ts.append((k + 1) * dt)
                qs.append(d.qpos.copy())
                vs.append(d.qvel.copy())
    finally:
        mujoco.set_mjcb_control(prev)
        m.opt.timestep, m.opt.integrator = old_dt, old_int
    return Solution(np.array(ts), np.array(qs), np.array(vs), 4 * n, n)
