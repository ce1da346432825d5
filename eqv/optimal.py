"""MRP optimal attitude control with the costate switching condition (dissertation section 2.3.5).

The fixed-final-time problem (2.96)-(2.107): minimise

    J = 1/2 K1 g(sigma_f) + 1/2 omega_f^T [K2] omega_f
        + int_0^tf 1/2 (K3 g(sigma) + omega^T [K4] omega + u^T [R] u) dt

subject to sigma_dot = 1/4 [B(sigma)] omega (2.99) and [I] omega_dot = -[omega~][I] omega + u (2.100),
with free final state. ``g`` is the universal penalty (2.92) or the simple ``G = sigma^T sigma`` (2.94).
Three formulations of the same problem:

``"switching"``
    the combined set sigma/sigma^S: whenever |sigma| crosses the surface |sigma| = c upward the
    attitude is mapped to its shadow set (2.36) and the attitude costate jumps by (2.121);
    omega, Lambda_omega and H stay continuous (Theorem 2.2).
``"sigma"``
    the original MRPs throughout, never switched.
``"shadow"``
    the shadow MRPs throughout, from sigma^S(0) = -sigma0/|sigma0|^2, never switched.

Solver (:func:`solve`), and why
-------------------------------
1. *Globalisation* (:func:`solve_direct`): a direct method in Euler parameters - the control
   piecewise linear on 20 intervals, the cost by fixed-step RK4, its exact discrete gradient by
   complex-step differentiation in one vectorised sweep, minimised by L-BFGS from u = 0 (a
   quasi-Newton cousin of the dissertation's steepest descent). It knows nothing of MRPs or of
   switching. A forward state / backward costate sweep under that control gives the state and
   costate guesses, in either MRP set by the chain rule. Newton on the boundary-value problem from
   crude guesses (a damping law with its adjoint; zero costates) stalls for Table 2.3 - both in
   multiple shooting and in ``scipy.integrate.solve_bvp`` - because the optimum rotates the body
   to Phi ~ 325 deg, far from any simple guess.
2. *Accuracy*: multiple shooting (20 intervals) with each MRP switch an interior boundary point
   (switch time an unknown, ``|sigma(t1-)|^2 = c^2`` a residual, (2.36) and (2.121) the map from
   one phase to the next). Every shooting flow stays smooth - an event inside a shooting interval
   would make the residuals discontinuous in the unknowns - so damped Newton converges
   quadratically (2-3 iterations from stage 1). Residual flows are DOP853 at rtol 1e-12; Newton's
   Jacobian is the exact derivative (complex step through the integrator, all intervals in one
   vectorised sweep) of the same flows at rtol 1e-9. Boundary conditions then hold to ~1e-14 and
   an independent re-integration closes every interval to ~1e-12; ``solve_bvp``'s 4th-order
   collocation would need a very fine mesh for that (not measured). With the switch explicit, the
   costate jump, H and |Lambda_sigma| at the switch can be measured directly.

Complex-safe kernels
--------------------
The complex-step derivatives need every function on the solver's path to accept complex arrays;
:mod:`eqv.attitude` validates real input, so this module keeps small private complex-safe kernels
(tested equal to :mod:`eqv.attitude`) and uses :mod:`eqv.attitude` for real-valued diagnostics.

The single-axis analytic problem (2.126)-(2.136) is :class:`SingleAxisProblem`,
:func:`single_axis_analytic` and :func:`solve_single_axis`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize

from eqv import attitude as att
from eqv.errors import ConvergenceError, InputError

Array = NDArray[np.float64]

FORMULATIONS: tuple[str, ...] = ("switching", "sigma", "shadow")
PENALTIES: tuple[str, ...] = ("g", "G")

_RTOL = 1e-12  # tight integration tolerance (residuals, re-integration, cost checks)
_RTOL_JAC = 1e-9  # integration tolerance of the complex-step Jacobian sweeps
_CS_H = 1e-30  # complex-step size
_MAX_RHS_CALLS = 5_000  # abort a shooting sweep that has blown up (Newton then backtracks)




class _FlowAbort(Exception):
    pass


# ---------------------------------------------------------------------------------------------
# Complex-safe kernels (vectorised over leading axes)
# ---------------------------------------------------------------------------------------------


def _dot(a: NDArray, b: NDArray) -> NDArray:
    return np.sum(a * b, axis=-1)


def _cross(a: NDArray, b: NDArray) -> NDArray:
    return np.stack(
        (
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ),
        axis=-1,
    )


def _matvec(m: Array, v: NDArray) -> NDArray:
    """``m @ v`` for v of shape (..., 3)."""
    return v @ m.T


def _shadow(sigma: NDArray) -> NDArray:
    return -sigma / _dot(sigma, sigma)[..., None]  # (2.36)


def _B_times(sigma: NDArray, v: NDArray) -> NDArray:
    """``[B(sigma)] v``, ``[B] = (1 - s^2) I + 2 [sigma~] + 2 sigma sigma^T`` (2.41 without the 1/4)."""
    s2 = _dot(sigma, sigma)[..., None]
    return (1.0 - s2) * v + 2.0 * _cross(sigma, v) + 2.0 * sigma * _dot(sigma, v)[..., None]  # (2.41)


def _BT_times(sigma: NDArray, v: NDArray) -> NDArray:
    """``[B(sigma)]^T v``."""
    s2 = _dot(sigma, sigma)[..., None]
    return (1.0 - s2) * v - 2.0 * _cross(sigma, v) + 2.0 * sigma * _dot(sigma, v)[..., None]


def _penalty(sigma: NDArray, kind: str) -> NDArray:
    s2 = _dot(sigma, sigma)
    return 4.0 * s2 / (1.0 + s2) ** 2 if kind == "g" else s2  # (2.92) / (2.94)


def _penalty_gradient(sigma: NDArray, kind: str) -> NDArray:
    """d(2.92)/dsigma = 8 sigma (1 - s^2)/(1 + s^2)^3, d(2.94)/dsigma = 2 sigma."""
    if kind == "g":
        s2 = _dot(sigma, sigma)[..., None]
        return 8.0 * sigma * (1.0 - s2) / (1.0 + s2) ** 3
    return 2.0 * sigma


def costate_switch_matrix(sigma_minus: ArrayLike) -> NDArray:
    """The matrix ``[2 sigma sigma^T - (sigma^T sigma) I]`` of the costate switching condition (2.121).

    It is the transpose of ``d sigma_- / d sigma_+`` (2.118), the inverse of the Jacobian of (2.36).
    """
    s = np.asarray(sigma_minus)
    return 2.0 * s[..., :, None] * s[..., None, :] - _dot(s, s)[..., None, None] * np.eye(3)  # (2.121)


def switch_costate(sigma_minus: ArrayLike, lam_sigma_minus: ArrayLike) -> NDArray:
    """Attitude costate after an MRP switch, ``Lambda+ = [2 s s^T - (s^T s) I] Lambda-`` (2.121)."""
    s, lam = np.asarray(sigma_minus), np.asarray(lam_sigma_minus)
    return 2.0 * s * _dot(s, lam)[..., None] - _dot(s, s)[..., None] * lam  # (2.121)


def _quat_from_mrp(sigma: NDArray) -> NDArray:
    """Euler parameters (2.28), complex-safe copy of :func:`eqv.attitude.quat_from_mrp`."""
    s2 = _dot(sigma, sigma)[..., None]
    return np.concatenate(((1.0 - s2) / (1.0 + s2), 2.0 * sigma / (1.0 + s2)), axis=-1)


# ---------------------------------------------------------------------------------------------
# The 3D problem
# ---------------------------------------------------------------------------------------------


def _as_spd(value: Any, name: str) -> Array:
    """A positive scalar (times the identity), 3 diagonal entries or a symmetric positive-definite 3x3."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"{name} must be a positive scalar, 3 diagonal entries or a 3x3 matrix, got {value!r}"
        ) from None
    if a.ndim == 0:
        a = a * np.eye(3)
    elif a.shape == (3,):
        a = np.diag(a)
    if a.shape != (3, 3):
        raise InputError(f"{name} must be a positive scalar, 3 diagonal entries or a 3x3 matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite, got {a.tolist()}")
    if not np.allclose(a, a.T, rtol=1e-12, atol=1e-14):
        raise InputError(f"{name} must be symmetric, got {a.tolist()}")
    eig = np.linalg.eigvalsh(a)
    if eig.min() <= 0.0:
        raise InputError(f"{name} must be positive definite, got eigenvalues {eig.tolist()}")
    a = a.copy()
    a.setflags(write=False)
    return a


