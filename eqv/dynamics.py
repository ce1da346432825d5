"""EQV equations of motion on MuJoCo's mass matrix and forces, and the two baselines.

The EQV form on MuJoCo's velocities
-----------------------------------
MuJoCo's equations are ``M(q) v-dot + c(q, v) = tau`` where v is ``qvel`` (for ball/free joints a
body-frame quasi-velocity, not q-dot) and ``tau`` collects passive, actuator and applied forces. They
are the momentum balance ``d/dt (M v) = Mdot v + tau - c`` with ``Mdot = dM(q(t))/dt`` along the motion
(positions advance by ``mj_integratePos``), which needs no coordinate partials at all. Optionally the
equations are written in other velocity coordinates ``w = X v`` with a constant invertible X (e.g. the
dissertation's absolute link angles, theta = T q): ``M_x = X^-T M X^-1``, forces ``f_x = X^-T f``
(:class:`eqv.system.System` with ``coords``).

With M_x = C^T S^2 C, eta = S C w (3.18), w = C^T S^-1 eta (3.21) and Cdot = -Omega C (3.31),
``M_x w = C^T S eta``; differentiating and multiplying by C (C C^T = I, C Cdot^T = Omega) gives

    eta-dot = S^-1 [ C (f_x + Mdot_x w) - Omega S eta - Sdot eta ]                      (3.37)

with f_x = X^-T (tau - c). For holonomic coordinates ``Mdot w - c_v = 1/2 w^T (dM/dx) w``, so this is
(3.37) exactly; for quasi-velocities (ball/free joints) ``c_v`` also carries MuJoCo's gyroscopic (Hamel)
terms, which is what makes it right there too. No inverse or solve of M appears: only C^T, 1/S and
the MuJoCo evaluations (kinematics, RNE, passive forces, M by ``mj_makeM``, Mdot by central
differences of M along v on the manifold, error ~1e-10). The generalised Coriolis term (3.71) is
``H = S^-1 (Omega S + Sdot) eta - S^-1 C (Mdot_x w - c_v,x)`` with ``c_v = c(q, v) - c(q, 0)``; it
is non-working, eta^T H = 0 (3.83), because w^T c_v = 1/2 w^T Mdot w (energy balance).

Baselines on the same M and bias (state (q, v)): "spectral inverse" (3.5.1 method 2)
``w-dot = C^T S^-2 C f_x`` with fresh ``eigh`` factors at every evaluation, and "brute force" (method 3)
``w-dot = LU-solve(M_x, f_x)``.

Input checking: the public functions (:func:`eqv_rates`, :func:`eqv_rates_reference`,
:func:`coriolis_H`, :func:`generalized_force_eqv`) and the models' ``initial`` refuse a wrong shape, a
nan or inf entry or complex input in q, eta, tau, fallback or the factors (:class:`~eqv.errors.InputError`
naming the argument) instead of returning nan. The models' stage functions (``rhs``, ``rates``) take
the unchecked paths (``_eqv_rates``, ``System._evaluate``): their states are checked by the integrator
(:meth:`EQVState.unpack`, the loop's finiteness check), which reports a blow-up as a SimulationError.

The models here are :class:`eqv.sim.ODEModel` s: :func:`eqv.sim.simulate` integrates them (fixed-step
RK4 on the configuration manifold, or ``solve_ivp``), with the same recorder and sinks as MuJoCo runs.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import mujoco
import numpy as np
import scipy.linalg

from eqv import eigenfactors as ef
from eqv import validate as V
from eqv.errors import InputError, SimulationError
from eqv.system import MDOT_STEP, System, _forces_kernel, _mass_dot_kernel, _unpack_context

Controller = Callable[[float, np.ndarray, np.ndarray], np.ndarray]

_JNT = mujoco.mjtJoint


# ----------------------------------------------------------------------------- EQV right-hand side
class EQVRates(NamedTuple):
    """Everything the EQV right-hand side computes at one state (x coordinates unless noted); immutable
    (a named tuple: built in a third of a frozen dataclass's time, on the right-hand side's hot path)."""

    v: np.ndarray  # MuJoCo velocity (q coordinates), the position rate
    w: np.ndarray  # x-velocity C^T S^-1 eta (3.21)
    eta_dot: np.ndarray  # (3.37)
    C_dot: np.ndarray  # (3.31)
    S_dot: np.ndarray  # (3.36)
    omega: np.ndarray  # (3.33)
    mu: np.ndarray  # (3.32)
    f: np.ndarray  # generalised force f_x = T^-T (tau - c)
    Mdot: np.ndarray  # Mdot_x
    near_equal: bool  # the (3.33) near-equal branch was used

    def acceleration(self, factors: ef.Eigenfactors, eta: np.ndarray) -> np.ndarray:
        """w-dot implied by the EQV rates: d/dt (C^T S^-1 eta) = Cdot^T S^-1 eta - C^T S^-2 Sdot eta + C^T S^-1 eta-dot."""
        S = factors.S
        return self.C_dot.T @ (eta / S) + factors.C.T @ ((self.eta_dot - self.S_dot * eta / S) / S)


#: Above this size the EQV kernel forms mu = C Mdot C^T (3.32) by BLAS products instead of loops (the
#: studies' models, n <= 6, keep the loops and their round-off).
BLAS_ABOVE_N = 16


def _core_py(
    C: np.ndarray,
    S: np.ndarray,
    Md: np.ndarray,
    f: np.ndarray,
    eta: np.ndarray,
    eps: float,
    fallback: np.ndarray,
    has_fallback: bool,
):
    """Fused (3.21), (3.31)-(3.37): returns (w, eta_dot, C_dot, S_dot, Omega, mu, near_equal)."""
    n = S.shape[0]
    w = np.zeros(n)
    for i in range(n):  # (3.21)
        a = eta[i] / S[i]
        for k in range(n):
            w[k] += C[i, k] * a
    if n > BLAS_ABOVE_N:  # two BLAS products (the loops cost ~10x more at n = 64)
        mu = np.dot(C, np.dot(Md, C.T))  # (3.32) C Md C^T
        mu = 0.5 * (mu + mu.T)
    else:
        mu = ef._congruence(C, Md)  # (3.32) C Md C^T
    Om = np.zeros((n, n))
    near = False
    for i in range(n):  # (3.33)
        for j in range(i + 1, n):
            gap = S[j] * S[j] - S[i] * S[i]
            if abs(gap) < eps * max(S[i] * S[i], S[j] * S[j]):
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


def _terms_py(
    ctx: Any, q: np.ndarray, eta: np.ndarray, C: np.ndarray, S: np.ndarray, tau: np.ndarray, Xi: np.ndarray,
    ident: bool, hdot: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The MuJoCo terms of the EQV right-hand side at (q, eta, C, S), compiled (System.kernel_context):
    v = X^-1 C^T S^-1 eta (3.21), Mdot_x (System.mass_dot: mj_fwdPosition, mj_fullM per M) and f_x
    (System.evaluate(q, v, tau)["f"]: mj_fwdPosition, mj_fwdVelocity, mj_fwdActuation), with numpy's
    products (np.dot: the same BLAS routines), so the Python path's to round-off (the same bits where
    numba's BLAS, scipy's OpenBLAS, rounds as numpy's)."""
    m, d, s, dv, sv, fns = _unpack_context(ctx)
    n = S.shape[0]
    v = np.dot(eta / S, C)  # (3.21)
    if not ident:
        v = np.dot(Xi, v)
    Md = np.zeros((n, n))
    speed = np.sqrt(np.dot(v, v))
    if speed != 0.0:
        _mass_dot_kernel(m, s, sv[0], q, v / speed, speed, hdot, np.empty(q.shape[0]), Md, fns)
    f = np.empty(n)
    _forces_kernel(m, d, dv, fns, q, v, tau, np.bool_(False), Md, f)  # (not a literal: one compile)
    if not ident:
        Md = np.dot(np.dot(Xi.T, Md), Xi)
        f = np.dot(Xi.T, f)
    return v, Md, f


