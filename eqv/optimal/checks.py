"""Independent verification of optimal solutions.

The cost of an open-loop control integrated in Euler parameters (no MRPs, no costates), the
finite-difference gradient check of J(u), and comparisons between solutions: attitude difference,
the costate jump (2.121) between independently solved formulations, the first crossing of a
switching surface, and the single-axis solutions against (2.130)-(2.136).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from eqv import attitude as att
from eqv import validate as V
from eqv.errors import ConvergenceError, InputError
from eqv.optimal.kernels import Array, _dot, _matvec
from eqv.optimal.problem import (
    FORMULATIONS,
    OptimalProblem,
    switch_costate,
)
from eqv.optimal.quaternion import _quat_state_rhs, _quat_terminal
from eqv.optimal.shooting import _RTOL
from eqv.optimal.single_axis import (
    SingleAxisProblem,
    _single_axis_phi,
    single_axis_analytic,
    solve_single_axis,
)
from eqv.optimal.solve import OptimalSolution

# ---------------------------------------------------------------------------------------------
# The cost of an open-loop control, and the gradient check
# ---------------------------------------------------------------------------------------------


def cost_of_control(
    problem: OptimalProblem, u_of_t: Callable[[float], Array], formulation: str = "switching", rtol: float = _RTOL
) -> float:
    """Cost J (2.96)-(2.98) of an open-loop torque history, integrated in Euler parameters.

    Independent of the MRP and costate machinery: ``g = 1 - beta0^2 = sin^2(Phi/2)`` (2.93);
    for G the formulation selects the MRP set, see :func:`eqv.optimal.quaternion._quat_penalty`.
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
    return control_gradient_check(
        solution.problem,
        solution.control_at,
        solution.t,
        solution.formulation,
        n_directions=n_directions,
        eps=eps,
        seed=seed,
    )


# ---------------------------------------------------------------------------------------------
# Comparisons between solutions
# ---------------------------------------------------------------------------------------------


def attitude_difference(a: OptimalSolution, b: OptimalSolution) -> float:
    """Largest rotation angle between the attitudes of two solutions on their common grid.

    Parameters
    ----------
    a, b : OptimalSolution
        Solutions sampled at the same times (``a.t == b.t``), in any formulation: the angle does
        not depend on the MRP set each attitude is written in.

    Returns
    -------
    float
        ``max_t Phi(a(t), b(t))`` (rad), the principal angle of the relative rotation.
    """
    if a.t.shape != b.t.shape or not np.array_equal(a.t, b.t):
        raise InputError("attitude_difference needs two solutions sampled at the same times")
    return float(np.max(att.attitude_error_angle(att.quat_from_mrp(a.sigma), att.quat_from_mrp(b.sigma))))


def independent_costate_jump(
    switching: OptimalSolution, pure_sigma: OptimalSolution, pure_shadow: OptimalSolution
) -> dict[str, float]:
    """The costate switching condition (2.121) between independently solved formulations.

    At each switch time t1 of the switching solution, ``Lambda^S(t1)`` of the pure sigma^S solution
    is compared with ``[2 s s^T - s^T s I] Lambda(t1)`` of the pure sigma solution, and the switching
    solution's costate with the pure one of the same set on either side of the switch (the claim of
    the dissertation's Fig 2.10(ii)).

    Parameters
    ----------
    switching, pure_sigma, pure_shadow : OptimalSolution
        Solutions of one problem in the ``"switching"``, ``"sigma"`` and ``"shadow"`` formulations,
        sampled at the same times.

    Returns
    -------
    dict
        Max-norm errors: ``"pure_pair_vs_2121"`` (pure sigma^S against (2.121) of pure sigma),
        ``"switching_minus_vs_pure_sigma"`` and ``"switching_plus_vs_pure_shadow"`` (the switching
        costate just before / after each switch), and ``"switching_vs_pure_same_set_max"`` (the
        switching costate against the pure solution written in the same set, over the grid).
    """
    for sol, form in ((switching, "switching"), (pure_sigma, "sigma"), (pure_shadow, "shadow")):
        if sol.formulation != form:
            raise InputError(f"independent_costate_jump: expected a {form!r} solution, got {sol.formulation!r}")
    pure, shadow, sw = pure_sigma, pure_shadow, switching
    err_pred, err_minus, err_plus = 0.0, 0.0, 0.0
    for ev in sw.switches:
        zp = pure.state_at(ev.t)
        zs = shadow.state_at(ev.t)
        pred = switch_costate(zp[0:3], zp[6:9])  # (2.121)
        err_pred = max(err_pred, float(np.max(np.abs(zs[6:9] - pred))))
        err_minus = max(err_minus, float(np.max(np.abs(ev.z_minus[6:9] - zp[6:9]))))
        err_plus = max(err_plus, float(np.max(np.abs(ev.z_plus[6:9] - zs[6:9]))))
    # over the whole trajectory: the switching solution equals the pure solution written in the same set
    k = np.array([sum(1 for e in sw.switches if ti >= e.t) for ti in sw.t])
    same = np.where((k % 2 == 0)[:, None], pure.lam_sigma, shadow.lam_sigma)
    return {
        "pure_pair_vs_2121": err_pred,
        "switching_minus_vs_pure_sigma": err_minus,
        "switching_plus_vs_pure_shadow": err_plus,
        "switching_vs_pure_same_set_max": float(np.max(np.abs(sw.lam_sigma - same))),
    }