def _as_positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a positive finite scalar, got {value!r}") from None
    if not np.isfinite(v) or v <= 0.0:
        raise InputError(f"{name} must be a positive finite scalar, got {value!r}")
    return v


def _as_vec3(value: Any, name: str) -> Array:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a finite 3-vector, got {value!r}") from None
    if a.shape != (3,):
        raise InputError(f"{name} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite, got {a.tolist()}")
    a = a.copy()
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class OptimalProblem:
    """The fixed-final-time MRP optimal control problem (2.96)-(2.98) with free final state.

    Attributes
    ----------
    inertia : (3, 3) ndarray
        Spacecraft inertia [I] (kg m^2), symmetric positive definite (3 entries = diagonal).
    K1, K3 : float
        Final and running attitude-penalty weights (> 0).
    K2, K4, R : (3, 3) ndarray
        Final rate, running rate and control weights, symmetric positive definite (a scalar means
        that scalar times the identity).
    sigma0 : (3,) ndarray
        Initial MRPs (the ``"shadow"`` formulation starts from their shadow set).
    omega0 : (3,) ndarray
        Initial body rates (rad/s).
    tf : float
        Final time (s), > 0.
    penalty : str
        ``"g"`` (universal, 2.92) or ``"G"`` (sigma^T sigma, 2.94).
    c : float
        Switching surface |sigma| = c (> 0) of the ``"switching"`` formulation; a switch happens
        where |sigma| crosses c upward. With ``"G"`` it must be 1, otherwise J jumps at the switch.
        (The text's rule "switch whenever sigma^T sigma > c^2", after (2.125), chatters for c < 1:
        the new set has |sigma^S| = 1/c > c. Triggering on upward crossings works for every c.)
    """

    inertia: Array
    K1: float
    K2: Array
    K3: float
    K4: Array
    R: Array
    sigma0: Array
    omega0: Array
    tf: float
    penalty: str = "g"
    c: float = 1.0

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "inertia", _as_spd(self.inertia, "inertia"))
        put(self, "K1", _as_positive(self.K1, "K1"))
        put(self, "K3", _as_positive(self.K3, "K3"))
        put(self, "K2", _as_spd(self.K2, "K2"))
        put(self, "K4", _as_spd(self.K4, "K4"))
        put(self, "R", _as_spd(self.R, "R"))
        put(self, "sigma0", _as_vec3(self.sigma0, "sigma0"))
        put(self, "omega0", _as_vec3(self.omega0, "omega0"))
        put(self, "tf", _as_positive(self.tf, "tf"))
        put(self, "c", _as_positive(self.c, "c"))
        if self.penalty not in PENALTIES:
            raise InputError(f"penalty must be one of {PENALTIES}, got {self.penalty!r}")
        if self.penalty == "G" and self.c != 1.0:
            raise InputError(
                f"c must be 1 with penalty 'G' (got c = {self.c}): G = sigma^T sigma is continuous across "
                "an MRP switch only on |sigma| = 1"
            )

    def same_as(self, other: Any) -> bool:
        """Field-by-field equality (arrays compared exactly)."""
        if not isinstance(other, OptimalProblem):
            return False
        return all(
            np.array_equal(getattr(self, f), getattr(other, f))
            for f in ("inertia", "K1", "K2", "K3", "K4", "R", "sigma0", "omega0", "tf", "penalty", "c")
        )

    @classmethod
    def table_2_3(cls, **overrides: Any) -> "OptimalProblem":
        """The dissertation's Table 2.3 problem (tf = 10 s, penalty g); keywords override fields."""
        data: dict[str, Any] = dict(
            inertia=np.diag([0.5, 1.0, 0.7]),
            K1=2.0,
            K2=10.0,
            K3=1.0,
            K4=5.0,
            R=20.0,
            sigma0=[0.87, 0.0, 0.0],
            omega0=np.deg2rad([80.21, 51.57, 45.84]),
            tf=10.0,
            penalty="g",
            c=1.0,
        )
        data.update(overrides)
        return cls(**data)

    @cached_property
    def inertia_inv(self) -> Array:
        return np.linalg.inv(self.inertia)

    @cached_property
    def control_gain(self) -> Array:
        """``[R]^-1 [I]^-1`` of the optimal control (2.104)."""
        return np.linalg.solve(self.R, self.inertia_inv)


def optimal_control(problem: OptimalProblem, lam_omega: NDArray) -> NDArray:
    """Optimal torque ``u = -[R]^-1 [I]^-1 Lambda_omega`` (2.104), from dH/du = 0."""
    return -_matvec(problem.control_gain, lam_omega)  # (2.104)


def state_costate_rhs(problem: OptimalProblem, z: NDArray) -> NDArray:
    """Time derivative of ``z = (sigma, omega, Lambda_sigma, Lambda_omega)``, shape (..., 12).

    State (2.99)-(2.100) under the optimal control (2.104); costates (2.102)-(2.103) with (2.107).
    The same equations hold for either MRP set. Vectorised over leading axes and complex-safe.
    """
    I, Iinv = problem.inertia, problem.inertia_inv
    sig, om, ls, lw = z[..., 0:3], z[..., 3:6], z[..., 6:9], z[..., 9:12]
    u = optimal_control(problem, lw)  # (2.104)
    Iom = _matvec(I, om)
    sig_dot = 0.25 * _B_times(sig, om)  # (2.99), (2.41)
    om_dot = _matvec(Iinv, -_cross(om, Iom) + u)  # (2.100)
    # (2.107)^T Lambda = 1/2 (omega sigma^T + [omega~] - sigma omega^T + sigma^T omega I) Lambda
    dfT_ls = 0.5 * (
        om * _dot(sig, ls)[..., None] + _cross(om, ls) - sig * _dot(om, ls)[..., None] + _dot(sig, om)[..., None] * ls
    )
    ls_dot = -0.5 * problem.K3 * _penalty_gradient(sig, problem.penalty) - dfT_ls  # (2.102)
    v = _matvec(Iinv, lw)
    gyro = _matvec(I, _cross(om, v)) - _cross(Iom, v)  # ([I][omega~] - [([I] omega)~]) [I]^-1 Lambda_omega
    lw_dot = -_matvec(problem.K4, om) - 0.25 * _BT_times(sig, ls) - gyro  # (2.103)
    return np.concatenate((sig_dot, om_dot, ls_dot, lw_dot), axis=-1)


def running_cost(problem: OptimalProblem, z: NDArray) -> NDArray:
    """Integrand ``p = 1/2 (K3 g + omega^T K4 omega + u^T R u)`` (2.98) with u from (2.104)."""
    sig, om, lw = z[..., 0:3], z[..., 3:6], z[..., 9:12]
    u = optimal_control(problem, lw)
    return 0.5 * (
        problem.K3 * _penalty(sig, problem.penalty) + _dot(om, _matvec(problem.K4, om)) + _dot(u, _matvec(problem.R, u))
    )  # (2.98)


def terminal_cost(problem: OptimalProblem, sigma: NDArray, omega: NDArray) -> NDArray:
    """``h = 1/2 K1 g(sigma_f) + 1/2 omega_f^T K2 omega_f`` (2.97)."""
    return 0.5 * problem.K1 * _penalty(sigma, problem.penalty) + 0.5 * _dot(omega, _matvec(problem.K2, omega))  # (2.97)


def hamiltonian(problem: OptimalProblem, z: NDArray) -> NDArray:
    """Hamiltonian (2.101) at ``z = (sigma, omega, Lambda_sigma, Lambda_omega)`` with u from (2.104)."""
    sig, om, ls, lw = z[..., 0:3], z[..., 3:6], z[..., 6:9], z[..., 9:12]
    u = optimal_control(problem, lw)
    Iom = _matvec(problem.inertia, om)
    return (
        running_cost(problem, z)
        + _dot(ls, 0.25 * _B_times(sig, om))
        + _dot(lw, _matvec(problem.inertia_inv, -_cross(om, Iom) + u))
    )  # (2.101)