def _rates_py(
    ctx: Any, q: np.ndarray, eta: np.ndarray, C: np.ndarray, S: np.ndarray, tau: np.ndarray, Xi: np.ndarray,
    ident: bool, hdot: float, eps: float, fallback: np.ndarray, has_fallback: bool,
):  # fmt: skip
    """:func:`eqv_rates` in one compiled call: :func:`_terms_py`, then :func:`_core_py`. Returns
    (v, w, eta_dot, C_dot, S_dot, Omega, mu, f, Mdot, near_equal)."""
    v, Md, f = _terms(ctx, q, eta, C, S, tau, Xi, ident, hdot)
    w, eta_dot, Cd, Sd, Om, mu, near = _core(C, S, Md, f, eta, eps, fallback, has_fallback)
    return v, w, eta_dot, Cd, Sd, Om, mu, f, Md, near


try:
    import numba as _numba

    _core = _numba.njit(cache=True, nogil=True)(_core_py)
    _terms: Any = _numba.njit(cache=True, nogil=True)(_terms_py)
    _rates: Any = _numba.njit(cache=True, nogil=True)(_rates_py)
except ImportError:  # pragma: no cover
    _core = _core_py  # type: ignore[assignment]
    _terms = _rates = None


def eqv_rates(
    system: System,
    q: np.ndarray,
    eta: np.ndarray,
    factors: ef.Eigenfactors,
    tau: np.ndarray | None = None,
    *,
    eps: float = ef.OMEGA_EPS,
    fallback: np.ndarray | None = None,
) -> EQVRates:
    """The EQV right-hand side (3.21), (3.31)-(3.37) at (q, eta, C, S) with applied force tau (q coordinates).

    The algebra after the MuJoCo evaluations is one compiled kernel (numba); the tests check it
    against the numpy functions of :mod:`eqv.eigenfactors`. q, eta, factors, tau and fallback are
    checked (InputError); :class:`EQVModel`'s stages call the unchecked ``_eqv_rates``.
    """
    q, eta, factors, tau, fallback = _checked_eqv_args(system, q, eta, factors, tau, fallback)
    return _eqv_rates(system, q, eta, factors, tau, eps=eps, fallback=fallback)


