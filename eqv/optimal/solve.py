"""The indirect solution of :class:`eqv.optimal.OptimalProblem`: :func:`solve` and :class:`OptimalSolution`.

The direct stage (:func:`eqv.optimal.solve_direct`) gives the guess; multiple shooting with the
MRP switches as interior boundary points (:mod:`eqv.optimal.shooting`) gives the accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from eqv import attitude as att
from eqv.errors import InputError
from eqv.optimal.direct import DirectSolution, solve_direct
from eqv.optimal.kernels import Array, _dot
from eqv.optimal.problem import (
    FORMULATIONS,
    OptimalProblem,
    hamiltonian,
    optimal_control,
    running_cost,
    state_costate_rhs,
    switch_map,
    terminal_cost,
    transversality_residual,
)
from eqv.optimal.shooting import (
    SwitchEvent,
    _Bvp,
    _check_solver_args,
    _phase_is_shadow,
    _segments_z,
    _shoot,
    _switch_events,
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
    sol = OptimalSolution(
        problem,
        formulation,
        shot.J,
        t,
        *(np.empty((0, 3)),) * 5,
        np.empty(0),
        switches,
        shot.residual,
        shot.defect,
        shot.iterations,
        shot.npp,
        z,
    )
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