def transversality_residual(problem: OptimalProblem, z_f: NDArray) -> NDArray:
    """``Lambda_sigma(tf) - K1/2 dg/dsigma`` (2.105) and ``Lambda_omega(tf) - K2 omega(tf)`` (2.106)."""
    sig, om, ls, lw = z_f[..., 0:3], z_f[..., 3:6], z_f[..., 6:9], z_f[..., 9:12]
    r_s = ls - 0.5 * problem.K1 * _penalty_gradient(sig, problem.penalty)  # (2.105)
    r_w = lw - _matvec(problem.K2, om)  # (2.106)
    return np.concatenate((r_s, r_w), axis=-1)


def switch_map(z_minus: NDArray) -> NDArray:
    """State-costate after an MRP switch: sigma -> sigma^S (2.36), Lambda_sigma by (2.121),
    omega (continuous) and Lambda_omega (2.116) unchanged. It is an involution."""
    sig, ls = z_minus[..., 0:3], z_minus[..., 6:9]
    return np.concatenate((_shadow(sig), z_minus[..., 3:6], switch_costate(sig, ls), z_minus[..., 9:12]), axis=-1)


# ---------------------------------------------------------------------------------------------
# Multiple shooting with interior switch points (generic: also used by the single-axis problem)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Bvp:
    """``z' = rhs(z)`` on [t0, tf] with interior switches; callables vectorised and complex-safe.

    ``terminal(z, final_shadow)`` may depend on the MRP set of the last phase; ``jump`` maps a state
    to the other MRP set (used at switches and to change a guess's set).
    """

    n: int
    rhs: Callable[[NDArray], NDArray]
    initial: Callable[[NDArray], NDArray]
    terminal: Callable[[NDArray, bool], NDArray]
    jump: Callable[[NDArray], NDArray]
    surface: Callable[[NDArray], NDArray]
    running: Callable[[NDArray], NDArray]
    final_cost: Callable[[NDArray], NDArray]
    hamiltonian: Callable[[NDArray], NDArray]
    t0: float
    tf: float


def _cs_jacobian(fun: Callable[[NDArray], NDArray], z: Array) -> Array:
    """Jacobian of ``fun`` at the 1-D point ``z`` by complex-step differentiation."""
    zc = z[None, :] + 1j * _CS_H * np.eye(z.size)
    out = np.asarray(fun(zc))
    return (out.imag / _CS_H)[None, :] if out.ndim == 1 else (out.imag / _CS_H).T


class _Shooter:
    """Residuals and Jacobian of a multiple-shooting discretisation with ``m`` interior switches.

    Unknowns: the state at the start of every shooting interval (phase by phase), then the m switch
    times. Phase p runs over [T_p, T_{p+1}] (T_0 = t0, T_{m+1} = tf) in ``npp[p]`` equal intervals;
    each flow is integrated in normalised time tau in [0, 1].
    """

    def __init__(self, bvp: _Bvp, nodes_per_phase: Sequence[int], final_shadow: bool):
        self.bvp = bvp
        self.npp = [int(k) for k in nodes_per_phase]
        self.m = len(self.npp) - 1
        self.N = sum(self.npp)
        self.phase = np.repeat(np.arange(self.m + 1), self.npp)
        self.starts = np.concatenate(([0], np.cumsum(self.npp)))
        self.nx = bvp.n * self.N + self.m
        self.final_shadow = final_shadow

    def unpack(self, x: Array) -> tuple[Array, Array]:
        n = self.bvp.n
        return x[: n * self.N].reshape(self.N, n), np.concatenate(([self.bvp.t0], x[n * self.N :], [self.bvp.tf]))

    def durations(self, T: Array) -> Array:
        return np.diff(T)[self.phase] / np.asarray(self.npp)[self.phase]

    def node_times(self, T: Array) -> Array:
        return np.concatenate([T[p] + (T[p + 1] - T[p]) * np.arange(k) / k for p, k in enumerate(self.npp)])

    def _flow(self, Z0: NDArray, dt: Array, rtol: float) -> NDArray:
        """Integrate every interval (leading axis of Z0) over its own duration, all in one sweep."""
        shape = Z0.shape
        scale = dt.reshape((-1,) + (1,) * (len(shape) - 1))
        calls = [0]

        def f(_tau: float, y: NDArray) -> NDArray:
            calls[0] += 1
            if calls[0] > _MAX_RHS_CALLS:
                raise _FlowAbort
            return (scale * self.bvp.rhs(y.reshape(shape))).ravel()

        try:
            sol = solve_ivp(f, (0.0, 1.0), Z0.ravel(), method="DOP853", rtol=rtol, atol=rtol)
        except _FlowAbort:
            raise ConvergenceError("a shooting sweep needed too many steps (the trajectory blew up)") from None
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            raise ConvergenceError(f"integration of the shooting intervals failed: {sol.message}")
        return sol.y[:, -1].reshape(shape)

    def residual(self, x: Array, rtol: float, jac: bool = False) -> tuple[Array, Array | None]:
        bvp, n = self.bvp, self.bvp.n
        Z, T = self.unpack(x)
        dt = self.durations(T)
        if np.any(dt <= 0.0):
            raise ConvergenceError(f"switch times left their order in [t0, tf]: {T.tolist()}")
        if jac:
            Ec = self._flow(Z[:, None, :] + 1j * _CS_H * np.eye(n)[None, :, :], dt, rtol)
            E = Ec[:, 0, :].real
            dE = np.transpose(Ec.imag / _CS_H, (0, 2, 1))  # d end / d start, (N, n, n)
        else:
            E, dE = self._flow(Z, dt, rtol), None
        J = np.zeros((self.nx, self.nx)) if jac else None
        terminal = lambda z: bvp.terminal(z, self.final_shadow)  # noqa: E731
        rows = [np.atleast_1d(bvp.initial(Z[0]))]
        ri = rows[0].size
        if jac:
            J[0:ri, 0:n] = _cs_jacobian(bvp.initial, Z[0])
        for k in range(self.N):
            p = int(self.phase[k])
            ck = slice(n * k, n * (k + 1))
            cn = slice(n * (k + 1), n * (k + 2))
            if k != self.starts[p + 1] - 1:  # continuity inside a phase
                r, G = E[k] - Z[k + 1], None
                if jac:
                    J[ri : ri + n, ck] = dE[k]
                    J[ri : ri + n, cn] -= np.eye(n)
            elif p < self.m:  # switch: on the surface, then the jump map
                r = np.concatenate((np.atleast_1d(bvp.surface(E[k])), Z[k + 1] - bvp.jump(E[k])))
                if jac:
                    G = np.vstack((_cs_jacobian(bvp.surface, E[k]), -_cs_jacobian(bvp.jump, E[k])))
                    J[ri : ri + r.size, ck] = G @ dE[k]
                    J[ri + 1 : ri + r.size, cn] += np.eye(n)
            else:  # terminal conditions
                r = np.atleast_1d(terminal(E[k]))
                if jac:
                    G = _cs_jacobian(terminal, E[k])
                    J[ri : ri + r.size, ck] = G @ dE[k]
            if jac:  # an interval end depends on the switch times bounding its phase via its duration
                Fk = np.asarray(bvp.rhs(E[k])) / self.npp[p]
                d = Fk if G is None else G @ Fk
                if p >= 1:
                    J[ri : ri + r.size, n * self.N + p - 1] -= d
                if p < self.m:
                    J[ri : ri + r.size, n * self.N + p] += d
            rows.append(r)
            ri += r.size
        return np.concatenate(rows), J

    def newton(self, x0: Array, tol: float, max_iter: int) -> tuple[Array, float, int]:
        """Damped Newton (Armijo backtracking on |r|_2); returns ``(x, max|r|, iterations)``.

        The Jacobian sweeps run at rtol 1e-9, the residuals at 1e-9 until max|r| < 1e-6 and at 1e-12
        after that; convergence is declared only on the tight residuals.
        """
        x, rtol = x0.copy(), _RTOL_JAC
        r, Jm = self.residual(x, _RTOL_JAC, jac=True)
        for it in range(1, max_iter + 1):
            try:
                dx = np.linalg.solve(Jm, -r)
            except np.linalg.LinAlgError:
                dx = np.linalg.lstsq(Jm, -r, rcond=None)[0]
            n0, alpha = float(np.linalg.norm(r)), 1.0
            while True:
                try:
                    rt, _ = self.residual(x + alpha * dx, rtol)
                    nt = float(np.linalg.norm(rt))
                except ConvergenceError:
                    rt, nt = None, np.inf
                if rt is not None and np.all(np.isfinite(rt)) and (
                    nt <= (1.0 - 1e-4 * alpha) * n0 or (rtol == _RTOL and np.max(np.abs(rt)) < tol)
                ):
                    break
                alpha *= 0.5
                if alpha < 1e-6:
                    raise ConvergenceError(
                        f"Newton line search stalled at iteration {it} with max residual {np.max(np.abs(r)):.3e}"
                    )
            x, r = x + alpha * dx, rt
            if rtol != _RTOL and np.max(np.abs(r)) < 1e-6:
                rtol = _RTOL
                r, _ = self.residual(x, rtol)
            if rtol == _RTOL and np.max(np.abs(r)) < tol:
                return x, float(np.max(np.abs(r))), it
            _, Jm = self.residual(x, _RTOL_JAC, jac=True)
        raise ConvergenceError(
            f"Newton did not converge in {max_iter} iterations: max residual {np.max(np.abs(r)):.3e} > tol {tol:.1e}"
        )