def _checked_eqv_args(
    system: System,
    q: Any,
    eta: Any,
    factors: Any,
    tau: Any = None,
    fallback: Any = None,
) -> tuple[np.ndarray, np.ndarray, ef.Eigenfactors, np.ndarray | None, np.ndarray | None]:
    """The public EQV functions' arguments, checked: finite real q (nq,), eta (nv,), tau (nv,) or None,
    factors of size nv, fallback (nv, nv) or None."""
    if not isinstance(system, System):
        raise V.InputTypeError(f"system must be a System, got {type(system).__name__}")
    q, _ = system.check_state(q, None)
    eta = V.state(eta, "eta", system.nv)
    factors = ef._check_factors(factors)
    if factors.n != system.nv:
        raise InputError(f"factors are {factors.n}x{factors.n}, the system has nv = {system.nv}")
    if fallback is not None:
        fallback = ef._square(fallback, "fallback", system.nv)
    return q, eta, factors, system.check_tau(tau), fallback


def _eqv_rates(
    system: System,
    q: np.ndarray,
    eta: np.ndarray,
    factors: ef.Eigenfactors,
    tau: np.ndarray | None = None,
    *,
    eps: float = ef.OMEGA_EPS,
    fallback: np.ndarray | None = None,
) -> EQVRates:
    """:func:`eqv_rates` unchecked (the stages of :class:`EQVModel`)."""
    C, S = np.ascontiguousarray(factors.C), np.ascontiguousarray(factors.S)
    eta = np.ascontiguousarray(eta, dtype=float)
    fb = np.zeros((S.size, S.size)) if fallback is None else np.ascontiguousarray(fallback, dtype=float)
    ctx = system.kernel_context()
    if ctx is not None:  # one compiled call, MuJoCo's evaluations included
        t = np.zeros(system.nv) if tau is None else np.ascontiguousarray(tau, dtype=float)
        q = np.ascontiguousarray(q, dtype=float)
        v, w, eta_dot, Cd, Sd, Om, mu, f, Md, near = _rates(
            ctx, q, eta, C, S, t, system.Xi, system.identity, MDOT_STEP, float(eps), fb, fallback is not None
        )
        return EQVRates(v, w, eta_dot, Cd, Sd, Om, mu, f, Md, bool(near))
    v = system.from_x((eta / S) @ C)
    Md = system._mass_dot_x(q, v)
    f = system._evaluate(q, v, tau)["f"]
    w, eta_dot, Cd, Sd, Om, mu, near = _core(C, S, Md, f, eta, float(eps), fb, fallback is not None)
    return EQVRates(v=v, w=w, eta_dot=eta_dot, C_dot=Cd, S_dot=Sd, omega=Om, mu=mu, f=f, Mdot=Md, near_equal=bool(near))


