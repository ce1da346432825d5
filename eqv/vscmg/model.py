"""The analytic model of a rigid spacecraft with N variable-speed CMGs (Schaub 1998, 4.1), numpy only.

:class:`VSCMGParams` (hub inertia, gimbal geometry, VSCMG inertias), gimbal frames (4.1)-(4.2)/(4.35),
total inertia (4.36), equations of motion (4.37)-(4.38), motor torques u_s (4.26) and u_g (4.29),
forward dynamics from motor torques, angular momentum (4.10)-(4.17), kinetic energy (4.39), the
signed power T-dot of (4.40) (:func:`power`) and the Lagrangian mass matrix of
(omega, gamma-dot, Omega) (Appendix B). The MuJoCo side is :mod:`eqv.vscmg.bridge`.

Example
-------
>>> import numpy as np
>>> from eqv.vscmg import VSCMGParams, gimbal_frames, omega_dot
>>> p = VSCMGParams.pyramid()
>>> gs, gt, gg = gimbal_frames(p, np.zeros(4))      # rows: (N, 3), row i = axis of VSCMG i
>>> gs.shape
(4, 3)
>>> wd = omega_dot(p, [0.01, 0.0, 0.0], np.zeros(4), np.zeros(4), np.full(4, 14.4), np.zeros(4), np.full(4, 0.1))

Conventions
-----------
* All vectors are in body (hub) components ``B``; ``omega = omega_B/N``.
* Gimbal frames are **rows**: ``g_g``, ``g_s0``, ``g_t0`` are ``(N, 3)`` and :func:`gimbal_frames`
  returns ``(..., N, 3)`` arrays (row i = unit vector of VSCMG i, leading batch axes), the layout of
  :mod:`controllers.vscmg`. The dissertation's 3 x N matrices [G_s], [G_t], [G_g] (4.35) are their
  transposes, ``np.swapaxes(Gs, -1, -2)``.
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

Two work rates appear in chapter IV, under two names: :func:`power` is (4.40), the signed rate of
change of the kinetic energy ``T-dot = sum(gd u_g + Omega u_s) + omega . L``;
:func:`controllers.vscmg.absolute_work_rate` is (4.96), ``sum |Omega u_s| + |gd u_g|``, the
energy-use measure of the steering comparisons.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from eqv.errors import InputError

__all__ = [
    "VSCMGParams",
    "VSCMGState",
    "pyramid_geometry",
    "gimbal_frames",
    "frame_rates",
    "total_inertia",
    "inertia_rate",
    "effective_torques",
    "omega_dot",
    "motor_torques",
    "forward_dynamics",
    "angular_momentum",
    "kinetic_energy",
    "power",
    "mass_matrix",
]

#: Tolerance for unit length / orthogonality of given axes.
AXIS_TOL = 1e-9


# ----------------------------------------------------------------------------- parameters
def _per_gimbal(name: str, value: Any, n: int, *, zero_ok: bool = False) -> np.ndarray:
    arr = np.array(value, dtype=float)  # a copy: it is made read-only below
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"{name} must be a scalar or have {n} entries (one per VSCMG), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name} must be finite, got {arr.tolist()}")
    if zero_ok and (arr < 0).any():
        raise InputError(f"{name} must be non-negative, got {arr.tolist()}")
    if not zero_ok and (arr <= 0).any():
        raise InputError(f"{name} must be positive, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _inertia3(name: str, value: Any) -> np.ndarray:
    A = np.asarray(value, dtype=float)
    if A.shape == (3,):
        A = np.diag(A)
    if A.shape != (3, 3) or not np.isfinite(A).all():
        raise InputError(f"{name} must be 3 principal moments or a finite 3x3 matrix, got shape {A.shape}")
    if not np.allclose(A, A.T, rtol=0, atol=1e-12 * max(1.0, np.abs(A).max())):
        raise InputError(f"{name} must be symmetric, got {A.tolist()}")
    A = 0.5 * (A + A.T)
    if np.linalg.eigvalsh(A)[0] <= 0:
        raise InputError(f"{name} must be positive definite, eigenvalues {np.linalg.eigvalsh(A).tolist()}")
    A.setflags(write=False)
    return A


def _axes(name: str, value: Any) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3) (one body-frame unit vector per VSCMG), got {a.shape}")
    if not np.isfinite(a).all():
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
    I_Ws: np.ndarray = field(default=None)  # type: ignore[arg-type]  # None: J_s (set in __post_init__)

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
            raise InputError(
                "all gimbal axes are parallel: every spin and transverse axis lies in the plane "
                "normal to them, so [Q] = [D0 D] is rank-deficient (rank 2) at every gimbal angle; "
                "give at least two non-parallel gimbal axes"
            )
        set_(self, "g_g", g_g)
        set_(self, "g_s0", g_s0)
        set_(self, "J_s", _per_gimbal("J_s", self.J_s, n))
        for k in ("J_t", "J_g"):  # 0 allowed: the velocity-level model of 4.3.1 neglects them
            set_(self, k, _per_gimbal(k, getattr(self, k), n, zero_ok=True))
        I_Ws = self.J_s if self.I_Ws is None else self.I_Ws
        I_Ws = _per_gimbal("I_Ws (wheel spin inertia)", I_Ws, n)
        if np.any(I_Ws > self.J_s * (1 + 1e-15)):
            raise InputError(
                f"I_Ws must not exceed J_s = I_Gs + I_Ws, got I_Ws={I_Ws.tolist()}, J_s={self.J_s.tolist()}"
            )
        set_(self, "I_Ws", I_Ws)
        g_t0 = np.cross(g_g, g_s0)  # computed once: the frames (4.1), (4.2) read it at every evaluation
        g_t0.setflags(write=False)
        set_(self, "_g_t0", g_t0)
        set_(self, "_gg", {})  # gimbal_frames' read-only g_g rows per batch shape

    @property
    def N(self) -> int:
        """Number of VSCMGs."""
        return int(self.g_g.shape[0])

    @property
    def g_t0(self) -> np.ndarray:
        """Transverse axes at gamma = 0, ``g_t0 = g_g x g_s0`` (N, 3)."""
        return self._g_t0  # type: ignore[attr-defined]  # set in __post_init__

    @classmethod
    def pyramid(
        cls,
        *,
        I_s: Any = (86.215, 85.070, 113.565),
        theta: float = np.radians(54.75),
        J_s: Any = 0.13,
        J_t: Any = 0.04,
        J_g: Any = 0.03,
        I_Ws: Any = None,
    ) -> "VSCMGParams":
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


@dataclass(frozen=True)
class VSCMGState:
    """The dissertation's state: sigma_BN (MRP, short set), omega_BN (body), gamma, gamma-dot, Omega."""

    sigma: np.ndarray
    omega: np.ndarray
    gamma: np.ndarray
    gamma_dot: np.ndarray
    Omega: np.ndarray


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