@dataclass(frozen=True)
class _Shot:
    """A converged multiple-shooting solution, re-integrated interval by interval."""

    x: Array
    residual: float
    iterations: int
    npp: tuple[int, ...]
    J: float
    defect: float
    segments: tuple[tuple[float, float, int, Any], ...]  # (t_start, t_end, phase, dense solution)
    switch_times: tuple[float, ...]
    switch_states: tuple[tuple[Array, Array], ...]  # (z(t1-) re-integrated, z(t1+) solved node)


def _reintegrate(bvp: _Bvp, sh: _Shooter, x: Array) -> tuple[float, float, list, list]:
    """Integrate every interval again in physical time with the running cost (dense output).

    Returns ``(J, defect, segments, switch_states)``; the defect is the largest mismatch of a
    re-integrated interval end against the next node (through the jump map at a switch).
    """
    Z, T = sh.unpack(x)
    dt, tn = sh.durations(T), sh.node_times(T)
    n = bvp.n

    def f(_t: float, y: Array) -> Array:
        return np.concatenate((bvp.rhs(y[:n]), [bvp.running(y[:n])]))

    segs, switches = [], []
    cost, defect = 0.0, 0.0
    for k in range(sh.N):
        p = int(sh.phase[k])
        a, b = float(tn[k]), float(tn[k] + dt[k])
        sol = solve_ivp(f, (a, b), np.concatenate((Z[k], [0.0])), method="DOP853", rtol=_RTOL, atol=_RTOL,
                        dense_output=True)
        if not sol.success:
            raise ConvergenceError(f"re-integration of shooting interval {k} failed: {sol.message}")
        end = sol.y[:n, -1]
        cost += float(sol.y[n, -1])
        segs.append((a, b, p, sol.sol))
        if k != sh.starts[p + 1] - 1:
            defect = max(defect, float(np.max(np.abs(end - Z[k + 1]))))
        elif p < sh.m:
            defect = max(defect, float(np.max(np.abs(bvp.jump(end) - Z[k + 1]))))
            switches.append((end, Z[k + 1].copy()))
        else:
            cost += float(bvp.final_cost(end))
    return cost, defect, segs, switches


def _upward_crossings(f: Callable[[float], float], a: float, b: float, n: int = 400) -> list[float]:
    """Times in (a, b) where ``f`` crosses zero from below (n samples, refined by brentq)."""
    ts = np.linspace(a, b, n + 1)
    v = np.array([f(t) for t in ts])
    return [brentq(f, ts[i], ts[i + 1], xtol=1e-14) for i in range(n) if v[i] < 0.0 <= v[i + 1]]


def _switch_structure(
    z_of_t: Callable[[float, bool], Array], surface: Callable[[NDArray], NDArray], t0: float, tf: float
) -> list[float]:
    """Switch times of the combined MRP set along a trajectory available in both sets."""
    times: list[float] = []
    shadow, a = False, t0
    for _ in range(50):
        f = lambda t, sh=shadow: float(surface(z_of_t(t, sh)))  # noqa: E731
        nxt = [t for t in _upward_crossings(f, a, tf) if t > a + 1e-9]
        if not nxt:
            return times
        a, shadow = nxt[0], not shadow
        times.append(a)
    raise ConvergenceError("more than 50 MRP switches: the trajectory chatters on the switching surface")


def _phase_is_shadow(formulation: str, p: int) -> bool:
    return formulation == "shadow" or (formulation == "switching" and p % 2 == 1)


def _segments_z(
    bvp: _Bvp, segs: Sequence[tuple[float, float, int, Any]], formulation: str
) -> Callable[[float, bool], Array]:
    """``z(t, shadow)`` along re-integrated segments, in the requested MRP set."""
    ends = np.array([s[1] for s in segs])

    def z(t: float, shadow: bool) -> Array:
        k = min(int(np.searchsorted(ends, t, side="right")), len(segs) - 1)
        a, b, p, sol = segs[k]
        zz = sol(min(max(t, a), b))[: bvp.n]
        return bvp.jump(zz) if _phase_is_shadow(formulation, p) != shadow else zz

    return z


def _shoot(
    bvp: _Bvp, z_guess: Callable[[float, bool], Array], formulation: str, nodes: int, tol: float, max_iter: int
) -> _Shot:
    """Solve a BVP by multiple shooting; the switch structure comes from the guess and is re-checked."""
    total = 0
    for _attempt in range(4):
        t_sw = _switch_structure(z_guess, bvp.surface, bvp.t0, bvp.tf) if formulation == "switching" else []
        T = np.concatenate(([bvp.t0], t_sw, [bvp.tf]))
        npp = [max(1, int(round(nodes * d / (bvp.tf - bvp.t0)))) for d in np.diff(T)]
        sh = _Shooter(bvp, npp, final_shadow=_phase_is_shadow(formulation, len(npp) - 1))
        Z0 = np.array([z_guess(t, _phase_is_shadow(formulation, int(p))) for t, p in zip(sh.node_times(T), sh.phase)])
        x, res, it = sh.newton(np.concatenate((Z0.ravel(), T[1:-1])), tol, max_iter)
        total += it
        J, defect, segs, sw = _reintegrate(bvp, sh, x)
        solved_t = tuple(float(t) for t in sh.unpack(x)[1][1:-1])
        if formulation != "switching":
            break
        z_sol = _segments_z(bvp, segs, formulation)
        found = _switch_structure(z_sol, bvp.surface, bvp.t0, bvp.tf)
        if len(found) == len(solved_t) and np.allclose(found, solved_t, rtol=0.0, atol=1e-6):
            break
        z_guess = z_sol  # the solution crosses the surface elsewhere: re-solve with its structure
    else:
        raise ConvergenceError("the MRP switch structure kept changing between Newton solves")
    return _Shot(x, res, total, tuple(npp), J, defect, tuple(segs), solved_t, tuple(sw))


# ---------------------------------------------------------------------------------------------
# Stage 1: direct method in Euler parameters
# ---------------------------------------------------------------------------------------------


def _quat_xi_times(beta: NDArray, w: NDArray) -> NDArray:
    """``[Xi(beta)] w`` with ``beta_dot = 1/2 [Xi(beta)] omega`` (scalar first, (2.11))."""
    b0, bv = beta[..., 0:1], beta[..., 1:4]
    return np.concatenate((-_dot(bv, w)[..., None], b0 * w + _cross(bv, w)), axis=-1)


def _quat_xiT_times(beta: NDArray, lam: NDArray) -> NDArray:
    """``[Xi(beta)]^T lam`` for a 4-vector lam."""
    b0, bv = beta[..., 0:1], beta[..., 1:4]
    l0, lv = lam[..., 0:1], lam[..., 1:4]
    return -l0 * bv + b0 * lv - _cross(bv, lv)


def _omega_T_times(w: NDArray, lam: NDArray) -> NDArray:
    """``[Omega(omega)]^T lam`` where ``beta_dot = 1/2 [Omega(omega)] beta``."""
    # Omega = [[0, -w^T], [w, -[w~]]], so Omega^T = [[0, w^T], [-w, [w~]]]
    l0, lv = lam[..., 0:1], lam[..., 1:4]
    return np.concatenate((_dot(w, lv)[..., None], -l0 * w + _cross(w, lv)), axis=-1)


