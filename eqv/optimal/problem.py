"""The 3D fixed-final-time MRP optimal control problem (2.96)-(2.107) and its state-costate equations.

:class:`OptimalProblem` (with its validators), the optimal control (2.104), the state-costate
derivative (2.99)-(2.103) with (2.107), the costs (2.97)-(2.98), the Hamiltonian (2.101), the
transversality conditions (2.105)-(2.106) and the MRP switch of the state-costate: the shadow set
(2.36) with the costate switching condition (2.121).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eqv import validate as V
from eqv.errors import InputError
from eqv.optimal.kernels import (
    Array,
    _B_times,
    _BT_times,
    _cross,
    _dot,
    _matvec,
    _penalty,
    _penalty_gradient,
    _shadow,
)

FORMULATIONS: tuple[str, ...] = ("switching", "sigma", "shadow")
PENALTIES: tuple[str, ...] = ("g", "G")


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
        put(self, "inertia", _frozen(V.spd3(self.inertia, "inertia")))
        put(self, "K1", V.positive(self.K1, "K1"))
        put(self, "K3", V.positive(self.K3, "K3"))
        put(self, "K2", _frozen(V.spd3(self.K2, "K2")))
        put(self, "K4", _frozen(V.spd3(self.K4, "K4")))
        put(self, "R", _frozen(V.spd3(self.R, "R")))
        put(self, "sigma0", _frozen(V.vector(self.sigma0, "sigma0", 3)))
        put(self, "omega0", _frozen(V.vector(self.omega0, "omega0", 3)))
        put(self, "tf", V.positive(self.tf, "tf"))
        put(self, "c", V.positive(self.c, "c"))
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
        return np.asarray(np.linalg.inv(self.inertia), dtype=np.float64)

    @cached_property
    def control_gain(self) -> Array:
        """``[R]^-1 [I]^-1`` of the optimal control (2.104)."""
        return np.asarray(np.linalg.solve(self.R, self.inertia_inv), dtype=np.float64)


def _frozen(a: np.ndarray) -> Array:
    """A read-only copy (the problem is frozen)."""
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def optimal_control(problem: OptimalProblem, lam_omega: NDArray) -> NDArray:
    """Optimal torque ``u = -[R]^-1 [I]^-1 Lambda_omega`` (2.104), from dH/du = 0."""
    return -_matvec(problem.control_gain, lam_omega)  # (2.104)


def state_costate_rhs(problem: OptimalProblem, z: NDArray) -> NDArray:
    """Time derivative of ``z = (sigma, omega, Lambda_sigma, Lambda_omega)``, shape (..., 12).

    State (2.99)-(2.100) under the optimal control (2.104); costates (2.102)-(2.103) with (2.107).
    The same equations hold for either MRP set. Vectorised over leading axes and complex-safe.
    """
    inertia, Iinv = problem.inertia, problem.inertia_inv
    sig, om, ls, lw = z[..., 0:3], z[..., 3:6], z[..., 6:9], z[..., 9:12]
    u = optimal_control(problem, lw)  # (2.104)
    Iom = _matvec(inertia, om)
    sig_dot = 0.25 * _B_times(sig, om)  # (2.99), (2.41)
    om_dot = _matvec(Iinv, -_cross(om, Iom) + u)  # (2.100)
    # (2.107)^T Lambda = 1/2 (omega sigma^T + [omega~] - sigma omega^T + sigma^T omega I) Lambda
    dfT_ls = 0.5 * (
        om * _dot(sig, ls)[..., None] + _cross(om, ls) - sig * _dot(om, ls)[..., None] + _dot(sig, om)[..., None] * ls
    )
    ls_dot = -0.5 * problem.K3 * _penalty_gradient(sig, problem.penalty) - dfT_ls  # (2.102)
    v = _matvec(Iinv, lw)
    gyro = _matvec(inertia, _cross(om, v)) - _cross(Iom, v)  # ([I][omega~] - [([I] omega)~]) [I]^-1 Lambda_omega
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


# ---------------------------------------------------------------------------------------------
# The MRP switch of the state-costate: (2.36) and the costate switching condition (2.121)
# ---------------------------------------------------------------------------------------------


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


def switch_map(z_minus: NDArray) -> NDArray:
    """State-costate after an MRP switch: sigma -> sigma^S (2.36), Lambda_sigma by (2.121),
    omega (continuous) and Lambda_omega (2.116) unchanged. It is an involution."""
    sig, ls = z_minus[..., 0:3], z_minus[..., 6:9]
    return np.concatenate((_shadow(sig), z_minus[..., 3:6], switch_costate(sig, ls), z_minus[..., 9:12]), axis=-1)