def first_surface_crossing(solution: OptimalSolution, c: float = 1.0) -> float:
    """First time |sigma| of a solution (in its own MRP set) crosses ``c`` upward.

    For the pure sigma solution and c = 1 this is the first time the principal angle reaches
    Phi = 180 deg (2.37). The crossing is located on the solution's grid and refined by brentq on
    the dense solution.

    Parameters
    ----------
    solution : OptimalSolution
    c : float
        Radius of the surface |sigma| = c (> 0).

    Returns
    -------
    float
        The crossing time (s), or nan if |sigma| never crosses c upward on the grid.
    """
    c2 = V.positive(c, "c") ** 2
    s2 = np.sum(solution.sigma**2, axis=1) - c2
    i = np.nonzero((s2[:-1] < 0.0) & (s2[1:] >= 0.0))[0]
    if not i.size:
        return float("nan")
    f = lambda t: float(np.sum(solution.state_at(t)[0:3] ** 2) - c2)  # noqa: E731
    return float(brentq(f, solution.t[i[0]], solution.t[i[0] + 1], xtol=1e-14))


def single_axis_errors(phi0: float, phif: float, c: float, tf: float = 1.0) -> dict[str, Any]:
    """Numerical single-axis solutions in every formulation against the analytic (2.130)-(2.136).

    Parameters
    ----------
    phi0, phif : float
        Initial and final principal angles (rad) of the :class:`SingleAxisProblem`.
    c : float
        Switching surface |sigma| = c.
    tf : float
        Final time (s).

    Returns
    -------
    dict
        ``"k"`` and ``"switch_time_analytic"`` of the analytic solution; per formulation the max-norm
        errors of sigma, u (2.130), Lambda_sigma ((2.133), (2.134)) and J, and at a switch the errors
        of the switch time, of the jump (2.136) against the analytic costate and of the solver's own
        jump (:attr:`SwitchEvent.costate_jump_error`); ``"max_error"`` over all of them.
    """
    p = SingleAxisProblem(phi0, phif, c, tf)
    out: dict[str, Any] = {"k": p.k, "switch_time_analytic": list(p.switch_times())}
    worst = 0.0
    for form in FORMULATIONS:
        s = solve_single_axis(p, form)
        a = single_axis_analytic(p, s.t, form)
        e = {
            "sigma": float(np.max(np.abs(s.sigma - a["sigma"]))),
            "u_2130": float(np.max(np.abs(s.u - a["u"]))),
            "lam_sigma_2133_2134": float(np.max(np.abs(s.lam_sigma - a["lam_sigma"]))),
            "J": abs(s.J - p.k**2 * p.tf / 6.0),
        }
        if s.switches:
            ev = s.switches[0]
            sm = float(np.tan(_single_axis_phi(p, ev.t) / 4.0))  # analytic sigma(t1-)
            lam_m = -8.0 * p.k / (p.tf * (1.0 + sm**2))  # (2.133)
            e["switch_time"] = abs(ev.t - p.switch_times()[0])
            e["jump_2136"] = abs(float(ev.z_plus[2]) - sm**2 * lam_m)  # (2.136)
            e["jump_2122_internal"] = ev.costate_jump_error
        out[form] = e
        worst = max(worst, *e.values())
    out["max_error"] = worst
    return out