def _dq_dsigma_T_times(sigma: NDArray, lam_beta: NDArray) -> NDArray:
    """``(dq/dsigma)^T lam_beta`` for ``q(sigma)`` of (2.28): maps an Euler-parameter costate to an MRP one."""
    s2 = _dot(sigma, sigma)[..., None]
    d = 1.0 + s2
    l0, lv = lam_beta[..., 0:1], lam_beta[..., 1:4]
    # q0 = (1 - s2)/d: dq0/dsigma = -4 sigma/d^2; q_v = 2 sigma/d: 2 I/d - 4 sigma sigma^T/d^2
    return -4.0 * l0 * sigma / d**2 + 2.0 * lv / d - 4.0 * sigma * _dot(sigma, lv)[..., None] / d**2


def _quat_penalty(beta: NDArray, kind: str, formulation: str) -> NDArray:
    """The attitude penalty in (not necessarily unit) Euler parameters, continuous along the path.

    ``g = 1 - beta0^2`` (2.93) in every formulation. ``G = tan^2(Phi/4)`` (2.95) depends on the MRP
    set: ``(1 - b0)/(1 + b0)`` for sigma, ``(1 + b0)/(1 - b0)`` for sigma^S and
    ``(1 - |b0|)/(1 + |b0|)`` for the switching set (c = 1), with beta continuous from beta(sigma0).
    """
    b0 = beta[..., 0] / np.sqrt(_dot(beta, beta))
    if kind == "g":
        return 1.0 - b0**2  # (2.93)
    if formulation == "sigma":
        return (1.0 - b0) / (1.0 + b0)  # (2.95)
    if formulation == "shadow":
        return (1.0 + b0) / (1.0 - b0)
    a = np.sqrt(b0**2)  # |beta0|, complex-step safe
    return (1.0 - a) / (1.0 + a)


def _quat_penalty_gradient(beta: Array, kind: str, formulation: str) -> Array:
    if kind == "g":  # d(1 - b0^2/|b|^2)/d beta
        n2 = float(beta @ beta)
        return -2.0 * beta[0] * np.eye(4)[0] / n2 + 2.0 * beta[0] ** 2 * beta / n2**2
    return _cs_jacobian(lambda b: _quat_penalty(b, kind, formulation), beta)[0]


@dataclass(frozen=True, eq=False)
class DirectSolution:
    """A direct (control-parameterised) solution in Euler parameters: the solver's first stage.

    Attributes
    ----------
    problem : OptimalProblem
        The problem solved.
    t_nodes : (M+1,) ndarray
        Control grid (s).
    u_nodes : (M+1, 3) ndarray
        Piecewise-linear control at the grid nodes (N m).
    J : float
        Discrete (fixed-step RK4) cost of that control.
    gradient_norm : float
        Max-norm of the discrete dJ/du_nodes at the end.
    iterations : int
        L-BFGS iterations.
    formulation : str
        The formulation whose penalty was used (matters for G only).
    """

    problem: OptimalProblem
    t_nodes: Array
    u_nodes: Array
    J: float
    gradient_norm: float
    iterations: int
    formulation: str = "switching"

    @cached_property
    def guess(self) -> Callable[[float, bool], Array]:
        """``z(t, shadow)``: state-costate guess along this control in either MRP set (computed once)."""
        return _guess_from_direct(self.problem, self)

    def control(self, t: ArrayLike) -> Array:
        """The piecewise-linear control at times ``t``, shape ``t.shape + (3,)``."""
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.t_nodes, self.u_nodes[:, i]) for i in range(3)], axis=-1)


def _quat_state_rhs(problem: OptimalProblem, y: NDArray, u: NDArray, formulation: str) -> NDArray:
    """Derivative of ``y = (beta, omega, running cost)`` under torque u (vectorised, complex-safe)."""
    b, w = y[..., 0:4], y[..., 4:7]
    Iw = _matvec(problem.inertia, w)
    p = 0.5 * (
        problem.K3 * _quat_penalty(b, problem.penalty, formulation)
        + _dot(w, _matvec(problem.K4, w))
        + _dot(u, _matvec(problem.R, u))
    )  # (2.98)
    return np.concatenate(
        (0.5 * _quat_xi_times(b, w), _matvec(problem.inertia_inv, -_cross(w, Iw) + u), p[..., None]), axis=-1
    )  # (2.11), (2.100)


def _quat_terminal(problem: OptimalProblem, y: NDArray, formulation: str) -> NDArray:
    b, w = y[..., 0:4], y[..., 4:7]
    h = 0.5 * problem.K1 * _quat_penalty(b, problem.penalty, formulation) + 0.5 * _dot(w, _matvec(problem.K2, w))
    return h + y[..., 7]  # (2.96), (2.97)


def _direct_cost_and_gradient(
    problem: OptimalProblem, U: Array, substeps: int, formulation: str
) -> tuple[float, Array]:
    """Discrete RK4 cost of the piecewise-linear control ``U`` and its exact gradient (complex step,
    all 3(M+1) perturbed copies integrated together)."""
    M = U.shape[0] - 1
    Q = 1 + 3 * (M + 1)
    E = np.zeros((M + 1, Q, 3))
    for j in range(M + 1):
        E[j, 1 + 3 * j : 4 + 3 * j, :] = np.eye(3)
    dt = problem.tf / (M * substeps)
    y = np.zeros((Q, 8), dtype=complex)
    y[:, 0:4] = att.quat_from_mrp(problem.sigma0)
    y[:, 4:7] = problem.omega0
    ih = 1j * _CS_H

    def u_at(j: int, a: float) -> NDArray:
        return ((1.0 - a) * U[j] + a * U[j + 1])[None, :] + ih * ((1.0 - a) * E[j] + a * E[j + 1])

    for j in range(M):
        for k in range(substeps):
            a0, a1 = k / substeps, (k + 1) / substeps
            u0, uh, u1 = u_at(j, a0), u_at(j, 0.5 * (a0 + a1)), u_at(j, a1)
            k1 = _quat_state_rhs(problem, y, u0, formulation)
            k2 = _quat_state_rhs(problem, y + 0.5 * dt * k1, uh, formulation)
            k3 = _quat_state_rhs(problem, y + 0.5 * dt * k2, uh, formulation)
            k4 = _quat_state_rhs(problem, y + dt * k3, u1, formulation)
            y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)  # classical RK4
    Jc = _quat_terminal(problem, y, formulation)
    return float(Jc[0].real), (Jc[1:].imag / _CS_H).reshape(M + 1, 3)


def solve_direct(
    problem: OptimalProblem,
    intervals: int = 20,
    substeps: int = 2,
    formulation: str = "switching",
    max_iter: int = 400,
) -> DirectSolution:
    """Minimise J over piecewise-linear controls by L-BFGS on the exact discrete gradient, from u = 0.

    The globalisation stage of :func:`solve`. Works in Euler parameters, so it is blind to MRPs and
    their switching; ``formulation`` only selects which G expression to use when penalty is "G".
    """
    if int(intervals) != intervals or intervals < 1:
        raise InputError(f"intervals must be a positive integer, got {intervals!r}")
    if int(substeps) != substeps or substeps < 1:
        raise InputError(f"substeps must be a positive integer, got {substeps!r}")
    if formulation not in FORMULATIONS:
        raise InputError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    M, sub = int(intervals), int(substeps)

    def fg(x: Array) -> tuple[float, Array]:
        J, G = _direct_cost_and_gradient(problem, x.reshape(M + 1, 3), sub, formulation)
        return (J, G.ravel()) if np.isfinite(J) and np.all(np.isfinite(G)) else (1e300, np.zeros_like(x))

    res = minimize(fg, np.zeros(3 * (M + 1)), jac=True, method="L-BFGS-B",
                   options=dict(maxiter=int(max_iter), gtol=1e-8, ftol=1e-13))
    J, G = _direct_cost_and_gradient(problem, res.x.reshape(M + 1, 3), sub, formulation)
    if not np.isfinite(J):
        raise ConvergenceError("the direct stage diverged (non-finite cost)")
    return DirectSolution(problem, np.linspace(0.0, problem.tf, M + 1), res.x.reshape(M + 1, 3), J,
                          float(np.max(np.abs(G))), int(res.nit), formulation)


