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
:mod:`eqv.attitude` validates real input, so :mod:`eqv.optimal.kernels` keeps small private
complex-safe kernels (tested equal to :mod:`eqv.attitude`) and the package uses
:mod:`eqv.attitude` for real-valued diagnostics.

The single-axis analytic problem (2.126)-(2.136) is :class:`SingleAxisProblem`,
:func:`single_axis_analytic` and :func:`solve_single_axis`.

Modules
-------
:mod:`~eqv.optimal.kernels`
    complex-safe kernels (dot, cross, [B(sigma)], shadow set, penalties, complex-step Jacobian).
:mod:`~eqv.optimal.problem`
    :class:`OptimalProblem`, the optimal control (2.104), the state-costate equations
    (2.99)-(2.107), the costs, the Hamiltonian (2.101) and the switch map (2.36), (2.121).
:mod:`~eqv.optimal.shooting`
    generic multiple shooting with interior switch points; :class:`SwitchEvent`.
:mod:`~eqv.optimal.quaternion`
    the problem in Euler parameters, for the direct stage and the cost checks.
:mod:`~eqv.optimal.direct`
    stage 1, :func:`solve_direct` and :class:`DirectSolution` (with the state-costate guess).
:mod:`~eqv.optimal.solve`
    stage 2, :func:`solve` and :class:`OptimalSolution`.
:mod:`~eqv.optimal.checks`
    independent verification: :func:`cost_of_control`, the gradient checks and comparisons
    between solutions.
:mod:`~eqv.optimal.single_axis`
    the single-axis problem, analytic and numerical.
"""

from eqv.errors import ConvergenceError, InputError
from eqv.optimal.checks import (
    GradientCheck,
    attitude_difference,
    control_gradient_check,
    cost_of_control,
    first_surface_crossing,
    gradient_check,
    independent_costate_jump,
    single_axis_errors,
)
from eqv.optimal.direct import DirectSolution, solve_direct
from eqv.optimal.kernels import Array
from eqv.optimal.problem import (
    FORMULATIONS,
    PENALTIES,
    OptimalProblem,
    costate_switch_matrix,
    hamiltonian,
    optimal_control,
    running_cost,
    state_costate_rhs,
    switch_costate,
    switch_map,
    terminal_cost,
    transversality_residual,
)
from eqv.optimal.shooting import SwitchEvent
from eqv.optimal.single_axis import (
    SingleAxisProblem,
    SingleAxisSolution,
    single_axis_analytic,
    single_axis_rhs,
    solve_single_axis,
)
from eqv.optimal.solve import OptimalSolution, solve

__all__ = [
    "Array",
    "ConvergenceError",
    "DirectSolution",
    "FORMULATIONS",
    "GradientCheck",
    "InputError",
    "OptimalProblem",
    "OptimalSolution",
    "PENALTIES",
    "SingleAxisProblem",
    "SingleAxisSolution",
    "SwitchEvent",
    "attitude_difference",
    "control_gradient_check",
    "cost_of_control",
    "costate_switch_matrix",
    "first_surface_crossing",
    "gradient_check",
    "hamiltonian",
    "independent_costate_jump",
    "optimal_control",
    "running_cost",
    "single_axis_analytic",
    "single_axis_errors",
    "single_axis_rhs",
    "solve",
    "solve_direct",
    "solve_single_axis",
    "state_costate_rhs",
    "switch_costate",
    "switch_map",
    "terminal_cost",
    "transversality_residual",
]
