"""Rigid spacecraft with N variable-speed control moment gyroscopes (Schaub 1998, 4.1).

Two layers:

* **Analytic model** (numpy only): :class:`VSCMGParams` (hub inertia, gimbal geometry, VSCMG
  inertias), gimbal frames (4.1)-(4.2)/(4.35), total inertia (4.36), equations of motion
  (4.37)-(4.38), motor torques u_s (4.26) and u_g (4.29), forward dynamics from motor torques,
  angular momentum (4.10)-(4.17), kinetic energy (4.39), work rate (4.40) and the Lagrangian mass
  matrix of (omega, gamma-dot, Omega) (Appendix B).
* **MuJoCo bridge**: :class:`SpacecraftVSCMG` wraps a compiled ``spacecraft_vscmg`` model
  (see :mod:`eqv.spacecraft`): reads the effective parameters back from the model
  (:func:`params_from_model`), maps MuJoCo states to (sigma, omega, gamma, gamma-dot, Omega) and back,
  solves the mixed forward/inverse dynamics (commanded gimbal and wheel accelerations in, motor
  torques out, hub free) with MuJoCo's own M and bias, and gives MuJoCo's inertial angular momentum
  and kinetic energy.

Example
-------
>>> from eqv import models, vscmg
>>> sc = vscmg.SpacecraftVSCMG(models.load("spacecraft_vscmg"))
>>> q, v = models.initial_state(sc.model)
>>> st = sc.read_state(q, v)                      # sigma, omega, gamma, gamma_dot, Omega
>>> mx = sc.mixed_dynamics(q, v, gamma_ddot=[0.0] * 4, Omega_dot=[0.1] * 4)
>>> tau = mx.qfrc                                 # -> qfrc_applied (controller of eqv.sim.simulate)
>>> wd = vscmg.omega_dot(sc.params, st.omega, st.gamma, st.gamma_dot, st.Omega, [0.0] * 4, [0.1] * 4)
>>> bool(abs(wd - mx.omega_dot).max() < 1e-12)    # (4.38) == MuJoCo
True

Conventions
-----------
* All vectors are in body (hub) components ``B``; ``omega = omega_B/N``.
* Per-gimbal geometry is stored row-wise: ``g_g``, ``g_s0``, ``g_t0`` are ``(N, 3)``; the
  dissertation's 3 x N matrices [G_s], [G_t], [G_g] (4.35) are returned as ``(..., 3, N)``.
* ``gamma`` is measured from ``g_s0`` (the spin axis at gamma = 0), positive right-handed about
  ``g_g``: ``g_s = cos(gamma) g_s0 + sin(gamma) g_t0``, ``g_t0 = g_g x g_s0`` (4.1)-(4.2).
* ``Omega`` is the wheel rate relative to its gimbal frame, about ``g_s`` (4.4).
* Inertias per VSCMG: ``J_s, J_t, J_g`` of gimbal frame plus wheel (4.28), and the wheel's own spin
  inertia ``I_Ws``. The dissertation sets ``J_s = I_Ws`` after (4.33); this module keeps them apart
  (the general form (4.32)), which reduces to (4.34)/(4.37) when they are equal.
* Batched inputs carry leading axes: ``omega (..., 3)``, per-gimbal quantities ``(..., N)``.

Equations, as implemented (derived from H-dot = L, agreeing with the print except where noted):

  tau_s = J_s gd w_t + I_Ws Omegadot - (J_t - J_g) w_t gd                     (4.32)/(4.37a)
  tau_t = (J_s w_s + I_Ws Omega) gd - (J_t + J_g) w_s gd + I_Ws Omega w_g      (4.37b)
  tau_g = J_g gdd - I_Ws Omega w_t                                            (4.37c)
  [I] omegadot = -omega x [I] omega - G_s tau_s - G_t tau_t - G_g tau_g + L   (4.38)
  u_s = I_Ws (Omegadot + g_s . omegadot + gd w_t)                             (4.26)
  u_g = J_g (g_g . omegadot + gdd) - (J_s - J_t) w_s w_t - I_Ws Omega w_t      (4.29)

The omega x [J] omega identity used to build (4.38) has the erratum of REFERENCE.md: (4.33)'s last
term is ``(J_t - J_s) w_s w_t g_g``. The g_g row of (4.25) is printed with ``+ I_Ws Omega w_t``; the
derivation gives ``- I_Ws Omega w_t`` (consistent with (4.29), which is printed correctly).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from eqv.errors import InputError

__all__ = [
    "VSCMGParams",
    "pyramid_geometry",
    "gimbal_frames",
    "frame_rates",
    "total_inertia",
    "effective_torques",
    "omega_dot",
    "motor_torques",
    "forward_dynamics",
    "angular_momentum",
    "kinetic_energy",
    "work_rate",
    "mass_matrix",
    "VSCMGState",
    "MixedDynamics",
    "SpacecraftVSCMG",
    "params_from_model",
    "HUB_BODY",
    "ROOT_JOINT",
    "gimbal_name",
    "wheel_name",
]

#: Names used by :mod:`eqv.spacecraft` and read by the bridge.
HUB_BODY = "hub"
ROOT_JOINT = "root"

#: Tolerance for unit length / orthogonality of given axes.
AXIS_TOL = 1e-9


def gimbal_name(i: int) -> str:
    """Body and hinge-joint name of gimbal ``i`` (0-based)."""
    return f"gimbal{i}"


def wheel_name(i: int) -> str:
    """Body and hinge-joint name of wheel ``i`` (0-based)."""
    return f"wheel{i}"


# ----------------------------------------------------------------------------- parameters
def _per_gimbal(name: str, value: Any, n: int, *, zero_ok: bool = False) -> np.ndarray:
    arr = np.array(value, dtype=float)  # a copy: it is made read-only below
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"{name} must be a scalar or have {n} entries (one per VSCMG), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {arr.tolist()}")
    if zero_ok and np.any(arr < 0):
        raise InputError(f"{name} must be non-negative, got {arr.tolist()}")
    if not zero_ok and np.any(arr <= 0):
        raise InputError(f"{name} must be positive, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _inertia3(name: str, value: Any) -> np.ndarray:
    I = np.asarray(value, dtype=float)
    if I.shape == (3,):
        I = np.diag(I)
    if I.shape != (3, 3) or not np.all(np.isfinite(I)):
        raise InputError(f"{name} must be 3 principal moments or a finite 3x3 matrix, got shape {I.shape}")
    if not np.allclose(I, I.T, rtol=0, atol=1e-12 * max(1.0, np.abs(I).max())):
        raise InputError(f"{name} must be symmetric, got {I.tolist()}")
    I = 0.5 * (I + I.T)
    if np.linalg.eigvalsh(I)[0] <= 0:
        raise InputError(f"{name} must be positive definite, eigenvalues {np.linalg.eigvalsh(I).tolist()}")
    I.setflags(write=False)
    return I


def _axes(name: str, value: Any) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3) (one body-frame unit vector per VSCMG), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite")
    norms = np.linalg.norm(a, axis=1)
    if np.any(np.abs(norms - 1.0) > AXIS_TOL):
        raise InputError(f"{name} must be unit vectors (|g| = 1 to {AXIS_TOL:g}), got norms {norms.tolist()}")
    a = a / norms[:, None]
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class VSCMGParams:
    """Parameters of a rigid spacecraft with N VSCMGs (Table 4.1 for the pyramid).

    Parameters
    ----------
    I_s : array_like, (3,) or (3, 3)
        Hub inertia [I_s] about the system centre of mass, body frame, including the VSCMGs'
        parallel-axis terms (text after (4.11)).
    g_g : array_like, (N, 3)
        Gimbal axes (unit, body frame), N >= 2, not all parallel.
    g_s0 : array_like, (N, 3)
        Spin axes at gamma = 0 (unit, perpendicular to ``g_g``).
    J_s, J_t, J_g : float or (N,)
        VSCMG (gimbal frame + wheel) inertias about g_s, g_t, g_g (4.28); J_s positive, J_t and J_g
        non-negative (``J_t = J_g = 0`` is the velocity-level model of 4.3.1, "transverse and gimbal
        inertias neglected": then :func:`omega_dot` with ``gamma_ddot = 0`` is that model's (4.38)).
    I_Ws : float or (N,), optional
        Wheel spin inertia, ``0 < I_Ws <= J_s``; default ``J_s`` (the assumption after (4.33)).

    Raises
    ------
    ValueError
        Fewer than 2 VSCMGs, non-unit or non-perpendicular axes, all gimbal axes parallel (then
        every spin and transverse axis lies in one plane: no torque is possible along the common
        gimbal axis, [Q] = [D0 D] of (4.66) is rank-deficient at every gimbal angle), non-positive
        J_s or I_Ws (zero wheel inertia), negative J_t or J_g, ``I_Ws > J_s``, or [I_s] not positive
        definite.
    """

    I_s: np.ndarray
    g_g: np.ndarray
    g_s0: np.ndarray
    J_s: np.ndarray
    J_t: np.ndarray
    J_g: np.ndarray
    I_Ws: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "I_s", _inertia3("I_s", self.I_s))
        g_g = _axes("g_g", self.g_g)
        n = g_g.shape[0]
        if n < 2:
            raise InputError(f"a VSCMG cluster needs at least 2 VSCMGs, got N = {n}")
        g_s0 = _axes("g_s0", self.g_s0)
        if g_s0.shape != g_g.shape:
            raise InputError(f"g_s0 must have shape {g_g.shape} like g_g, got {g_s0.shape}")
        dots = np.einsum("ij,ij->i", g_g, g_s0)
        if np.any(np.abs(dots) > AXIS_TOL):
            raise InputError(f"g_s0 must be perpendicular to g_g (|g_g . g_s0| <= {AXIS_TOL:g}), got {dots.tolist()}")
        # exact orthogonality (removes the tolerated residue)
        g_s0 = g_s0 - dots[:, None] * g_g
        g_s0 = g_s0 / np.linalg.norm(g_s0, axis=1)[:, None]
        g_s0.setflags(write=False)
        if np.linalg.matrix_rank(g_g, tol=1e-9) < 2:
            raise InputError("all gimbal axes are parallel: every spin and transverse axis lies in the plane "
                             "normal to them, so [Q] = [D0 D] is rank-deficient (rank 2) at every gimbal angle; "
                             "give at least two non-parallel gimbal axes")
        set_(self, "g_g", g_g)
        set_(self, "g_s0", g_s0)
        set_(self, "J_s", _per_gimbal("J_s", self.J_s, n))
        for k in ("J_t", "J_g"):  # 0 allowed: the velocity-level model of 4.3.1 neglects them
            set_(self, k, _per_gimbal(k, getattr(self, k), n, zero_ok=True))
        I_Ws = self.J_s if self.I_Ws is None else self.I_Ws
        I_Ws = _per_gimbal("I_Ws (wheel spin inertia)", I_Ws, n)
        if np.any(I_Ws > self.J_s * (1 + 1e-15)):
            raise InputError(f"I_Ws must not exceed J_s = I_Gs + I_Ws, got I_Ws={I_Ws.tolist()}, J_s={self.J_s.tolist()}")
        set_(self, "I_Ws", I_Ws)

    @property
    def N(self) -> int:
        """Number of VSCMGs."""
        return int(self.g_g.shape[0])

    @property
    def g_t0(self) -> np.ndarray:
        """Transverse axes at gamma = 0, ``g_t0 = g_g x g_s0`` (N, 3)."""
        return np.cross(self.g_g, self.g_s0)

    @classmethod
    def pyramid(cls, *, I_s: Any = (86.215, 85.070, 113.565), theta: float = np.radians(54.75),
                J_s: Any = 0.13, J_t: Any = 0.04, J_g: Any = 0.03, I_Ws: Any = None) -> "VSCMGParams":
        """The four-VSCMG pyramid of Table 4.1 (defaults: the table's values, see :func:`pyramid_geometry`).

        Note the table's J_t, J_g cannot be built as rigid bodies with J_s = I_Ws (see
        :mod:`eqv.spacecraft`); use :func:`params_from_model` for the MuJoCo model's values.
        """
        g_g, g_s0 = pyramid_geometry(theta)
        return cls(I_s=I_s, g_g=g_g, g_s0=g_s0, J_s=J_s, J_t=J_t, J_g=J_g, I_Ws=I_Ws)

    def replace(self, **changes: Any) -> "VSCMGParams":
        """A copy with some fields changed (validated again)."""
        kw = {k: getattr(self, k) for k in ("I_s", "g_g", "g_s0", "J_s", "J_t", "J_g", "I_Ws")}
        kw.update(changes)
        return VSCMGParams(**kw)


def pyramid_geometry(theta: float = np.radians(54.75)) -> tuple[np.ndarray, np.ndarray]:
    """Gimbal axes and gamma = 0 spin axes of the standard pyramid (REFERENCE.md, Fig 4.3).

    ``g_g = (c,0,s), (-c,0,s), (0,c,s), (0,-c,s)`` and ``g_s0 = (0,1,0), (0,-1,0), (-1,0,0), (1,0,0)``
    with ``c = cos theta, s = sin theta``; with gamma0 = (0, 0, 90, -90) deg all four transverse axes
    lie in the x-z plane (delta = det(D1 D1^T) = 0).

    Returns
    -------
    g_g, g_s0 : ndarray, (4, 3)
    """
    theta = float(theta)
    if not (np.isfinite(theta) and 0 < theta < np.pi / 2):
        raise InputError(f"pyramid skew angle theta must be in (0, pi/2) rad, got {theta!r}")
    c, s = np.cos(theta), np.sin(theta)
    g_g = np.array([[c, 0, s], [-c, 0, s], [0, c, s], [0, -c, s]])
    g_s0 = np.array([[0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, 0]], float)
    return g_g, g_s0


# ----------------------------------------------------------------------------- analytic model
def _per(p: VSCMGParams, name: str, x: npt.ArrayLike) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0 or a.shape[-1] != p.N:
        raise InputError(f"{name} must have shape (..., {p.N}) (one entry per VSCMG), got {a.shape}")
    return a


def _vec3(name: str, x: npt.ArrayLike | None) -> np.ndarray:
    if x is None:
        return np.zeros(3)
    a = np.asarray(x, dtype=float)
    if a.ndim == 0 or a.shape[-1] != 3:
        raise InputError(f"{name} must have shape (..., 3), got {a.shape}")
    return a


def gimbal_frames(p: VSCMGParams, gamma: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 3 x N matrices [G_s], [G_t], [G_g] at gimbal angles ``gamma`` (4.1), (4.2), (4.35).

    Parameters
    ----------
    gamma : array_like, (..., N)

    Returns
    -------
    Gs, Gt, Gg : ndarray, (..., 3, N); column i is the unit vector of VSCMG i in body components.
    """
    g = _per(p, "gamma", gamma)
    c, s = np.cos(g)[..., None, :], np.sin(g)[..., None, :]
    s0, t0 = p.g_s0.T, p.g_t0.T
    Gs = c * s0 + s * t0  # (4.1)
    Gt = -s * s0 + c * t0  # (4.2)
    Gg = np.broadcast_to(p.g_g.T, Gs.shape).copy()
    return Gs, Gt, Gg


def frame_rates(omega: npt.ArrayLike, Gs: np.ndarray, Gt: np.ndarray, Gg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projections omega_s, omega_t, omega_g of omega on each gimbal frame (4.14), each (..., N)."""
    w = np.asarray(omega, dtype=float)[..., :, None]
    return (Gs * w).sum(-2), (Gt * w).sum(-2), (Gg * w).sum(-2)


def total_inertia(p: VSCMGParams, gamma: npt.ArrayLike) -> np.ndarray:
    """[I] = [I_s] + sum_i (J_s g_s g_s^T + J_t g_t g_t^T + J_g g_g g_g^T) (4.36), shape (..., 3, 3)."""
    Gs, Gt, Gg = gimbal_frames(p, gamma)
    # (4.36)
    return (p.I_s + np.einsum("...in,n,...jn->...ij", Gs, p.J_s, Gs) + np.einsum("...in,n,...jn->...ij", Gt, p.J_t, Gt)
            + np.einsum("...in,n,...jn->...ij", Gg, p.J_g, Gg))


def effective_torques(p: VSCMGParams, omega: npt.ArrayLike, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike,
                      Omega: npt.ArrayLike, gamma_ddot: npt.ArrayLike, Omega_dot: npt.ArrayLike
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Effective torques tau_s, tau_t, tau_g of (4.37) (general I_Ws form of (4.32)), each (..., N)."""
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    gdd, Omd = _per(p, "gamma_ddot", gamma_ddot), _per(p, "Omega_dot", Omega_dot)
    Gs, Gt, Gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(_vec3("omega", omega), Gs, Gt, Gg)
    Js, Jt, Jg, Iw = p.J_s, p.J_t, p.J_g, p.I_Ws
    tau_s = Js * gd * wt + Iw * Omd - (Jt - Jg) * wt * gd  # (4.37a)
    tau_t = (Js * ws + Iw * Om) * gd - (Jt + Jg) * ws * gd + Iw * Om * wg  # (4.37b)
    tau_g = Jg * gdd - Iw * Om * wt  # (4.37c)
    return tau_s, tau_t, tau_g


def omega_dot(p: VSCMGParams, omega: npt.ArrayLike, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike,
              Omega: npt.ArrayLike, gamma_ddot: npt.ArrayLike, Omega_dot: npt.ArrayLike,
              L: npt.ArrayLike | None = None) -> np.ndarray:
    """Hub angular acceleration from the equations of motion (4.38), body frame, (..., 3).

    Parameters
    ----------
    omega : (..., 3)
        Body angular velocity omega_B/N.
    gamma, gamma_dot, Omega : (..., N)
        Gimbal angles and rates, wheel rates relative to the gimbal.
    gamma_ddot, Omega_dot : (..., N)
        Gimbal and wheel accelerations (the inputs of (4.38)).
    L : (..., 3), optional
        External torque on the spacecraft, body frame (default 0).
    """
    w = _vec3("omega", omega)
    I = total_inertia(p, gamma)
    Gs, Gt, Gg = gimbal_frames(p, gamma)
    ts, tt, tg = effective_torques(p, w, gamma, gamma_dot, Omega, gamma_ddot, Omega_dot)
    Iw = np.einsum("...ij,...j->...i", I, w)
    rhs = (-np.cross(w, Iw) - np.einsum("...in,...n->...i", Gs, ts) - np.einsum("...in,...n->...i", Gt, tt)
           - np.einsum("...in,...n->...i", Gg, tg) + _vec3("L", L))  # (4.38)
    return np.linalg.solve(I, rhs[..., None])[..., 0]


def motor_torques(p: VSCMGParams, omega: npt.ArrayLike, omega_dot: npt.ArrayLike, gamma: npt.ArrayLike,
                  gamma_dot: npt.ArrayLike, Omega: npt.ArrayLike, gamma_ddot: npt.ArrayLike,
                  Omega_dot: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Gimbal and wheel motor torques (u_g (4.29), u_s (4.26)), each (..., N).

    ``omega_dot`` is the hub's angular acceleration (e.g. from :func:`omega_dot`).
    """
    Gs, Gt, Gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(_vec3("omega", omega), Gs, Gt, Gg)
    wds, _, wdg = frame_rates(_vec3("omega_dot", omega_dot), Gs, Gt, Gg)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    gdd, Omd = _per(p, "gamma_ddot", gamma_ddot), _per(p, "Omega_dot", Omega_dot)
    u_s = p.I_Ws * (Omd + wds + gd * wt)  # (4.26)
    u_g = p.J_g * (wdg + gdd) - (p.J_s - p.J_t) * ws * wt - p.I_Ws * Om * wt  # (4.29)
    return u_g, u_s


def forward_dynamics(p: VSCMGParams, omega: npt.ArrayLike, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike,
                     Omega: npt.ArrayLike, u_g: npt.ArrayLike, u_s: npt.ArrayLike,
                     L: npt.ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Accelerations (omega-dot, gamma-ddot, Omega-dot) produced by motor torques u_g, u_s.

    Eliminates gamma-ddot and Omega-dot from (4.38) with (4.26) and (4.29):
    ``Omega-dot = u_s/I_Ws - g_s.omega-dot - gd w_t``,
    ``gamma-ddot = (u_g + (J_s - J_t) w_s w_t + I_Ws Omega w_t)/J_g - g_g.omega-dot``, leaving
    ``([I_s] + sum((J_s - I_Ws) g_s g_s^T + J_t g_t g_t^T)) omega-dot = rhs``.
    """
    if np.any(p.J_g == 0):
        raise InputError("forward_dynamics needs J_g > 0: with J_g = 0 a gimbal torque does not determine the "
                         "gimbal acceleration (prescribe gimbal rates and use omega_dot instead)")
    w = _vec3("omega", omega)
    Gs, Gt, Gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(w, Gs, Gt, Gg)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    ug, us = _per(p, "u_g", u_g), _per(p, "u_s", u_s)
    Js, Jt, Jg, Iw = p.J_s, p.J_t, p.J_g, p.I_Ws
    A = (p.I_s + np.einsum("...in,n,...jn->...ij", Gs, Js - Iw, Gs) + np.einsum("...in,n,...jn->...ij", Gt, Jt, Gt))
    I = total_inertia(p, gamma)
    Iw_w = np.einsum("...ij,...j->...i", I, w)
    ts = (Js - Iw) * gd * wt + us - (Jt - Jg) * wt * gd  # (4.37a) with (4.26) substituted
    tt = (Js * ws + Iw * Om) * gd - (Jt + Jg) * ws * gd + Iw * Om * wg  # (4.37b)
    tg = ug + (Js - Jt) * ws * wt  # (4.37c) with (4.29) substituted
    rhs = (-np.cross(w, Iw_w) - np.einsum("...in,...n->...i", Gs, ts) - np.einsum("...in,...n->...i", Gt, tt)
           - np.einsum("...in,...n->...i", Gg, tg) + _vec3("L", L))
    wd = np.linalg.solve(A, rhs[..., None])[..., 0]
    wds, _, wdg = frame_rates(wd, Gs, Gt, Gg)
    Omd = us / Iw - wds - gd * wt  # (4.26)
    gdd = (ug + (Js - Jt) * ws * wt + Iw * Om * wt) / Jg - wdg  # (4.29)
    return wd, gdd, Omd


def angular_momentum(p: VSCMGParams, omega: npt.ArrayLike, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike,
                     Omega: npt.ArrayLike) -> np.ndarray:
    """Total angular momentum about the system centre of mass, body components (4.10)-(4.17), (..., 3).

    ``H = [I] omega + sum_i (J_g gd g_g + I_Ws Omega g_s)``.
    """
    w = _vec3("omega", omega)
    Gs, _, Gg = gimbal_frames(p, gamma)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    return (np.einsum("...ij,...j->...i", total_inertia(p, gamma), w) + np.einsum("...in,...n->...i", Gg, p.J_g * gd)
            + np.einsum("...in,...n->...i", Gs, p.I_Ws * Om))  # (4.15) + (4.17)


def kinetic_energy(p: VSCMGParams, omega: npt.ArrayLike, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike,
                   Omega: npt.ArrayLike) -> np.ndarray:
    """Rotational kinetic energy (4.39), shape (...).

    General form: ``1/2 w^T I_s w + 1/2 sum((J_s - I_Ws) w_s^2 + I_Ws (Omega + w_s)^2 + J_t w_t^2
    + J_g (w_g + gd)^2)``; (4.39) as printed is the case J_s = I_Ws.
    """
    w = _vec3("omega", omega)
    Gs, Gt, Gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(w, Gs, Gt, Gg)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    hub = 0.5 * np.einsum("...i,ij,...j->...", w, p.I_s, w)
    return hub + 0.5 * ((p.J_s - p.I_Ws) * ws**2 + p.I_Ws * (Om + ws) ** 2 + p.J_t * wt**2
                        + p.J_g * (wg + gd) ** 2).sum(-1)  # (4.39)


def work_rate(omega: npt.ArrayLike, gamma_dot: npt.ArrayLike, Omega: npt.ArrayLike, u_g: npt.ArrayLike,
              u_s: npt.ArrayLike, L: npt.ArrayLike | None = None) -> np.ndarray:
    """Work rate T-dot = sum_i (gd_i u_g_i + Omega_i u_s_i) + omega . L (4.40), shape (...)."""
    w = _vec3("omega", omega)
    pw = (np.asarray(gamma_dot, float) * np.asarray(u_g, float) + np.asarray(Omega, float) * np.asarray(u_s, float)).sum(-1)
    return pw + (w * _vec3("L", L)).sum(-1)  # (4.40)


def mass_matrix(p: VSCMGParams, gamma: npt.ArrayLike) -> np.ndarray:
    """Mass matrix of the velocities x = (omega, gamma-dot, Omega): T = 1/2 x^T M x, (..., 3+2N, 3+2N).

    Blocks (Appendix B): ``M_ww = [I]`` (4.36), ``M_w,gd_i = J_g g_g``, ``M_w,Omega_i = I_Ws g_s``,
    ``M_gd,gd = diag(J_g)``, ``M_Omega,Omega = diag(I_Ws)``, ``M_gd,Omega = 0``.
    """
    Gs, _, Gg = gimbal_frames(p, gamma)
    n = p.N
    I = total_inertia(p, gamma)
    M = np.zeros(I.shape[:-2] + (3 + 2 * n, 3 + 2 * n))
    M[..., :3, :3] = I
    M[..., :3, 3:3 + n] = Gg * p.J_g
    M[..., :3, 3 + n:] = Gs * p.I_Ws
    M[..., 3:3 + n, :3] = np.swapaxes(M[..., :3, 3:3 + n], -1, -2)
    M[..., 3 + n:, :3] = np.swapaxes(M[..., :3, 3 + n:], -1, -2)
    M[..., 3:3 + n, 3:3 + n] = np.diag(p.J_g)
    M[..., 3 + n:, 3 + n:] = np.diag(p.I_Ws)
    return M


# ----------------------------------------------------------------------------- MuJoCo bridge
def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def params_from_model(model: mujoco.MjModel) -> VSCMGParams:
    """The effective :class:`VSCMGParams` of a compiled ``spacecraft_vscmg``-style model.

    Reads the hub inertia, the gimbal axes (gimbal hinge axes), the gamma = 0 spin axes (wheel hinge
    axes at qpos0 = 0 of the gimbal) and the inertias ``J_s = I_Gs + I_Ws``, ``J_t = I_Gt + I_Wt``,
    ``J_g = I_Gg + I_Wt``, ``I_Ws`` from the bodies, so the analytic model is the MuJoCo model.

    Raises
    ------
    ValueError
        The model does not have the expected structure (hub with a free joint, gimbal{i} children
        with one hinge each, a wheel{i} in each), the bodies' centres of mass do not all coincide
        with the hub's, a gimbal frame is not principal along (g_s, g_t, g_g), or a wheel is not
        axisymmetric about its spin axis.
    """
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HUB_BODY)
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    if bid < 0 or jid < 0 or model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_FREE or model.jnt_bodyid[jid] != bid:
        raise InputError(f"expected a body {HUB_BODY!r} with a free joint {ROOT_JOINT!r} (see eqv.spacecraft)")

    def body_inertia(b: int, R_hb: np.ndarray) -> np.ndarray:
        Ri = _quat_to_mat(model.body_iquat[b])
        return R_hb @ Ri @ np.diag(model.body_inertia[b]) @ Ri.T @ R_hb.T

    def check_com(b: int, R_hb: np.ndarray, p_hb: np.ndarray, what: str) -> None:
        com = p_hb + R_hb @ model.body_ipos[b]
        if np.linalg.norm(com - model.body_ipos[bid]) > 1e-12:
            raise InputError(f"{what} centre of mass {com.tolist()} is not at the hub's {model.body_ipos[bid].tolist()}; "
                             "the analytic model (4.36) needs every VSCMG body at the system centre of mass")

    I_s = body_inertia(bid, np.eye(3))
    g_g, g_s0, Js, Jt, Jg, Iws = [], [], [], [], [], []
    i = 0
    while (gb := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, gimbal_name(i))) >= 0:
        wb = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, wheel_name(i))
        gj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, gimbal_name(i))
        wj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, wheel_name(i))
        if (wb < 0 or gj < 0 or wj < 0 or model.body_parentid[gb] != bid or model.body_parentid[wb] != gb
                or model.jnt_bodyid[gj] != gb or model.jnt_bodyid[wj] != wb
                or model.jnt_type[gj] != mujoco.mjtJoint.mjJNT_HINGE or model.jnt_type[wj] != mujoco.mjtJoint.mjJNT_HINGE
                or model.body_jntnum[gb] != 1 or model.body_jntnum[wb] != 1):
            raise InputError(f"VSCMG {i}: expected hub > {gimbal_name(i)} (one hinge) > {wheel_name(i)} (one hinge)")
        if model.qpos0[model.jnt_qposadr[gj]] != 0:
            raise InputError(f"VSCMG {i}: the gimbal joint's reference angle must be 0 (gamma is measured from qpos 0)")
        R_hg = _quat_to_mat(model.body_quat[gb])
        p_hg = model.body_pos[gb]
        R_hw = R_hg @ _quat_to_mat(model.body_quat[wb])
        p_hw = p_hg + R_hg @ model.body_pos[wb]
        check_com(gb, R_hg, p_hg, gimbal_name(i))
        check_com(wb, R_hw, p_hw, wheel_name(i))
        gg = R_hg @ model.jnt_axis[gj]
        gs = R_hw @ model.jnt_axis[wj]
        gg, gs = gg / np.linalg.norm(gg), gs / np.linalg.norm(gs)
        gt = np.cross(gg, gs)
        F = np.column_stack([gs, gt, gg])
        IG = F.T @ body_inertia(gb, R_hg) @ F
        IW = F.T @ body_inertia(wb, R_hw) @ F
        scale = max(1.0, float(np.abs(IW).max()))
        if np.abs(IG - np.diag(np.diag(IG))).max() > 1e-12 * scale:
            raise InputError(f"VSCMG {i}: gimbal frame inertia is not principal along (g_s, g_t, g_g): {IG.tolist()}")
        if np.abs(IW - np.diag(np.diag(IW))).max() > 1e-12 * scale or abs(IW[1, 1] - IW[2, 2]) > 1e-12 * scale:
            raise InputError(f"VSCMG {i}: wheel inertia must be diag(I_Ws, I_Wt, I_Wt) in the gimbal frame, got {IW.tolist()}")
        g_g.append(gg)
        g_s0.append(gs)
        Js.append(IG[0, 0] + IW[0, 0])
        Jt.append(IG[1, 1] + IW[1, 1])
        Jg.append(IG[2, 2] + IW[2, 2])
        Iws.append(IW[0, 0])
        i += 1
    if i < 2:
        raise InputError(f"expected at least 2 VSCMGs named {gimbal_name(0)}, {gimbal_name(1)}, ..., found {i}")
    return VSCMGParams(I_s=I_s, g_g=np.array(g_g), g_s0=np.array(g_s0), J_s=np.array(Js), J_t=np.array(Jt),
                       J_g=np.array(Jg), I_Ws=np.array(Iws))