def _guess_from_direct(problem: OptimalProblem, direct: DirectSolution) -> Callable[[float, bool], Array]:
    """Forward state and backward costate sweeps (Euler parameters) under the direct control.

    Returns ``z(t, shadow)``: the state-costate in the original set (sigma = beta_v/(1 + beta0),
    beta continuous from beta(sigma0)) or in the shadow set (sigma^S = -beta_v/(1 - beta0)), with
    Lambda_sigma = (d beta/d sigma)^T Lambda_beta by the chain rule.
    """
    I, Iinv, kind, form = problem.inertia, problem.inertia_inv, problem.penalty, direct.formulation

    def fwd(t: float, y: Array) -> Array:
        return _quat_state_rhs(problem, np.concatenate((y, [0.0])), direct.control(t), form)[:7]

    y0 = np.concatenate((att.quat_from_mrp(problem.sigma0), problem.omega0))
    fw = solve_ivp(fwd, (0.0, problem.tf), y0, method="DOP853", rtol=1e-8, atol=1e-8, dense_output=True)

    def bwd(t: float, lam: Array) -> Array:
        x = fw.sol(t)
        b, w, lb, lw = x[0:4], x[4:7], lam[0:4], lam[4:7]
        v = Iinv @ lw
        lbd = -0.5 * problem.K3 * _quat_penalty_gradient(b, kind, form) - 0.5 * _omega_T_times(w, lb)
        lwd = -problem.K4 @ w - 0.5 * _quat_xiT_times(b, lb) - (I @ np.cross(w, v) - np.cross(I @ w, v))
        return np.concatenate((lbd, lwd))

    if not fw.success:
        raise ConvergenceError(f"guess: forward sweep failed: {fw.message}")
    xf = fw.y[:, -1]
    lf = np.concatenate((0.5 * problem.K1 * _quat_penalty_gradient(xf[0:4], kind, form), problem.K2 @ xf[4:7]))
    bw = solve_ivp(bwd, (problem.tf, 0.0), lf, method="DOP853", rtol=1e-8, atol=1e-8, dense_output=True)
    if not bw.success:
        raise ConvergenceError(f"guess: backward costate sweep failed: {bw.message}")

    def z(t: float, shadow: bool) -> Array:
        x, lam = fw.sol(t), bw.sol(t)
        b = x[0:4] / np.linalg.norm(x[0:4])
        if shadow:
            s = -b[1:] / (1.0 - b[0])
            ls = -_dq_dsigma_T_times(s, lam[0:4])  # beta = -q(sigma^S)
        else:
            s = b[1:] / (1.0 + b[0])
            ls = _dq_dsigma_T_times(s, lam[0:4])
        return np.concatenate((s, x[4:7], ls, lam[4:7]))

    return z


# ---------------------------------------------------------------------------------------------
# The indirect solution
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SwitchEvent:
    """One MRP switch of a ``"switching"`` solution.

    Attributes
    ----------
    t : float
        Switch time (s).
    z_minus, z_plus : ndarray
        State-costate just before (re-integrated) and just after (the solved node) the switch.
    H_minus, H_plus : float
        Hamiltonian just before and after.
    """

    t: float
    z_minus: Array
    z_plus: Array
    H_minus: float
    H_plus: float

    @property
    def costate_jump_error(self) -> float:
        """``max |Lambda_sigma+ - [2 s s^T - s^T s I] Lambda_sigma-|`` (2.121); 1D: ``Lambda+ - s^2 Lambda-``."""
        d = self.z_minus.size // 4
        s, ls = self.z_minus[0:d], self.z_minus[2 * d : 3 * d]
        pred = 2.0 * s * np.dot(s, ls) - np.dot(s, s) * ls  # (2.121); (2.122) when d = 1
        return float(np.max(np.abs(self.z_plus[2 * d : 3 * d] - pred)))

    @property
    def H_jump(self) -> float:
        """``|H+ - H-|`` (2.125)."""
        return abs(self.H_plus - self.H_minus)

    @property
    def lam_sigma_norm_jump(self) -> float:
        """``| |Lambda_sigma+| - |Lambda_sigma-| |`` (Corollary 2.1: zero on sigma^2 = 1)."""
        d = self.z_minus.size // 4
        return abs(float(np.linalg.norm(self.z_plus[2 * d : 3 * d]) - np.linalg.norm(self.z_minus[2 * d : 3 * d])))


def _switch_events(bvp: _Bvp, shot: _Shot) -> tuple[SwitchEvent, ...]:
    return tuple(
        SwitchEvent(t, zm, zp, float(bvp.hamiltonian(zm)), float(bvp.hamiltonian(zp)))
        for t, (zm, zp) in zip(shot.switch_times, shot.switch_states)
    )


@dataclass(frozen=True, eq=False)
class OptimalSolution:
    """A converged solution of :class:`OptimalProblem` in one formulation.

    Attributes
    ----------
    problem : OptimalProblem
    formulation : str
        ``"switching"``, ``"sigma"`` or ``"shadow"``.
    J : float
        Optimal cost (2.96), integrated along the re-integrated solution.
    t : (n,) ndarray
        Uniform sample times on [0, tf].
    sigma, omega, lam_sigma, lam_omega, u : (n, 3) ndarray
        Histories at ``t`` (at a switch time, the post-switch value).
    H : (n,) ndarray
        Hamiltonian (2.101) at ``t`` (constant: the problem is autonomous).
    switches : tuple of SwitchEvent
        The MRP switches (``"switching"`` only).
    residual : float
        Max-norm of the shooting residuals at convergence.
    defect : float
        Max-norm interval-closing defect of the independent re-integration.
    iterations : int
        Newton iterations.
    nodes : tuple of int
        Shooting intervals per phase.
    """

    problem: OptimalProblem
    formulation: str
    J: float
    t: Array
    sigma: Array
    omega: Array
    lam_sigma: Array
    lam_omega: Array
    u: Array
    H: Array
    switches: tuple[SwitchEvent, ...]
    residual: float
    defect: float
    iterations: int
    nodes: tuple[int, ...]
    _z: Callable[[float, bool], Array] = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    @property
    def converged(self) -> bool:
        """Always True: :func:`solve` raises :class:`ConvergenceError` rather than return a failure."""
        return True

    def state_at(self, t: ArrayLike, shadow: bool | None = None) -> Array:
        """``(sigma, omega, Lambda_sigma, Lambda_omega)`` at times t, shape ``t.shape + (12,)``.

        ``shadow=None`` gives the formulation's own set; True/False force the shadow/original set.
        """
        tt = np.asarray(t, dtype=float)
        out = np.empty(tt.shape + (12,))
        for i, ti in np.ndenumerate(tt):
            if shadow is None:
                k = sum(1 for s in self.switches if ti >= s.t)
                sh = _phase_is_shadow(self.formulation, k)
            else:
                sh = bool(shadow)
            out[i] = self._z(float(ti), sh)
        return out

    def control_at(self, t: float) -> Array:
        """Optimal torque (2.104) at time t (N m)."""
        return optimal_control(self.problem, self._z(float(t), False)[9:12])


def _problem_bvp(problem: OptimalProblem, formulation: str) -> _Bvp:
    s0 = att.mrp_shadow(problem.sigma0) if formulation == "shadow" else problem.sigma0
    c2 = problem.c**2
    return _Bvp(
        n=12,
        rhs=lambda z: state_costate_rhs(problem, z),
        initial=lambda z: np.concatenate((z[..., 0:3] - s0, z[..., 3:6] - problem.omega0), axis=-1),
        terminal=lambda z, _final_shadow: transversality_residual(problem, z),
        jump=switch_map,
        surface=lambda z: _dot(z[..., 0:3], z[..., 0:3]) - c2,
        running=lambda z: running_cost(problem, z),
        final_cost=lambda z: terminal_cost(problem, z[..., 0:3], z[..., 3:6]),
        hamiltonian=lambda z: hamiltonian(problem, z),
        t0=0.0,
        tf=problem.tf,
    )


def _check_solver_args(nodes: Any, tol: Any, max_iter: Any) -> None:
    if isinstance(nodes, bool) or int(nodes) != nodes or nodes < 2:
        raise InputError(f"nodes must be an integer >= 2, got {nodes!r}")
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0.0):
        raise InputError(f"tol must be a positive finite number, got {tol!r}")
    if isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1:
        raise InputError(f"max_iter must be a positive integer, got {max_iter!r}")


