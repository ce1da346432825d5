"""The laws of :mod:`controllers` as generalised forces on MuJoCo plants: adapters from a model's
state (q, v) to the laws' arguments (MRPs of the free joint's quaternion, absolute link angles,
eigenfactors of M), and back to a generalised force for :func:`eqv.sim.simulate`.

The laws themselves stay pure numpy functions in :mod:`controllers`; an adapter here only reads the
:class:`~eqv.system.System` (M, springs, coordinate maps) and declares the switches a law has.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from controllers.velocity import (
    eqv_feedback,
    eqv_feedback_scalar,
    momentum_feedback,
    rate_feedback,
    velocity_feedback,
)
from eqv.eigenfactors import Eigenfactors, eigenfactors
from eqv.errors import InputError
from eqv.system import System

AttitudeLaw = Callable[[np.ndarray, np.ndarray], np.ndarray]


class RigidBodyLoop:
    """An MRP attitude law as a MuJoCo generalised force on the free joint's rotational dofs.

    sigma is the MRP set of MuJoCo's quaternion beta chosen at the start of each step: the
    original set beta_i / (1 + beta_0) (2.31) while beta_0 >= 0, the shadow set -beta_i / (1 - beta_0)
    (2.35) otherwise, so the switch happens where |sigma| crosses 1 and the law keeps one set over
    every Runge-Kutta stage of a step (the loop splits steps at the switch; see
    :class:`eqv.sim.SwitchedLaw`). At a step's start this is ``attitude.mrp_from_quat`` (tested).
    """

    def __init__(self, system: System, law: AttitudeLaw) -> None:
        self.law, self.tau, self.shadow = law, np.zeros(system.nv), False
        self._own_switch = getattr(law, "switch_function", None)
        self._own_select = getattr(law, "select", None)

    def switch_function(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        # beta_0 = 0 exactly where |sigma| = 1; plus the law's own kinks (e.g. saturation)
        if self._own_switch is None:
            return q[3:4]
        return np.r_[q[3], self._own_switch(self.sigma(q), v[3:6])]

    def select(self, q: np.ndarray, v: np.ndarray) -> None:
        self.shadow = bool(q[3] < 0)
        if self._own_select is not None:
            self._own_select(self.sigma(q), v[3:6])

    def sigma(self, q: np.ndarray) -> np.ndarray:
        b0 = q[3]
        return -q[4:7] / (1.0 - b0) if self.shadow else q[4:7] / (1.0 + b0)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        self.tau[3:6] = self.law(self.sigma(q), v[3:6])  # body-frame torque = rotational generalised force
        return self.tau


class ChainLaw:
    """A velocity-feedback law on a planar chain in absolute link angles, as a MuJoCo controller.

    Parameters
    ----------
    system : System
        A hinge/slide chain with its theta map ``system.T``.
    kind : {"eqv", "eqv_scalar", "xdot"}
        ``eqv``: (3.87) from warm-started eigenfactors of M_theta; ``eqv_scalar``: (3.88);
        ``xdot``: (3.89) on theta-dot.
    gain : float or ndarray
        P^eta (scalar, per-mode (n,), or (n, n)) or P^xdot.
    cancel_potential : bool
        Add V_x = -qfrc_spring (the model's springs) as (3.87)-(3.89) do.

    Calling it as ``law(t, q, v)`` returns Q_q; :meth:`theta_force` returns Q_theta.
    """

    def __init__(self, system: System, kind: str, gain: float | np.ndarray, *, cancel_potential: bool = True) -> None:
        if kind not in ("eqv", "eqv_scalar", "xdot"):
            raise InputError(f"kind must be 'eqv', 'eqv_scalar' or 'xdot', got {kind!r}")
        if kind == "eqv_scalar" and np.ndim(gain) != 0:
            raise InputError("kind 'eqv_scalar' (3.88) needs a scalar gain")
        self.system, self.kind, self.gain = system, kind, gain
        self.T = system.T
        self.Ti = np.linalg.inv(self.T)
        self.previous: Eigenfactors | None = None
        m = system.model
        self._springs = cancel_potential and bool(np.any(m.jnt_stiffness) or np.any(m.tendon_stiffness))
        self.max_sweeps = 0

    def mass_matrix_theta(self, q: np.ndarray) -> np.ndarray:
        """M_theta = T^-T M_q T^-1."""
        return self.Ti.T @ self.system.mass_matrix(q) @ self.Ti

    def potential_gradient_q(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """V_x in q coordinates, -qfrc_spring (position/velocity stages only: no control callback)."""
        return self.system.spring_gradient(q, v)

    def factors(self, q: np.ndarray) -> Eigenfactors:
        """Eigenfactors of M_theta(q), warm-started from the previous call."""
        f = eigenfactors(self.mass_matrix_theta(q), self.previous)
        self.previous = f
        self.max_sweeps = max(self.max_sweeps, f.sweeps)
        return f

    def theta_force(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The law's Q_theta at (q, v), without the potential term."""
        thetadot = self.T @ v
        if self.kind == "eqv":
            f = self.factors(q)
            return eqv_feedback(f.C, f.S, thetadot, gain=self.gain)  # (3.87)
        if self.kind == "eqv_scalar":
            return eqv_feedback_scalar(self.mass_matrix_theta(q), thetadot, gain=float(self.gain))  # (3.88)
        return velocity_feedback(thetadot, gain=self.gain)  # (3.89)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        Q = self.T.T @ self.theta_force(q, v)  # Q_q = T^T Q_theta
        if self._springs:
            Q = Q + self.potential_gradient_q(q, v)
        return Q


class RigidBodyLaw:
    """Momentum (3.107) or rate (3.76) feedback on MuJoCo's free joint (torque on qvel[3:6] = omega)."""

    def __init__(self, system: System, kind: str, gain: float) -> None:
        if kind not in ("eqv", "rate"):
            raise InputError(f"kind must be 'eqv' (momentum, 3.107) or 'rate' (3.76), got {kind!r}")
        if system.nv != 6:
            raise InputError(f"rigid-body laws need a single free joint (nv = 6), got nv = {system.nv}")
        self.system, self.kind, self.gain = system, kind, gain
        self._tau = np.zeros(6)

    def inertia(self, q: np.ndarray) -> np.ndarray:
        """The rotational block of MuJoCo's M (the body-frame inertia)."""
        return self.system.mass_matrix(q)[3:6, 3:6]

    def torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        omega = v[3:6]
        if self.kind == "eqv":
            return momentum_feedback(self.inertia(q), omega, gain=self.gain)  # (3.107)/(3.111)
        return rate_feedback(omega, gain=self.gain)  # (3.76)/(3.110)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        self._tau[3:6] = self.torque(q, v)
        return self._tau
