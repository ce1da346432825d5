"""Stage 1 of :func:`eqv.optimal.solve`: the direct method in Euler parameters, and the guess it gives.

:func:`solve_direct` minimises J over piecewise-linear controls (fixed-step RK4 cost, exact discrete
gradient by complex step, L-BFGS from u = 0); :attr:`DirectSolution.guess` sweeps the state forward
and the costate backward under that control and writes them in either MRP set.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from eqv import attitude as att
from eqv import rk4
from eqv.errors import ConvergenceError, InputError
from eqv.optimal.kernels import _CS_H, Array
from eqv.optimal.problem import FORMULATIONS, OptimalProblem
from eqv.optimal.quaternion import (
    _dq_dsigma_T_times,
    _omega_T_times,
    _quat_penalty_gradient,
    _quat_state_rhs,
    _quat_terminal,
    _quat_xiT_times,
)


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
            us = (u0, uh, uh, u1)  # the control at the stage nodes (linear between the intervals' ends)
            y = rk4.step(lambda i, z: _quat_state_rhs(problem, z, us[i], formulation), y, dt)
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

    res = minimize(
        fg,
        np.zeros(3 * (M + 1)),
        jac=True,
        method="L-BFGS-B",
        options=dict(maxiter=int(max_iter), gtol=1e-8, ftol=1e-13),
    )
    J, G = _direct_cost_and_gradient(problem, res.x.reshape(M + 1, 3), sub, formulation)
    if not np.isfinite(J):
        raise ConvergenceError("the direct stage diverged (non-finite cost)")
    return DirectSolution(
        problem,
        np.linspace(0.0, problem.tf, M + 1),
        res.x.reshape(M + 1, 3),
        J,
        float(np.max(np.abs(G))),
        int(res.nit),
        formulation,
    )


def _guess_from_direct(problem: OptimalProblem, direct: DirectSolution) -> Callable[[float, bool], Array]:
    """Forward state and backward costate sweeps (Euler parameters) under the direct control.

    Returns ``z(t, shadow)``: the state-costate in the original set (sigma = beta_v/(1 + beta0),
    beta continuous from beta(sigma0)) or in the shadow set (sigma^S = -beta_v/(1 - beta0)), with
    Lambda_sigma = (d beta/d sigma)^T Lambda_beta by the chain rule.
    """
    inertia, Iinv, kind, form = problem.inertia, problem.inertia_inv, problem.penalty, direct.formulation

    def fwd(t: float, y: Array) -> Array:
        return _quat_state_rhs(problem, np.concatenate((y, [0.0])), direct.control(t), form)[:7]

    y0 = np.concatenate((att.quat_from_mrp(problem.sigma0), problem.omega0))
    fw = solve_ivp(fwd, (0.0, problem.tf), y0, method="DOP853", rtol=1e-8, atol=1e-8, dense_output=True)

    def bwd(t: float, lam: Array) -> Array:
        x = fw.sol(t)
        b, w, lb, lw = x[0:4], x[4:7], lam[0:4], lam[4:7]
        v = Iinv @ lw
        lbd = -0.5 * problem.K3 * _quat_penalty_gradient(b, kind, form) - 0.5 * _omega_T_times(w, lb)
        lwd = -problem.K4 @ w - 0.5 * _quat_xiT_times(b, lb) - (inertia @ np.cross(w, v) - np.cross(inertia @ w, v))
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