@dataclass(frozen=True)
class VSCMGState:
    """The dissertation's state: sigma_BN (MRP, short set), omega_BN (body), gamma, gamma-dot, Omega."""

    sigma: np.ndarray
    omega: np.ndarray
    gamma: np.ndarray
    gamma_dot: np.ndarray
    Omega: np.ndarray


@dataclass(frozen=True)
class MixedDynamics:
    """Result of :meth:`SpacecraftVSCMG.mixed_dynamics`.

    Attributes
    ----------
    u_g, u_s : (N,)
        Gimbal and wheel motor torques that realise the commanded accelerations.
    omega_dot : (3,)
        The hub's resulting angular acceleration (body frame).
    qacc : (nv,)
        All generalised accelerations.
    qfrc : (nv,)
        Generalised force to apply (``qfrc_applied``): the motor torques on the gimbal and wheel
        dofs, the external torque L on the hub's rotational dofs, zero elsewhere.
    """

    u_g: np.ndarray
    u_s: np.ndarray
    omega_dot: np.ndarray
    qacc: np.ndarray
    qfrc: np.ndarray


class SpacecraftVSCMG:
    """Bridge between a compiled spacecraft-with-VSCMGs model and the analytic model.

    Parameters
    ----------
    model : MjModel
        Built by :func:`eqv.spacecraft.spacecraft_vscmg` (or any model with the same names:
        body ``hub`` with free joint ``root``, children ``gimbal{i}`` / ``wheel{i}`` with hinge joints
        of the same names).

    Attributes
    ----------
    params : VSCMGParams
        The model's effective parameters (:func:`params_from_model`).
    N : int
    hub_dofs : (6,) int
        Free-joint dofs 0-5: world linear velocity of the hub origin (0:3), body angular velocity (3:6).
    joint_dofs : (2N,) int
        Dofs 6..nv-1 (gimbal and wheel hinges in MuJoCo order).
    gimbal_dofs, wheel_dofs, gimbal_qpos, wheel_qpos : (N,) int
        MuJoCo dof / qpos addresses of gamma_i and the wheel angles (MuJoCo orders the dofs depth
        first: gimbal0, wheel0, gimbal1, wheel1, ...).
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        if not isinstance(model, mujoco.MjModel):
            raise TypeError(f"model must be a compiled mujoco.MjModel, got {type(model).__name__}")
        self.model = model
        self.params = params_from_model(model)
        self.N = self.params.N
        j = model.joint(ROOT_JOINT)
        self.hub_body = int(model.body(HUB_BODY).id)
        self.root_qpos = int(j.qposadr[0])
        self.hub_dofs = np.arange(int(j.dofadr[0]), int(j.dofadr[0]) + 6)
        self.gimbal_dofs = np.array([model.joint(gimbal_name(i)).dofadr[0] for i in range(self.N)])
        self.wheel_dofs = np.array([model.joint(wheel_name(i)).dofadr[0] for i in range(self.N)])
        self.gimbal_qpos = np.array([model.joint(gimbal_name(i)).qposadr[0] for i in range(self.N)])
        self.wheel_qpos = np.array([model.joint(wheel_name(i)).qposadr[0] for i in range(self.N)])
        if self.hub_dofs[0] != 0 or self.root_qpos != 0:
            raise InputError("the hub's free joint must be the model's first joint (dofs 0-5)")
        self.joint_dofs = np.arange(6, model.nv)  # gimbal and wheel dofs in MuJoCo order
        if model.nv != 6 + 2 * self.N:
            raise InputError(f"expected nv = 6 + 2N = {6 + 2 * self.N}, got {model.nv}")
        self._d = mujoco.MjData(model)
        self._M = np.zeros((model.nv, model.nv))

    # ---------------------------------------------------------------- state maps
    def _qv(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        q, v = np.asarray(qpos, float), np.asarray(qvel, float)
        if q.shape != (self.model.nq,) or v.shape != (self.model.nv,):
            raise InputError(f"qpos/qvel must have shapes ({self.model.nq},)/({self.model.nv},), got {q.shape}/{v.shape}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise InputError("qpos/qvel must be finite")
        return q, v

    def read_state(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> VSCMGState:
        """(sigma, omega, gamma, gamma-dot, Omega) of a MuJoCo state (sigma: short MRP set of qpos[3:7])."""
        q, v = self._qv(qpos, qvel)
        beta = q[self.root_qpos + 3:self.root_qpos + 7]
        beta = beta / np.linalg.norm(beta)
        if beta[0] < 0:
            beta = -beta  # the same attitude; the short MRP set has |sigma| <= 1
        return VSCMGState(sigma=beta[1:] / (1.0 + beta[0]), omega=v[3:6].copy(),  # (2.27)
                          gamma=q[self.gimbal_qpos], gamma_dot=v[self.gimbal_dofs], Omega=v[self.wheel_dofs])

    def state_to_mujoco(self, sigma: npt.ArrayLike, omega: npt.ArrayLike, gamma: npt.ArrayLike,
                        gamma_dot: npt.ArrayLike, Omega: npt.ArrayLike, *, wheel_angles: npt.ArrayLike | None = None,
                        position: npt.ArrayLike = (0.0, 0.0, 0.0), velocity: npt.ArrayLike = (0.0, 0.0, 0.0)
                        ) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) from the dissertation's state (hub position/velocity and wheel angles default 0)."""
        from eqv.attitude import quat_from_mrp

        n = self.N
        q, v = np.zeros(self.model.nq), np.zeros(self.model.nv)
        q[self.root_qpos:self.root_qpos + 3] = np.asarray(position, float)
        q[self.root_qpos + 3:self.root_qpos + 7] = quat_from_mrp(np.asarray(sigma, float))
        v[self.hub_dofs[:3]] = np.asarray(velocity, float)
        v[self.hub_dofs[3:]] = _vec3("omega", omega)
        for name, x, idx, arr in (("gamma", gamma, self.gimbal_qpos, q), ("gamma_dot", gamma_dot, self.gimbal_dofs, v),
                                  ("Omega", Omega, self.wheel_dofs, v),
                                  ("wheel_angles", np.zeros(n) if wheel_angles is None else wheel_angles, self.wheel_qpos, q)):
            a = np.asarray(x, float)
            if a.shape != (n,):
                raise InputError(f"{name} must have shape ({n},), got {a.shape}")
            arr[idx] = a
        return q, v

    # ---------------------------------------------------------------- dynamics through MuJoCo
    def _prepare(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> mujoco.MjData:
        q, v = self._qv(qpos, qvel)
        d = self._d
        d.qpos[:], d.qvel[:] = q, v
        d.qfrc_applied[:] = 0.0
        d.xfrc_applied[:] = 0.0
        d.ctrl[:] = 0.0
        mujoco.mj_fwdPosition(self.model, d)
        mujoco.mj_fwdVelocity(self.model, d)
        mujoco.mj_fullM(self.model, d, self._M)
        return d

    def mixed_dynamics(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike, gamma_ddot: npt.ArrayLike,
                       Omega_dot: npt.ArrayLike, *, L: npt.ArrayLike | None = None) -> MixedDynamics:
        """Motor torques that realise commanded gimbal and wheel accelerations, hub free (MuJoCo's M, bias).

        Partition the dofs into hub (h, free: its generalised force is the external load) and joints
        (j, accelerations prescribed). With ``M qacc + bias = passive + f``:
        ``qacc_h = M_hh^-1 (f_h + passive_h - bias_h - M_hj qacc_j)`` and
        ``f_j = M_jh qacc_h + M_jj qacc_j + bias_j - passive_j``; ``f_j`` are u_g, u_s (= (4.29), (4.26)).

        Parameters
        ----------
        qpos, qvel : MuJoCo state.
        gamma_ddot, Omega_dot : (N,)
            Commanded gimbal and wheel (relative) accelerations.
        L : (3,), optional
            External torque on the hub, body frame (default 0); no external force.
        """
        n = self.N
        gdd, Omd = np.asarray(gamma_ddot, float), np.asarray(Omega_dot, float)
        if gdd.shape != (n,) or Omd.shape != (n,):
            raise InputError(f"gamma_ddot and Omega_dot must have shape ({n},), got {gdd.shape}, {Omd.shape}")
        d = self._prepare(qpos, qvel)
        M = self._M
        f = np.zeros(self.model.nv)
        if L is not None:
            f[3:6] = _vec3("L", L)  # free-joint rotational generalised force = body-frame torque
        a = np.zeros(self.model.nv)
        a[self.gimbal_dofs], a[self.wheel_dofs] = gdd, Omd
        net = d.qfrc_passive - d.qfrc_bias
        # hub dofs 0:6 free, joint dofs 6:nv prescribed
        a[:6] = np.linalg.solve(M[:6, :6], f[:6] + net[:6] - M[:6, 6:] @ a[6:])
        f[6:] = M[6:, :6] @ a[:6] + M[6:, 6:] @ a[6:] - net[6:]
        return MixedDynamics(u_g=f[self.gimbal_dofs], u_s=f[self.wheel_dofs],
                             omega_dot=a[3:6].copy(), qacc=a, qfrc=f)

    def joint_force(self, u_g: npt.ArrayLike, u_s: npt.ArrayLike, *, L: npt.ArrayLike | None = None) -> np.ndarray:
        """The (nv,) generalised force (for ``qfrc_applied``) of motor torques u_g, u_s and hub torque L (body)."""
        n = self.N
        ug, us = np.asarray(u_g, float), np.asarray(u_s, float)
        if ug.shape != (n,) or us.shape != (n,):
            raise InputError(f"u_g and u_s must have shape ({n},), got {ug.shape}, {us.shape}")
        f = np.zeros(self.model.nv)
        f[self.gimbal_dofs], f[self.wheel_dofs] = ug, us
        f[self.hub_dofs[3:]] = _vec3("L", L)
        return f

    def forward(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike, qfrc: npt.ArrayLike) -> np.ndarray:
        """MuJoCo's qacc = M^-1 (qfrc + passive - bias) for the applied generalised force ``qfrc`` (nv,).

        Uses mj_fwdPosition / mj_fwdVelocity / mj_solveM on a private MjData (no mj_forward, so it is
        safe inside a control callback; the model has no constraints).
        """
        f = np.asarray(qfrc, float)
        if f.shape != (self.model.nv,):
            raise InputError(f"qfrc must have shape ({self.model.nv},), got {f.shape}")
        d = self._prepare(qpos, qvel)
        rhs = (f + d.qfrc_passive - d.qfrc_bias)[None, :].copy()
        out = np.zeros_like(rhs)
        mujoco.mj_solveM(self.model, d, out, rhs)
        return out[0]

    def mass_matrix(self, qpos: npt.ArrayLike) -> np.ndarray:
        """MuJoCo's dense M (nv, nv) at ``qpos``."""
        self._prepare(qpos, np.zeros(self.model.nv))
        return self._M.copy()

    def angular_momentum(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> np.ndarray:
        """MuJoCo's inertial angular momentum about the system centre of mass, world frame (mj_subtreeVel)."""
        q, v = self._qv(qpos, qvel)
        d = self._d
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)
        mujoco.mj_comVel(self.model, d)
        mujoco.mj_subtreeVel(self.model, d)
        return d.subtree_angmom[self.hub_body].copy()

    def hub_dcm_NB(self, qpos: npt.ArrayLike) -> np.ndarray:
        """[NB] of the hub (body to world) from qpos."""
        q = np.asarray(qpos, float)
        quat = q[self.root_qpos + 3:self.root_qpos + 7]
        return _quat_to_mat(quat / np.linalg.norm(quat))

    def kinetic_energy(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> float:
        """MuJoCo's kinetic energy (mj_energyVel), translation of the hub included."""
        q, v = self._qv(qpos, qvel)
        d = self._d
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_fwdPosition(self.model, d)
        mujoco.mj_energyVel(self.model, d)
        return float(d.energy[1])