def solve(
    problem: OptimalProblem,
    formulation: str = "switching",
    *,
    guess: DirectSolution | None = None,
    nodes: int = 20,
    tol: float = 1e-10,
    max_iter: int = 20,
    n_out: int = 1001,
) -> OptimalSolution:
    """Solve the two-point boundary-value problem (2.99)-(2.107) in one formulation.

    Parameters
    ----------
    problem : OptimalProblem
    formulation : {"switching", "sigma", "shadow"}
    guess : DirectSolution, optional
        Stage-1 result to start from (computed by :func:`solve_direct` if omitted); pass one
        DirectSolution to several calls to solve each formulation from the same physical guess.
    nodes : int
        Shooting intervals over [0, tf] (split among phases by duration).
    tol : float
        Max-norm of the shooting residuals required (at rtol 1e-12).
    max_iter : int
        Newton iterations allowed.
    n_out : int
        Samples of the returned histories.

    Raises
    ------
    ValueError
        Bad arguments (the message names them).
    ConvergenceError
        Newton did not reach ``tol``, an integration failed or the switch structure kept changing.
        A returned solution is always a converged one.
    """
    if not isinstance(problem, OptimalProblem):
        raise InputError(f"problem must be an OptimalProblem, got {type(problem).__name__}")
    if formulation not in FORMULATIONS:
        raise InputError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    _check_solver_args(nodes, tol, max_iter)
    if isinstance(n_out, bool) or int(n_out) != n_out or n_out < 2:
        raise InputError(f"n_out must be an integer >= 2, got {n_out!r}")
    if formulation == "shadow" and float(np.dot(problem.sigma0, problem.sigma0)) == 0.0:
        raise InputError("sigma0 = 0 has no shadow set (2.36): the 'shadow' formulation is undefined")
    if guess is None:
        guess = solve_direct(problem, formulation=formulation if problem.penalty == "G" else "switching")
    elif not isinstance(guess, DirectSolution):
        raise InputError(f"guess must be a DirectSolution, got {type(guess).__name__}")
    elif not guess.problem.same_as(problem):
        raise InputError("guess was computed for a different problem (guess.problem != problem)")
    bvp = _problem_bvp(problem, formulation)
    shot = _shoot(bvp, guess.guess, formulation, int(nodes), float(tol), int(max_iter))
    z = _segments_z(bvp, shot.segments, formulation)
    t = np.linspace(0.0, problem.tf, int(n_out))
    switches = _switch_events(bvp, shot)
    sol = OptimalSolution(problem, formulation, shot.J, t, *(np.empty((0, 3)),) * 5, np.empty(0), switches,
                          shot.residual, shot.defect, shot.iterations, shot.npp, z)
    zz = sol.state_at(t)
    return OptimalSolution(
        problem=problem,
        formulation=formulation,
        J=shot.J,
        t=t,
        sigma=zz[:, 0:3],
        omega=zz[:, 3:6],
        lam_sigma=zz[:, 6:9],
        lam_omega=zz[:, 9:12],
        u=optimal_control(problem, zz[:, 9:12]),
        H=hamiltonian(problem, zz),
        switches=switches,
        residual=shot.residual,
        defect=shot.defect,
        iterations=shot.iterations,
        nodes=shot.npp,
        _z=z,
    )


# ---------------------------------------------------------------------------------------------
# Independent verification: the cost of an open-loop control, and the gradient check
# ---------------------------------------------------------------------------------------------


def cost_of_control(
    problem: OptimalProblem, u_of_t: Callable[[float], Array], formulation: str = "switching", rtol: float = _RTOL
) -> float:
    """Cost J (2.96)-(2.98) of an open-loop torque history, integrated in Euler parameters.

    Independent of the MRP and costate machinery: ``g = 1 - beta0^2 = sin^2(Phi/2)`` (2.93);
    for G the formulation selects the MRP set, see :func:`_quat_penalty`.
    """
    if formulation not in FORMULATIONS:
        raise InputError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")

    def f(t: float, y: Array) -> Array:
        return _quat_state_rhs(problem, y, np.asarray(u_of_t(t), dtype=float), formulation)

    y0 = np.concatenate((att.quat_from_mrp(problem.sigma0), problem.omega0, [0.0]))
    sol = solve_ivp(f, (0.0, problem.tf), y0, method="DOP853", rtol=rtol, atol=rtol)
    if not sol.success:
        raise ConvergenceError(f"cost_of_control: integration failed: {sol.message}")
    return float(_quat_terminal(problem, sol.y[:, -1], formulation))


@dataclass(frozen=True, eq=False)
class GradientCheck:
    """Finite-difference directional derivatives of J(u) at a solution.

    Attributes
    ----------
    derivatives : tuple of float
        ``dJ/d eps`` of ``J(u* + eps du_i)`` (central differences) for each random direction.
    control_terms : tuple of float
        The same derivative of the control term ``1/2 int u^T R u dt`` alone (what the state terms
        must cancel at an optimum).
    scale : float
        ``|u*|_R |du|_R`` (L2 norms weighted by R; the directions are scaled to |du|_R = |u*|_R).
    """

    derivatives: tuple[float, ...]
    control_terms: tuple[float, ...]
    scale: float

    @property
    def relative(self) -> tuple[float, ...]:
        """``|dJ/d eps| / (|u*|_R |du|_R)`` per direction."""
        return tuple(abs(d) / self.scale for d in self.derivatives)

    @property
    def max_relative(self) -> float:
        return max(self.relative)


def control_gradient_check(
    problem: OptimalProblem,
    control: Callable[[float], Array],
    t: Array,
    formulation: str = "switching",
    n_directions: int = 3,
    eps: float = 1e-4,
    harmonics: int = 4,
    seed: int = 0,
) -> GradientCheck:
    """Directional derivatives of J at an open-loop control along random smooth directions.

    Each direction is ``du(t) = sum_k a_k cos(k pi t/tf) + b_k sin(k pi t/tf)`` (k <= harmonics, normal
    random coefficients per axis) scaled to ``|du|_R = |u|_R``; ``J(u +- eps du)`` comes from
    :func:`cost_of_control` (Euler parameters, no costates), so this checks optimality independently.
    Central differences: the truncation error is O(eps^2) relative.

    Parameters
    ----------
    control : callable
        ``u(t)`` (N m), shape (3,).
    t : (n,) ndarray
        Grid on [0, tf] for the L2 norms.
    """
    if isinstance(n_directions, bool) or int(n_directions) != n_directions or n_directions < 1:
        raise InputError(f"n_directions must be a positive integer, got {n_directions!r}")
    if not (isinstance(eps, (int, float)) and np.isfinite(eps) and eps > 0.0):
        raise InputError(f"eps must be a positive finite number, got {eps!r}")
    t = np.asarray(t, dtype=float)
    u = np.array([control(ti) for ti in t])
    Ru = _matvec(problem.R, u)
    norm_u = float(np.sqrt(np.trapezoid(_dot(u, Ru), t)))
    if not norm_u > 0.0:
        raise InputError("control is identically zero on t: the relative gradient check needs |u|_R > 0")
    rng = np.random.default_rng(seed)
    k = np.arange(int(harmonics) + 1)
    derivs, ctrl = [], []
    for _ in range(int(n_directions)):
        a, b = rng.normal(size=(k.size, 3)), rng.normal(size=(k.size, 3))

        def du(tt: ArrayLike, a: Array = a, b: Array = b) -> Array:
            arg = np.multiply.outer(np.asarray(tt, dtype=float), k * np.pi / problem.tf)
            return np.cos(arg) @ a + np.sin(arg) @ b

        d = du(t)
        scale = norm_u / float(np.sqrt(np.trapezoid(_dot(d, _matvec(problem.R, d)), t)))
        Jp = cost_of_control(problem, lambda tt: control(tt) + eps * scale * du(tt), formulation)
        Jm = cost_of_control(problem, lambda tt: control(tt) - eps * scale * du(tt), formulation)
        derivs.append((Jp - Jm) / (2.0 * eps))
        ctrl.append(float(np.trapezoid(_dot(Ru, scale * d), t)))
    return GradientCheck(tuple(derivs), tuple(ctrl), norm_u**2)


def gradient_check(solution: OptimalSolution, n_directions: int = 3, eps: float = 1e-4, seed: int = 0) -> GradientCheck:
    """:func:`control_gradient_check` at a solution's optimal control (2.104)."""
    return control_gradient_check(solution.problem, solution.control_at, solution.t, solution.formulation,
                                  n_directions=n_directions, eps=eps, seed=seed)