def _columns(G: np.ndarray) -> np.ndarray:
    """The dissertation's 3 x N matrix [G] (4.35) of a row-wise (..., N, 3) frame array (a view)."""
    return np.swapaxes(G, -1, -2)


def _rows(G: np.ndarray) -> np.ndarray:
    """The row-wise (..., N, 3) view of a 3 x N matrix (the inverse of :func:`_columns`)."""
    return np.swapaxes(G, -1, -2)


def gimbal_frames(p: VSCMGParams, gamma: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spin, transverse and gimbal axes g_s, g_t, g_g of every VSCMG at gimbal angles ``gamma`` (4.1), (4.2).

    Parameters
    ----------
    p : VSCMGParams
    gamma : array_like, (..., N)
        Gimbal angles (rad), measured from ``g_s0`` about ``g_g``.

    Returns
    -------
    gs, gt, gg : ndarray, (..., N, 3)
        Row i is the body-frame unit vector of VSCMG i (the transposes are [G_s], [G_t], [G_g] of (4.35)).
    """
    g = _per(p, "gamma", gamma)
    c, s = np.cos(g)[..., :, None], np.sin(g)[..., :, None]
    gs = c * p.g_s0 + s * p.g_t0  # (4.1)
    gt = -s * p.g_s0 + c * p.g_t0  # (4.2)
    # g_g does not turn with gamma. Built as the transpose of a C-ordered [G_g] copy: the memory layout
    # (hence the BLAS rounding of products such as gg @ omega) of the frames the chapter-4 results were
    # produced with, so they stay bit-for-bit reproducible
    batch = gs.shape[:-2]
    gg = p._gg.get(batch)  # type: ignore[attr-defined]
    if gg is None:
        gg = _rows(np.broadcast_to(_rows(p.g_g), batch + (3, p.N)).copy())
        gg.setflags(write=False)  # shared by every call with this batch shape
        if len(p._gg) < 8:  # type: ignore[attr-defined]
            p._gg[batch] = gg  # type: ignore[attr-defined]
    return gs, gt, gg


def frame_rates(
    omega: npt.ArrayLike, gs: np.ndarray, gt: np.ndarray, gg: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projections omega_s, omega_t, omega_g of omega on each gimbal frame, each (..., N).

    Parameters
    ----------
    omega : array_like, (..., 3)
    gs, gt, gg : ndarray, (..., N, 3)
        Row-wise gimbal frames (:func:`gimbal_frames`).
    """
    w = np.asarray(omega, dtype=float)[..., None, :]
    return (gs * w).sum(-1), (gt * w).sum(-1), (gg * w).sum(-1)  # (4.14)


def total_inertia(p: VSCMGParams, gamma: npt.ArrayLike) -> np.ndarray:
    """Total inertia [I] of hub and VSCMGs at gimbal angles ``gamma``, shape (..., 3, 3).

    ``[I] = [I_s] + sum_i (J_s g_s g_s^T + J_t g_t g_t^T + J_g g_g g_g^T)``.
    """
    gs, gt, gg = gimbal_frames(p, gamma)
    # (4.36)
    return (
        p.I_s
        + np.einsum("...ni,n,...nj->...ij", gs, p.J_s, gs)
        + np.einsum("...ni,n,...nj->...ij", gt, p.J_t, gt)
        + np.einsum("...ni,n,...nj->...ij", gg, p.J_g, gg)
    )


def inertia_rate(p: VSCMGParams, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike) -> np.ndarray:
    """Body-frame derivative of the total inertia, shape (..., 3, 3).

    ``d/dt_B [I] = sum_i gamma_dot_i (J_s - J_t) (g_s g_t^T + g_t g_s^T)`` ((4.48) corrected: the print's
    ``g_t^T g_s^T`` is ``g_t g_s^T``, docs/reference.md).
    """
    gs, gt, _ = gimbal_frames(p, gamma)
    c = np.asarray(gamma_dot, float) * (p.J_s - p.J_t)
    # (4.48)
    return np.einsum("...n,...ni,...nj->...ij", c, gs, gt) + np.einsum("...n,...ni,...nj->...ij", c, gt, gs)


def effective_torques(
    p: VSCMGParams,
    omega: npt.ArrayLike,
    gamma: npt.ArrayLike,
    gamma_dot: npt.ArrayLike,
    Omega: npt.ArrayLike,
    gamma_ddot: npt.ArrayLike,
    Omega_dot: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Effective torques tau_s, tau_t, tau_g of (4.37) (general I_Ws form of (4.32)), each (..., N)."""
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    gdd, Omd = _per(p, "gamma_ddot", gamma_ddot), _per(p, "Omega_dot", Omega_dot)
    gs, gt, gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(_vec3("omega", omega), gs, gt, gg)
    Js, Jt, Jg, Iw = p.J_s, p.J_t, p.J_g, p.I_Ws
    tau_s = Js * gd * wt + Iw * Omd - (Jt - Jg) * wt * gd  # (4.37a)
    tau_t = (Js * ws + Iw * Om) * gd - (Jt + Jg) * ws * gd + Iw * Om * wg  # (4.37b)
    tau_g = Jg * gdd - Iw * Om * wt  # (4.37c)
    return tau_s, tau_t, tau_g


def omega_dot(
    p: VSCMGParams,
    omega: npt.ArrayLike,
    gamma: npt.ArrayLike,
    gamma_dot: npt.ArrayLike,
    Omega: npt.ArrayLike,
    gamma_ddot: npt.ArrayLike,
    Omega_dot: npt.ArrayLike,
    L: npt.ArrayLike | None = None,
) -> np.ndarray:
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
    I_tot = total_inertia(p, gamma)
    gs, gt, gg = gimbal_frames(p, gamma)
    ts, tt, tg = effective_torques(p, w, gamma, gamma_dot, Omega, gamma_ddot, Omega_dot)
    Iw = np.einsum("...ij,...j->...i", I_tot, w)
    rhs = (
        -np.cross(w, Iw)
        - np.einsum("...ni,...n->...i", gs, ts)
        - np.einsum("...ni,...n->...i", gt, tt)
        - np.einsum("...ni,...n->...i", gg, tg)
        + _vec3("L", L)
    )  # (4.38)
    return np.linalg.solve(I_tot, rhs[..., None])[..., 0]


def motor_torques(
    p: VSCMGParams,
    omega: npt.ArrayLike,
    omega_dot: npt.ArrayLike,
    gamma: npt.ArrayLike,
    gamma_dot: npt.ArrayLike,
    Omega: npt.ArrayLike,
    gamma_ddot: npt.ArrayLike,
    Omega_dot: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """Gimbal and wheel motor torques (u_g (4.29), u_s (4.26)), each (..., N).

    ``omega_dot`` is the hub's angular acceleration (e.g. from :func:`omega_dot`).
    """
    gs, gt, gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(_vec3("omega", omega), gs, gt, gg)
    wds, _, wdg = frame_rates(_vec3("omega_dot", omega_dot), gs, gt, gg)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    gdd, Omd = _per(p, "gamma_ddot", gamma_ddot), _per(p, "Omega_dot", Omega_dot)
    u_s = p.I_Ws * (Omd + wds + gd * wt)  # (4.26)
    u_g = p.J_g * (wdg + gdd) - (p.J_s - p.J_t) * ws * wt - p.I_Ws * Om * wt  # (4.29)
    return u_g, u_s


def forward_dynamics(
    p: VSCMGParams,
    omega: npt.ArrayLike,
    gamma: npt.ArrayLike,
    gamma_dot: npt.ArrayLike,
    Omega: npt.ArrayLike,
    u_g: npt.ArrayLike,
    u_s: npt.ArrayLike,
    L: npt.ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Accelerations (omega-dot, gamma-ddot, Omega-dot) produced by motor torques u_g, u_s.

    Eliminates gamma-ddot and Omega-dot from (4.38) with (4.26) and (4.29):
    ``Omega-dot = u_s/I_Ws - g_s.omega-dot - gd w_t``,
    ``gamma-ddot = (u_g + (J_s - J_t) w_s w_t + I_Ws Omega w_t)/J_g - g_g.omega-dot``, leaving
    ``([I_s] + sum((J_s - I_Ws) g_s g_s^T + J_t g_t g_t^T)) omega-dot = rhs``.
    """
    if (p.J_g == 0).any():
        raise InputError(
            "forward_dynamics needs J_g > 0: with J_g = 0 a gimbal torque does not determine the "
            "gimbal acceleration (prescribe gimbal rates and use omega_dot instead)"
        )
    w = _vec3("omega", omega)
    gs, gt, gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(w, gs, gt, gg)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    ug, us = _per(p, "u_g", u_g), _per(p, "u_s", u_s)
    Js, Jt, Jg, Iw = p.J_s, p.J_t, p.J_g, p.I_Ws
    A = p.I_s + np.einsum("...ni,n,...nj->...ij", gs, Js - Iw, gs) + np.einsum("...ni,n,...nj->...ij", gt, Jt, gt)
    I_tot = total_inertia(p, gamma)
    Iw_w = np.einsum("...ij,...j->...i", I_tot, w)
    ts = (Js - Iw) * gd * wt + us - (Jt - Jg) * wt * gd  # (4.37a) with (4.26) substituted
    tt = (Js * ws + Iw * Om) * gd - (Jt + Jg) * ws * gd + Iw * Om * wg  # (4.37b)
    tg = ug + (Js - Jt) * ws * wt  # (4.37c) with (4.29) substituted
    rhs = (
        -np.cross(w, Iw_w)
        - np.einsum("...ni,...n->...i", gs, ts)
        - np.einsum("...ni,...n->...i", gt, tt)
        - np.einsum("...ni,...n->...i", gg, tg)
        + _vec3("L", L)
    )
    wd = np.linalg.solve(A, rhs[..., None])[..., 0]
    wds, _, wdg = frame_rates(wd, gs, gt, gg)
    Omd = us / Iw - wds - gd * wt  # (4.26)
    gdd = (ug + (Js - Jt) * ws * wt + Iw * Om * wt) / Jg - wdg  # (4.29)
    return wd, gdd, Omd


def angular_momentum(
    p: VSCMGParams, omega: npt.ArrayLike, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike, Omega: npt.ArrayLike
) -> np.ndarray:
    """Total angular momentum about the system centre of mass, body components (4.10)-(4.17), (..., 3).

    ``H = [I] omega + sum_i (J_g gd g_g + I_Ws Omega g_s)``.
    """
    w = _vec3("omega", omega)
    gs, _, gg = gimbal_frames(p, gamma)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    return (
        np.einsum("...ij,...j->...i", total_inertia(p, gamma), w)
        + np.einsum("...ni,...n->...i", gg, p.J_g * gd)
        + np.einsum("...ni,...n->...i", gs, p.I_Ws * Om)
    )  # (4.15) + (4.17)


def kinetic_energy(
    p: VSCMGParams, omega: npt.ArrayLike, gamma: npt.ArrayLike, gamma_dot: npt.ArrayLike, Omega: npt.ArrayLike
) -> np.ndarray:
    """Rotational kinetic energy (4.39), shape (...).

    General form: ``1/2 w^T I_s w + 1/2 sum((J_s - I_Ws) w_s^2 + I_Ws (Omega + w_s)^2 + J_t w_t^2
    + J_g (w_g + gd)^2)``; (4.39) as printed is the case J_s = I_Ws.
    """
    w = _vec3("omega", omega)
    gs, gt, gg = gimbal_frames(p, gamma)
    ws, wt, wg = frame_rates(w, gs, gt, gg)
    gd, Om = _per(p, "gamma_dot", gamma_dot), _per(p, "Omega", Omega)
    hub = 0.5 * np.einsum("...i,ij,...j->...", w, p.I_s, w)
    return hub + 0.5 * (
        (p.J_s - p.I_Ws) * ws**2 + p.I_Ws * (Om + ws) ** 2 + p.J_t * wt**2 + p.J_g * (wg + gd) ** 2
    ).sum(-1)  # (4.39)


def power(
    omega: npt.ArrayLike,
    gamma_dot: npt.ArrayLike,
    Omega: npt.ArrayLike,
    u_g: npt.ArrayLike,
    u_s: npt.ArrayLike,
    L: npt.ArrayLike | None = None,
) -> np.ndarray:
    """Signed power into the system, the kinetic-energy rate T-dot of (4.40), shape (...).

    ``T-dot = sum_i (gd_i u_g_i + Omega_i u_s_i) + omega . L``: positive when the motors and the
    external torque add energy. Not the (4.96) work rate of the steering comparisons, which sums
    absolute values (:func:`controllers.vscmg.absolute_work_rate`).

    Parameters
    ----------
    omega : array_like, (..., 3)
        Body angular velocity.
    gamma_dot, Omega : array_like, (..., N)
        Gimbal rates and wheel rates (relative to the gimbal).
    u_g, u_s : array_like, (..., N)
        Gimbal and wheel motor torques.
    L : array_like, (..., 3), optional
        External torque on the spacecraft, body frame (default 0).
    """
    w = _vec3("omega", omega)
    pw = (
        np.asarray(gamma_dot, float) * np.asarray(u_g, float) + np.asarray(Omega, float) * np.asarray(u_s, float)
    ).sum(-1)
    return pw + (w * _vec3("L", L)).sum(-1)  # (4.40)


def mass_matrix(p: VSCMGParams, gamma: npt.ArrayLike) -> np.ndarray:
    """Mass matrix of the velocities x = (omega, gamma-dot, Omega): T = 1/2 x^T M x, (..., 3+2N, 3+2N).

    Blocks (Appendix B): ``M_ww = [I]`` (4.36), ``M_w,gd_i = J_g g_g``, ``M_w,Omega_i = I_Ws g_s``,
    ``M_gd,gd = diag(J_g)``, ``M_Omega,Omega = diag(I_Ws)``, ``M_gd,Omega = 0``.
    """
    gs, _, gg = gimbal_frames(p, gamma)
    n = p.N
    I_tot = total_inertia(p, gamma)
    M = np.zeros(I_tot.shape[:-2] + (3 + 2 * n, 3 + 2 * n))
    M[..., :3, :3] = I_tot
    M[..., :3, 3 : 3 + n] = _columns(gg) * p.J_g
    M[..., :3, 3 + n :] = _columns(gs) * p.I_Ws
    M[..., 3 : 3 + n, :3] = np.swapaxes(M[..., :3, 3 : 3 + n], -1, -2)
    M[..., 3 + n :, :3] = np.swapaxes(M[..., :3, 3 + n :], -1, -2)
    M[..., 3 : 3 + n, 3 : 3 + n] = np.diag(p.J_g)
    M[..., 3 + n :, 3 + n :] = np.diag(p.I_Ws)
    return M