def eqv_rates_reference(
    system: System,
    q: np.ndarray,
    eta: np.ndarray,
    factors: ef.Eigenfactors,
    tau: np.ndarray | None = None,
    *,
    eps: float = ef.OMEGA_EPS,
    fallback: np.ndarray | None = None,
) -> EQVRates:
    """Same as :func:`eqv_rates` with the plain numpy functions of :mod:`eqv.eigenfactors` (for tests)."""
    q, eta, factors, tau, fallback = _checked_eqv_args(system, q, eta, factors, tau, fallback)
    w = ef.velocity_from_eqv(factors, eta)  # (3.21)
    v = system.from_x(w)
    Md = system._mass_dot_x(q, v)
    f = system._evaluate(q, v, tau)["f"]
    mu = ef.mu_matrix(factors, Md)  # (3.32)
    mask = ef.near_equal(factors, eps=eps)
    Om = ef.omega_matrix(factors, mu, eps=eps, fallback=fallback)  # (3.33)
    Sd = ef.sdot(factors, mu)  # (3.36)
    S = factors.S
    eta_dot = (factors.C @ (f + Md @ w) - Om @ (S * eta) - Sd * eta) / S  # (3.37)
    return EQVRates(
        v=v,
        w=w,
        eta_dot=eta_dot,
        C_dot=ef.cdot(factors, Om),
        S_dot=Sd,
        omega=Om,
        mu=mu,
        f=f,
        Mdot=Md,
        near_equal=bool(mask.any()),
    )


