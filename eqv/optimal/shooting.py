"""Multiple shooting with interior switch points, generic over the boundary-value problem.

A :class:`_Bvp` describes ``z' = rhs(z)`` with its boundary conditions, switching surface and jump
map; :func:`_shoot` solves it by damped Newton on a multiple-shooting discretisation in which each
MRP switch is an interior boundary point (switch time an unknown, the surface a residual, the jump
map the link from one phase to the next), re-integrates the result and reports the switches as
:class:`SwitchEvent`. Used by :func:`eqv.optimal.solve` (3D) and
:func:`eqv.optimal.solve_single_axis` (one axis).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from eqv.errors import ConvergenceError, InputError
from eqv.optimal.kernels import _CS_H, Array, _cs_jacobian

_RTOL = 1e-12  # tight integration tolerance (residuals, re-integration, cost checks)
_RTOL_JAC = 1e-9  # integration tolerance of the complex-step Jacobian sweeps
_MAX_RHS_CALLS = 5_000  # abort a shooting sweep that has blown up (Newton then backtracks)


class _FlowAbort(Exception):
    pass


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
            E, dE = self._flow(Z, dt, rtol), np.zeros((0, n, n))  # no Jacobian asked
        J = np.zeros((self.nx, self.nx)) if jac else np.zeros((0, 0))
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
        return np.concatenate(rows), (J if jac else None)

    def newton(self, x0: Array, tol: float, max_iter: int) -> tuple[Array, float, int]:
        """Damped Newton (Armijo backtracking on |r|_2); returns ``(x, max|r|, iterations)``.

        The Jacobian sweeps run at rtol 1e-9, the residuals at 1e-9 until max|r| < 1e-6 and at 1e-12
        after that; convergence is declared only on the tight residuals.
        """
        x, rtol = x0.copy(), _RTOL_JAC
        r, Jm_ = self.residual(x, _RTOL_JAC, jac=True)
        assert Jm_ is not None
        Jm: Array = Jm_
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
                if (
                    rt is not None
                    and np.all(np.isfinite(rt))
                    and (nt <= (1.0 - 1e-4 * alpha) * n0 or (rtol == _RTOL and np.max(np.abs(rt)) < tol))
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
            _, Jm_ = self.residual(x, _RTOL_JAC, jac=True)
            assert Jm_ is not None
            Jm = Jm_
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
        sol = solve_ivp(
            f, (a, b), np.concatenate((Z[k], [0.0])), method="DOP853", rtol=_RTOL, atol=_RTOL, dense_output=True
        )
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


def _check_solver_args(nodes: Any, tol: Any, max_iter: Any) -> None:
    if isinstance(nodes, bool) or int(nodes) != nodes or nodes < 2:
        raise InputError(f"nodes must be an integer >= 2, got {nodes!r}")
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0.0):
        raise InputError(f"tol must be a positive finite number, got {tol!r}")
    if isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1:
        raise InputError(f"max_iter must be a positive integer, got {max_iter!r}")