# ---------------------------------------------------------------------------------------------
# The single-axis analytic problem (2.126)-(2.136)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SingleAxisProblem:
    """Minimise ``J = 1/2 int_0^tf u^2 dt`` (2.126) for ``sigma_dot = 1/4 (1 + sigma^2) omega`` (2.127),
    ``omega_dot = u`` (2.128), from rest at principal angle phi0 to rest at phif (2.129).

    Attributes
    ----------
    phi0, phif : float
        Initial and final principal rotation angles (rad) in (-2 pi, 2 pi) (sigma = tan(phi/4), (2.29)).
    c : float
        Switching surface |sigma| = c (> 0) of the switching formulation (upward crossings).
    tf : float
        Final time (s), > 0 (the dissertation uses 1).
    """

    phi0: float
    phif: float
    c: float = 1.0
    tf: float = 1.0

    def __post_init__(self) -> None:
        for name in ("phi0", "phif"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise InputError(f"{name} must be a finite angle in (-2 pi, 2 pi) rad, got {v!r}") from None
            if not (np.isfinite(v) and abs(v) < 2.0 * np.pi):
                raise InputError(f"{name} must be a finite angle in (-2 pi, 2 pi) rad, got {v!r}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "c", _as_positive(self.c, "c"))
        object.__setattr__(self, "tf", _as_positive(self.tf, "tf"))

    @classmethod
    def from_mrp(cls, sigma0: float, sigmaf: float, c: float = 1.0, tf: float = 1.0) -> "SingleAxisProblem":
        """From original-set MRPs as in (2.129): ``phi = 4 atan(sigma)``."""
        return cls(4.0 * np.arctan(float(sigma0)), 4.0 * np.arctan(float(sigmaf)), c, tf)

    @property
    def k(self) -> float:
        """Scale of ``u* = k (1 - 2 t/tf)`` (2.130): phi(tf) - phi0 = k tf^2/6."""
        return 6.0 * (self.phif - self.phi0) / self.tf**2

    def switch_times(self) -> tuple[float, ...]:
        """Times where |tan(phi/4)| crosses c upward along the optimal phi(t) (at most one)."""
        phi_c = 4.0 * np.arctan(self.c)
        lo, hi = sorted((self.phi0, self.phif))
        for target in (phi_c, -phi_c):
            # |sigma| grows while phi moves away from 0: upward crossing only when moving outward
            if lo < target < hi and np.sign(self.phif - self.phi0) == np.sign(target):
                return (float(brentq(lambda t: _single_axis_phi(self, t) - target, 0.0, self.tf, xtol=1e-15)),)
        return ()


def _single_axis_phi(p: SingleAxisProblem, t: ArrayLike) -> Array:
    t = np.asarray(t, dtype=float)
    return p.phi0 + p.k * (t**2 / 2.0 - t**3 / (3.0 * p.tf))  # integral of omega = k (t - t^2/tf)


def single_axis_analytic(problem: SingleAxisProblem, t: ArrayLike, formulation: str = "switching") -> dict[str, Array]:
    """The analytic optimum (2.130)-(2.136) in one formulation.

    ``u = k (1 - 2 t/tf)`` (2.130), ``Lambda_omega = -u`` (2.131), ``Lambda_sigma = -8 k/(tf (1 + sigma^2))``
    (2.133) in whichever set sigma is currently written ((2.134) for the shadow set), so that at a switch
    ``Lambda^S = sigma^2 Lambda`` (2.136). Returns arrays phi, sigma, omega, u, lam_sigma, lam_omega.
    """
    if formulation not in FORMULATIONS:
        raise InputError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    t = np.asarray(t, dtype=float)
    k, tf = problem.k, problem.tf
    phi = _single_axis_phi(problem, t)
    sig = np.tan(phi / 4.0)  # (2.29)
    if formulation == "shadow":
        sig = -1.0 / sig  # (2.36), (2.38)
    elif formulation == "switching":
        sw = problem.switch_times()
        if sw:
            sig = np.where(t >= sw[0], -1.0 / sig, sig)
    u = k * (1.0 - 2.0 * t / tf)  # (2.130)
    return {
        "phi": phi,
        "sigma": sig,
        "omega": k * (t - t**2 / tf),
        "u": u,
        "lam_sigma": -8.0 * k / (tf * (1.0 + sig**2)),  # (2.133), (2.134)
        "lam_omega": -u,  # (2.131)
    }


def single_axis_rhs(z: NDArray) -> NDArray:
    """State-costate derivative of the single-axis problem, ``z = (sigma, omega, Lambda_sigma, Lambda_omega)``.

    (2.127)-(2.128) with u = -Lambda_omega (2.131); (2.102) with K3 = 0 and (2.107) on one axis,
    ``Lambda_sigma_dot = -1/2 sigma omega Lambda_sigma``; (2.103) on one axis is (2.132).
    """
    s, w, ls, lw = z[..., 0], z[..., 1], z[..., 2], z[..., 3]
    return np.stack((0.25 * (1.0 + s**2) * w, -lw, -0.5 * s * w * ls, -0.25 * (1.0 + s**2) * ls), axis=-1)


@dataclass(frozen=True, eq=False)
class SingleAxisSolution:
    """Numerical solution of a :class:`SingleAxisProblem` (multiple shooting, like :func:`solve`).

    Attributes
    ----------
    formulation : str
    t : (n,) ndarray
    sigma, omega, lam_sigma, lam_omega, u : (n,) ndarray
    J : float
    switches : tuple of SwitchEvent
    residual, defect : float
    """

    formulation: str
    t: Array
    sigma: Array
    omega: Array
    lam_sigma: Array
    lam_omega: Array
    u: Array
    J: float
    switches: tuple[SwitchEvent, ...]
    residual: float
    defect: float


def solve_single_axis(
    problem: SingleAxisProblem, formulation: str = "switching", *, nodes: int = 8, tol: float = 1e-11,
    max_iter: int = 30, n_out: int = 201,
) -> SingleAxisSolution:
    """Solve the single-axis problem numerically from a crude guess (phi linear in t, zero costates)."""
    if not isinstance(problem, SingleAxisProblem):
        raise InputError(f"problem must be a SingleAxisProblem, got {type(problem).__name__}")
    if formulation not in FORMULATIONS:
        raise InputError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    _check_solver_args(nodes, tol, max_iter)
    if formulation == "shadow" and not (problem.phi0 * problem.phif > 0.0):
        raise InputError(
            "the 'shadow' formulation needs phi0 and phif of one sign: sigma^S is singular at phi = 0 (2.38)"
        )
    p, c2 = problem, problem.c**2

    def rep(sigma: NDArray, shadow: bool) -> NDArray:
        return -1.0 / sigma if shadow else sigma

    s0 = rep(np.tan(p.phi0 / 4.0), formulation == "shadow")
    sf = np.tan(p.phif / 4.0)

    def jump(z: NDArray) -> NDArray:
        s, ls = z[..., 0], z[..., 2]
        return np.stack((-1.0 / s, z[..., 1], s**2 * ls, z[..., 3]), axis=-1)  # (2.36), (2.122)

    bvp = _Bvp(
        n=4,
        rhs=single_axis_rhs,
        initial=lambda z: np.stack((z[..., 0] - s0, z[..., 1]), axis=-1),
        terminal=lambda z, final_shadow: np.stack((z[..., 0] - rep(sf, final_shadow), z[..., 1]), axis=-1),
        jump=jump,
        surface=lambda z: z[..., 0] ** 2 - c2,
        running=lambda z: 0.5 * z[..., 3] ** 2,  # (2.126) with u = -Lambda_omega
        final_cost=lambda z: 0.0 * z[..., 0],
        # H = 1/2 u^2 + Lambda_sigma sigma_dot + Lambda_omega u with u = -Lambda_omega
        hamiltonian=lambda z: 0.25 * z[..., 2] * (1.0 + z[..., 0] ** 2) * z[..., 1] - 0.5 * z[..., 3] ** 2,
        t0=0.0,
        tf=p.tf,
    )

    def guess(t: float, shadow: bool) -> Array:
        phi = p.phi0 + (p.phif - p.phi0) * t / p.tf
        return np.array([rep(np.tan(phi / 4.0), shadow), (p.phif - p.phi0) / p.tf, 0.0, 0.0])

    shot = _shoot(bvp, guess, formulation, int(nodes), float(tol), int(max_iter))
    z = _segments_z(bvp, shot.segments, formulation)
    t = np.linspace(0.0, p.tf, int(n_out))
    sw = _switch_events(bvp, shot)
    zz = np.array([z(ti, _phase_is_shadow(formulation, sum(1 for s in sw if ti >= s.t))) for ti in t])
    return SingleAxisSolution(formulation, t, zz[:, 0], zz[:, 1], zz[:, 2], zz[:, 3], -zz[:, 3], shot.J, sw,
                              shot.residual, shot.defect)