def coriolis_H(
    system: System,
    q: np.ndarray,
    eta: np.ndarray,
    factors: ef.Eigenfactors,
    *,
    eps: float = ef.OMEGA_EPS,
    terms: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Generalised Coriolis term H(x, eta) of (3.70)-(3.71): eta-dot = -H + eps_force.

    ``H = S^-1 (Omega S + Sdot) eta - S^-1 C (Mdot_x w - c_v,x)``, c_v the velocity part of MuJoCo's bias
    (for holonomic coordinates Mdot w - c_v = 1/2 w^T dM/dx w, as printed). Non-working: eta^T H = 0 (3.83).
    With ``terms=True`` also returns the three terms' norms (to judge eta^T H against the size of what
    cancels in H, which can be far larger than |H|).
    """
    q, eta, factors, _, _ = _checked_eqv_args(system, q, eta, factors)
    w = ef.velocity_from_eqv(factors, eta)
    v = system.from_x(w)
    Md = system._mass_dot_x(q, v)
    cv = system._evaluate(q, v, None, need_cv=True)["cv"]
    mu = ef.mu_matrix(factors, Md)
    Om = ef.omega_matrix(factors, mu, eps=eps)
    S = factors.S
    parts = (Om @ (S * eta) / S, ef.sdot(factors, mu) * eta / S, -factors.C @ (Md @ w - cv) / S)
    H = parts[0] + parts[1] + parts[2]  # (3.71)
    if terms:
        return H, np.array([np.linalg.norm(p) for p in parts])
    return H


def generalized_force_eqv(
    system: System, q: np.ndarray, eta: np.ndarray, factors: ef.Eigenfactors, tau: np.ndarray | None = None
) -> np.ndarray:
    """Forcing term (3.72): S^-1 C (tau + passive + actuator - gravity), x coordinates."""
    q, eta, factors, tau, _ = _checked_eqv_args(system, q, eta, factors, tau)
    v = system.from_x(ef.velocity_from_eqv(factors, eta))
    e = system._evaluate(q, v, tau, need_cv=True)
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
        C = y[n : n + n * n].reshape(n, n)
        S = y[n + n * n :]
        if not (np.all(np.isfinite(y)) and np.all(S > 0)):
            raise SimulationError("EQV state became non-finite or lost positive S")
        return eta, ef.Eigenfactors(C=C, S=S, lam=S * S, sweeps=0)


#: Factor residual (:func:`eqv.eigenfactors.factor_residual`) after an integrated step above which the
#: step is taken again in velocity form (and the next VELOCITY_RUN steps too): the factors drift, which
#: near-repeated eigenvalues cause (they amplify the RK4 stage error of C by |Mdot| / gap; the residual
#: doubled every ~10 ms on the 12-link capsule ball chain). The two-link study stays below it.
REFACTOR_RESIDUAL = 1e-8
#: Stage-error amplification (:meth:`EQVModel.conditioning`) above which a guarded step is taken in
#: velocity form. Measured on the 12-link capsule ball chain (gaps 1e-7 max(lam)): amplification 0.02
#: costs 2e-9 in v per step of the integrated (3.31)-(3.37) (2e-6 over 1000 steps); the two-link study
#: (Omega = 0) is at 0, and the other EQV studies take no guarded steps.
AMPLIFICATION_MAX = 1e-3
#: Largest truncation estimate (:meth:`EQVModel.conditioning`) an integrated step takes: ~the relative
#: error it leaves in v (a trajectory of 1000 steps then stays within 1e-6).
TRUNCATION_MAX = 1e-9
#: Largest eigenvector turn h max|Omega_ij| (rad) an integrated step takes (RK4 turns a vector by h Omega
#: with a relative error ~(h Omega)^5 / 120: 2e-10 at 0.03); beyond it the step is taken in velocity form.
ROTATION_MAX = 0.03


#: Pair-relative eigenvalue gap |lam_j - lam_i| / max(lam_i, lam_j) below which a step whose eigenvectors
#: turn (h max|Omega| > TURN_FLOOR) is taken in velocity form. Omega_ij = mu_ij / gap (3.33) then varies on
#: the gap's own time scale and RK4's error in eta and C exceeds the a-priori estimates: a 2-link capsule
#: ball chain near a gap of 4e-4 left 1.3e-7 in v per step of 1e-3 s; with 1e-2 here the 3- and 5-link
#: chains still parted from MuJoCo by 3e-6 and 4e-5 in 1 s (sensitivity 60 and 2e3), with 1e-1 by <= 1e-8.
#: The two-link study (Omega = 0, eigenvalues that cross) does not turn and keeps the integrated equations.
CLOSE_GAP = 1e-1
#: Steps taken in velocity form after an ill-conditioned one before the integrated equations are tried
#: again. Switching costs accuracy (cheetah.xml, alternating the two forms step by step: 2.2e-6 in 1 s,
#: against 4e-8 and 2e-9 for either alone, and only 3rd order), so the guard switches rarely.
VELOCITY_RUN = 100
#: Eigenvector turn per step below which the eigenvectors count as fixed (the two-link: |Omega_12| < 3e-12).
TURN_FLOOR = 1e-9


def _closest_pair(lam: np.ndarray) -> float:
    """Smallest |lam_j - lam_i| / max(lam_i, lam_j) (inf for one eigenvalue)."""
    s = np.sort(lam)
    return float((np.diff(s) / s[1:]).min()) if s.size > 1 else float("inf")


class _Unresolved(Exception):
    """Raised inside a guarded step whose first stage shows an eigenvector turn beyond ROTATION_MAX."""


class EQVModel:
    """EQV equations of motion of a MuJoCo model: state (q, eta, C, S), right-hand side, helpers.

    Parameters
    ----------
    system : System
        The MuJoCo terms and velocity coordinates.
    controller : callable (t, q, v) -> tau, optional
        Applied generalised force in MuJoCo's q coordinates.
    eps : float
        Near-equal eigenvalue threshold of (3.33), relative to the larger eigenvalue of the pair.
    resweep : bool
        After a step that used the near-equal branch, replace (C, S) by a warm Jacobi sweep of
        M(q) from the integrated C and recompute eta so that v is unchanged (3.33 text).
    guard : bool
        Guard the fixed steps (:meth:`step`). A step whose first stage shows eigenvectors that turn
        (h |Omega| > :data:`TURN_FLOOR`) with two eigenvalues closer than :data:`CLOSE_GAP` (relative to
        the pair), an eigenvector turn above :data:`ROTATION_MAX`, or a stage-error amplification or
        truncation estimate above :data:`AMPLIFICATION_MAX`, :data:`TRUNCATION_MAX` (:meth:`conditioning`)
        is taken in velocity form (:meth:`velocity_step`), and so are the next :data:`VELOCITY_RUN` steps;
        so is a step after which the integrated factors are off M(q) by more than
        :data:`REFACTOR_RESIDUAL`, or that fails (non-finite, lost positive S). Each velocity-form step
        ends with factors of M(q) continued in order and sign (:func:`eqv.eigenfactors.refactor`).

    Notes
    -----
    Counters (:meth:`stats`): ``branch_steps`` steps that used the (3.33) near-equal branch,
    ``resweeps`` its re-sweeps, ``refactorisations`` residual-triggered re-factorisations,
    ``unresolved_steps`` (ill-conditioned) and ``rejected_steps`` (failed) steps, ``velocity_steps``
    both together; ``min_gap`` the smallest relative eigenvalue gap (:func:`eqv.eigenfactors.min_gap`)
    met at the start of a guarded step.
    """

    #: Ball/free-joint orientations advance as MuJoCo 4's RK4 advances them (:func:`eqv.sim.rk4_step`).
    rkmk = True

    def __init__(
        self,
        system: System,
        controller: Controller | None = None,
        *,
        eps: float = ef.OMEGA_EPS,
        resweep: bool = True,
        guard: bool = True,
    ) -> None:
        self.system = system
        self.controller = controller
        self.eps = float(eps)
        self.resweep = resweep
        self.guard = guard
        self.layout = EQVState(system.nv)
        self.branch_steps = 0
        self.resweeps = 0
        self.refactorisations = 0
        self.rejected_steps = 0
        self.velocity_steps = 0
        self.min_gap = float("inf")
        self.unresolved_steps = 0
        self._hist: list[tuple[float, np.ndarray]] = []
        self._branch_in_step = False
        self._h: float | None = None  # the step length inside a guarded step
        self._velocity_left = 0  # guarded steps still to take in velocity form

    def initial(self, q: np.ndarray, v: np.ndarray, previous: ef.Eigenfactors | None = None) -> np.ndarray:
        """y0 from (q, v): factors of M_x(q) (eigh, or warm from ``previous``) and eta = S C w."""
        q, v = self.system.check_state(q, v)
        F = ef.eigenfactors(self.system._mass_x(q), previous)
        return self.layout.pack(ef.eqv_velocity(F, self.system.to_x(v)), F)

    def velocity(self, y: np.ndarray) -> np.ndarray:
        eta, F = self.layout.unpack(y)
        return self.system.from_x(ef._velocity_from_eqv(F, eta))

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
        v = self.system.from_x(ef._velocity_from_eqv(F, eta))
        r = _eqv_rates(self.system, q, eta, F, self.tau(t, q, v), eps=self.eps, fallback=self._fallback(t))
        if r.near_equal:
            self._branch_in_step = True
        if accepted:
            self._hist = (self._hist + [(t, r.omega)])[-2:]
        return r

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(v, y-dot) for :func:`rk4`. Inside a guarded step the first stage also judges the step
        (:meth:`conditioning`) and gives it up to the velocity form when it is ill-conditioned."""
        r = self.rates(t, q, y, accepted=stage == 0)
        if stage == 0 and self._h is not None:
            F = self.layout.unpack(y)[1]
            turn, amp, est = self.conditioning(r, F, self._h)
            close = turn > TURN_FLOOR and _closest_pair(F.lam) < CLOSE_GAP
            if close or turn > ROTATION_MAX or amp > AMPLIFICATION_MAX or est > TRUNCATION_MAX:
                raise _Unresolved(f"eigenvector turn {turn:.2g} rad, amplification {amp:.2g}, truncation {est:.2g}")
        return r.v, np.concatenate([r.eta_dot, r.C_dot.ravel(), r.S_dot])

    def conditioning(self, r: EQVRates, factors: ef.Eigenfactors, h: float) -> tuple[float, float, float]:
        """(turn, amplification, truncation) of a step of h from the rates r (pairs off the (3.33) branch).

        ``turn`` = h max|Omega_ij|, the largest eigenvector turn in the step. ``amplification`` =
        h^3 max|Omega|^2 max|mu| / min gap: a stage value of C is off the eigenvectors of M(q) by
        ~(h |Omega|)^2, through mu_ij = c_i^T Mdot c_j (3.32) that error reaches Omega_ij = mu_ij /
        (lam_j - lam_i) (3.33) divided by the gap, and the step error by another h. ``truncation`` =
        max h |Omega_ij| (h |mu_ii - mu_jj| / |lam_j - lam_i|)^4: Omega_ij changes on the time scale of its
        gap, gap / |d gap/dt| (3.34), and RK4 turns eta and C with an error of the 4th power of h over it
        (measured on a 2-link capsule ball chain near a gap of 4e-4: one-step error in v 1.3e-7 at
        h = 1e-3, ~h^5.2).
        """
        lam = factors.lam
        Om = np.abs(r.omega)
        om = float(Om.max())
        gap = np.abs(lam[None, :] - lam[:, None])
        off = ~np.eye(lam.size, dtype=bool) & (gap >= self.eps * np.maximum(lam[None, :], lam[:, None]))
        if not off.any():
            return h * om, 0.0, 0.0
        d = np.diagonal(r.mu)
        rate = h * np.abs(d[None, :] - d[:, None])[off] / gap[off]
        est = float((h * Om[off] * rate**4).max())
        return h * om, h**3 * om * om * float(np.abs(r.mu).max()) / float(gap[off].min()), est

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Hook after an accepted step: Jacobi re-sweep when the near-equal branch was used."""
        used, self._branch_in_step = self._branch_in_step, False
        if not (used and self.resweep):
            return y
        self.branch_steps += 1
        eta, F = self.layout.unpack(y)
        w = ef.velocity_from_eqv(F, eta)
        G = ef.eigenfactors(self.system._mass_x(q), F)
        self.resweeps += 1
        return self.layout.pack(ef.eqv_velocity(G, w), G)

    # guarded fixed steps
    def step(self, t: float, q: np.ndarray, y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """One fixed RK4 step (:func:`eqv.sim.rk4_step`, then :meth:`after_step`), guarded (see ``guard``)."""
        from eqv.sim import rk4_step

        if not self.guard:
            q1, y1 = rk4_step(self, t, q, y, h)
            return q1, self.after_step(t + h, q1, y1)
        return self._guarded(t, q, y, h)

    def _guarded(self, t: float, q: np.ndarray, y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        from eqv.sim import rk4_step

        F0 = self.layout.unpack(y)[1]
        self.min_gap = min(self.min_gap, ef.min_gap(F0))
        if self._velocity_left > 0:  # stay in velocity form for a while: every switch costs accuracy
            self._velocity_left -= 1
            return self.velocity_step(t, q, y, h)
        residual = float("inf")
        self._h = h
        try:
            q1, y1 = rk4_step(self, t, q, y, h)
            y1 = self.after_step(t + h, q1, y1)
            residual = ef.factor_residual(self.layout.unpack(y1)[1], self.system._mass_x(q1))
        except _Unresolved:
            self.unresolved_steps += 1
            self._velocity_left = VELOCITY_RUN - 1
        except (SimulationError, InputError, np.linalg.LinAlgError):
            self.rejected_steps += 1
        finally:
            self._h, self._branch_in_step = None, False
        if residual <= REFACTOR_RESIDUAL:
            return q1, y1
        if np.isfinite(residual):  # the factors drift: the integrated equations are losing accuracy here
            self.rejected_steps += 1
        self._velocity_left = VELOCITY_RUN - 1
        return self.velocity_step(t, q, y, h)

    def refactor(self, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Replace the integrated (C, S) by factors of M_x(q) continued from them; keep w (eta' = S' C' w).

        Keeping w (not the momentum C^T S eta) leaves the trajectory as integrated: on cheetah.xml, whose
        factors drift past 1e-9 in every step, keeping p instead moved v by 3e-6 in 1 s.
        """
        eta, F = self.layout.unpack(y)
        G = ef.refactor(self.system._mass_x(q), F, eps=self.eps)
        self.refactorisations += 1
        self._hist = []  # the (3.33) extrapolation restarts in the new basis
        return self.layout.pack(ef.eqv_velocity(G, ef.velocity_from_eqv(F, eta)), G)

    def velocity_step(self, t: float, q: np.ndarray, y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """One RK4 step of (q, w) with w-dot = M_x^-1 f_x (= C^T S^-2 C f_x, 3.5.1; by a Cholesky solve at
        each stage), then factors of M_x(q) continued from y's (:func:`eqv.eigenfactors.refactor`) and
        eta = S C w (3.18).

        The fallback of a step the integrated (3.31)-(3.37) cannot resolve: the eigenvector rotation Omega
        (3.33) is not integrated, so eigenvalues that (nearly) meet inside the step cost nothing, and the
        variables are MuJoCo's (a velocity form, p = M w, would leave RK4's error in p amplified by
        M^-1 in w: 7e-7 in 50 steps on the 12-link capsule chain, cond(M) = 1e5).
        """
        from eqv.sim import rk4_step

        eta, F = self.layout.unpack(y)
        q1, w1 = rk4_step(_VelocityForm(self), t, q, ef.velocity_from_eqv(F, eta), h)
        G = ef.refactor(self.system._mass_x(q1), F, eps=self.eps)
        self.velocity_steps += 1
        self._hist = []  # the (3.33) extrapolation restarts in the new basis
        return q1, self.layout.pack(ef.eqv_velocity(G, w1), G)

    def stats(self) -> dict[str, float | int]:
        """The counters of the near-equal and guard handling (see the class notes)."""
        return {
            "min_gap": self.min_gap,
            "branch_steps": self.branch_steps,
            "resweeps": self.resweeps,
            "refactorisations": self.refactorisations,
            "unresolved_steps": self.unresolved_steps,
            "rejected_steps": self.rejected_steps,
            "velocity_steps": self.velocity_steps,
        }

    # energies
    def kinetic(self, y: np.ndarray) -> float:
        """1/2 eta^T eta."""
        eta = y[: self.system.nv]
        return 0.5 * float(eta @ eta)


class _VelocityForm:
    """(q, w) dynamics of an EQV model for :meth:`EQVModel.velocity_step`: w-dot = M_x^-1 f_x."""

    rkmk = True

    def __init__(self, model: EQVModel) -> None:
        self.model = model
        self.system = model.system

    def rhs(self, t: float, q: np.ndarray, w: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        sys_ = self.system
        v = sys_.from_x(w)
        e = sys_._evaluate(q, v, self.model.tau(t, q, v), need_mass=True)
        try:
            cf = scipy.linalg.cho_factor(e["M"], check_finite=False)
        except np.linalg.LinAlgError:
            raise SimulationError("M is not positive definite") from None
        return v, scipy.linalg.cho_solve(cf, e["f"], check_finite=False)  # = C^T S^-2 C f

    def after_step(self, t: float, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        return w

    def velocity(self, w: np.ndarray) -> np.ndarray:
        return self.system.from_x(w)


class BaselineModel:
    """(q, v) dynamics with w-dot from the spectral inverse (method 2) or LU (method 3) of M_x."""

    METHODS = ("spectral", "lu")

    def __init__(self, system: System, method: str, controller: Controller | None = None) -> None:
        if method not in self.METHODS:
            raise InputError(f"method must be one of {self.METHODS}, got {method!r}")
        self.system, self.method, self.controller = system, method, controller

    def initial(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        q, v = self.system.check_state(q, v)
        return np.array(v, dtype=float)

    def velocity(self, y: np.ndarray) -> np.ndarray:
        return y

    def acceleration(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        tau = None if self.controller is None else np.asarray(self.controller(t, q, v), dtype=float)
        e = self.system._evaluate(q, v, tau, need_mass=True)
        M, f = e["M"], e["f"]
        if self.method == "spectral":
            lam, E = np.linalg.eigh(M)  # C = E^T
            if lam.min() <= 0:
                raise InputError(f"M is not positive definite (smallest eigenvalue {lam.min():.3g})")
            wdot = E @ ((E.T @ f) / lam)  # C^T S^-2 C f
        else:
            wdot = scipy.linalg.lu_solve(scipy.linalg.lu_factor(M), f)
        return self.system.from_x(wdot)

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        return y, self.acceleration(t, q, y)

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        return y

    def kinetic(self, y: np.ndarray, q: np.ndarray) -> float:
        w = self.system.to_x(y)
        return 0.5 * float(w @ self.system._mass_x(q) @ w)


# ----------------------------------------------------------------------------- Euler's equations
class EulerEquations:
    """Euler's equations of a rigid body (3.73), [I] omega-dot = -omega x [I] omega + u, as an ODE model.

    State y = omega (body frame); no positions (``system`` is None, q of size 0). ``law(omega)`` is the
    body torque u. The dissertation integrates Fig 3.11 this way (RK4 at 0.1 s), with no attitude.

    Parameters
    ----------
    inertia : array_like (3, 3)
        Symmetric positive-definite [I] (kg m^2).
    law : callable ``omega -> u``
        Body torque (N m).
    """

    system = None

    def __init__(self, inertia: Any, law: Callable[[np.ndarray], np.ndarray]) -> None:
        I = np.asarray(inertia, dtype=float)
        if I.shape != (3, 3) or not np.all(np.isfinite(I)) or not np.allclose(I, I.T, rtol=0, atol=1e-12):
            raise InputError(f"inertia must be a finite symmetric 3x3 matrix, got {I.tolist()}")
        if np.linalg.eigvalsh(I)[0] <= 0:
            raise InputError(f"inertia must be positive definite, eigenvalues {np.linalg.eigvalsh(I).tolist()}")
        self.I, self.I_inv, self.law = I, np.linalg.inv(I), law

    def initial(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return V.finite_array(v, "v", (3,)).copy()

    def velocity(self, y: np.ndarray) -> np.ndarray:
        return y

    def tau(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.asarray(self.law(v), dtype=float)

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        u = self.law(y)
        return np.zeros(0), self.I_inv @ (-np.cross(y, self.I @ y) + u)  # (3.73)

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        return y

    def kinetic(self, y: np.ndarray) -> float:
        """T = 1/2 omega^T [I] omega."""
        return 0.5 * float(y @ self.I @ y)
