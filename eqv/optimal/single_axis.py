"""The single-axis analytic problem (2.126)-(2.136) and its numerical solution by multiple shooting."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from eqv import validate as V
from eqv.errors import InputError
from eqv.optimal.kernels import Array
from eqv.optimal.problem import FORMULATIONS
from eqv.optimal.shooting import (
    SwitchEvent,
    _Bvp,
    _check_solver_args,
    _phase_is_shadow,
    _segments_z,
    _shoot,
    _switch_events,
)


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
        object.__setattr__(self, "c", V.positive(self.c, "c"))
        object.__setattr__(self, "tf", V.positive(self.tf, "tf"))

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
    problem: SingleAxisProblem,
    formulation: str = "switching",
    *,
    nodes: int = 8,
    tol: float = 1e-11,
    max_iter: int = 30,
    n_out: int = 201,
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
    return SingleAxisSolution(
        formulation, t, zz[:, 0], zz[:, 1], zz[:, 2], zz[:, 3], -zz[:, 3], shot.J, sw, shot.residual, shot.defect
    )
