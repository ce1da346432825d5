"""The velocity-level VSCMG model of section 4.3.1, an ODE model run by :func:`eqv.sim.simulate`.

The dissertation's own simulation of the velocity steering law: (4.38) with the transverse and gimbal
inertias neglected (J_t = J_g = 0), the law's gimbal rates and wheel accelerations imposed (no servo,
no motor dynamics). State ``y = (sigma, omega, gamma, Omega)``; no MuJoCo positions (``q`` of size 0).
After each RK4 step sigma switches to the shadow set (2.36) when |sigma| > 1
(:meth:`VelocityLevelModel.after_step`).

The same laws as on MuJoCo drive it (:mod:`eqv.vscmg.closed_loop`), so the two can be compared.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from controllers import vscmg as laws
from eqv import attitude as att
from eqv.errors import InputError
from eqv.sim import simulate
from eqv.vscmg import kernels
from eqv.vscmg.closed_loop import Command, Law, command_at
from eqv.vscmg.model import VSCMGParams, VSCMGState, gimbal_frames

__all__ = ["velocity_level_rhs", "VelocityLevelModel", "run_velocity_level"]


def velocity_level_rhs(
    I_s: np.ndarray,
    Js: np.ndarray,
    gs: np.ndarray,
    gt: np.ndarray,
    gg: np.ndarray,
    omega: np.ndarray,
    Omega: np.ndarray,
    gamma_dot: np.ndarray,
    Omega_dot: np.ndarray,
    L: np.ndarray | None = None,
) -> np.ndarray:
    """omega-dot of (4.38) with J_t = J_g = 0 (section 4.3.1's simplified model), body frame.

    ``[I] = [I_s] + sum J_s g_s g_s^T`` (4.36); ``tau_s = J_s(Omega_dot + gd w_t)``,
    ``tau_t = J_s (Omega + w_s) gd + J_s Omega w_g``, ``tau_g = -J_s Omega w_t`` (4.37).

    Parameters
    ----------
    I_s : ndarray, (3, 3)
        Hub inertia.
    Js : ndarray, (N,)
        Spin inertias (the wheel spin inertia I_Ws = J_s of the model).
    gs, gt, gg : ndarray, (N, 3)
        Row-wise gimbal frames (:func:`~eqv.vscmg.model.gimbal_frames`).
    omega : ndarray, (3,)
    Omega, gamma_dot, Omega_dot : ndarray, (N,)
        Wheel rates, imposed gimbal rates and imposed wheel accelerations.
    L : ndarray, (3,), optional
        External torque, body frame.
    """
    ws, wt, wg = gs @ omega, gt @ omega, gg @ omega
    I_tot = I_s + (gs.T * Js) @ gs  # (4.36), J_t = J_g = 0
    tau_s = Js * (Omega_dot + gamma_dot * wt)  # (4.37a)
    tau_t = Js * (Omega + ws) * gamma_dot + Js * Omega * wg  # (4.37b)
    tau_g = -Js * Omega * wt  # (4.37c)
    rhs = -np.cross(omega, I_tot @ omega) - gs.T @ tau_s - gt.T @ tau_t - gg.T @ tau_g  # (4.38)
    if L is not None:
        rhs = rhs + L
    return np.linalg.solve(I_tot, rhs)


class VelocityLevelModel:
    """The velocity-level model as an :class:`~eqv.sim.ODEModel` (no positions: ``q0 = np.zeros(0)``).

    Parameters
    ----------
    params : VSCMGParams
        Hub inertia, geometry and J_s; J_t and J_g are ignored (taken as 0).
    law : Law
        A velocity-type law (its :class:`~eqv.vscmg.closed_loop.Command` has ``gamma_dot``).
    L : array_like, (3,), optional
        Constant external torque on the hub, body frame.

    Notes
    -----
    ``y = (sigma, omega, gamma, Omega)``, length 6 + 2N; ``velocity(y)`` is omega and the recorded
    ``tau`` is the external torque L (zero by default).
    """

    system = None

    def __init__(self, params: VSCMGParams, law: Law, L: npt.ArrayLike | None = None) -> None:
        self.params, self.law = params, law
        self.N = params.N
        self.I_s, self.Js = np.ascontiguousarray(params.I_s, dtype=float), np.asarray(params.J_s)
        self.L = np.zeros(3) if L is None else np.array(L, dtype=float)
        if self.L.shape != (3,):
            raise InputError(f"L must be a (3,) body-frame torque, got shape {self.L.shape}")
        self._zero = np.zeros(self.N)
        self._frames = (np.ascontiguousarray(params.g_s0, float), params.g_t0, np.ascontiguousarray(params.g_g, float))

    def state(
        self, sigma: npt.ArrayLike, omega: npt.ArrayLike, gamma: npt.ArrayLike, Omega: npt.ArrayLike
    ) -> np.ndarray:
        """The ODE state y = (sigma, omega, gamma, Omega)."""
        y = np.concatenate([sigma, omega, gamma, Omega]).astype(float)
        if y.shape != (6 + 2 * self.N,):
            raise InputError(
                f"sigma, omega (3 each) and gamma, Omega ({self.N} each) give a state of length "
                f"{6 + 2 * self.N}, got {y.shape}"
            )
        return y

    def split(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(sigma, omega, gamma, Omega) views of y."""
        n = self.N
        return y[:3], y[3:6], y[6 : 6 + n], y[6 + n :]

    def evaluate(self, y: np.ndarray, t: float = 0.0) -> tuple[np.ndarray, Command, np.ndarray]:
        """(y-dot, the law's command, omega-dot) at y and time t; the law sees the imposed gimbal rates as 0."""
        s, w, g, Om = self.split(y)
        cmd = command_at(self.law, t, VSCMGState(s, w, g, self._zero, Om))
        if cmd.gamma_dot is None:
            raise InputError("the velocity-level model needs a velocity-type law (a command with gamma_dot)")
        # the compiled face of velocity_level_rhs and (2.41)
        sd, wd = kernels.velocity_level_rates(
            self.I_s, *self._frames, self.Js, s, w, g, Om, cmd.gamma_dot, cmd.Omega_dot, self.L
        )
        return np.concatenate([sd, wd, cmd.gamma_dot, cmd.Omega_dot]), cmd, wd

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(omega, y-dot) at y."""
        return y[3:6], self.evaluate(y, t)[0]

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Switch sigma to the shadow set (2.36) when |sigma| > 1."""
        if y[:3] @ y[:3] > 1.0:
            y = y.copy()
            y[:3] = att.mrp_shadow(y[:3])  # (2.36)
        return y

    def velocity(self, y: np.ndarray) -> np.ndarray:
        """The hub's body angular velocity omega."""
        return y[3:6]

    def tau(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The external torque on the hub (body frame)."""
        return self.L


def run_velocity_level(
    params: VSCMGParams,
    law: Law,
    *,
    sigma0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    gamma0: npt.ArrayLike,
    Omega0: npt.ArrayLike,
    t_final: float,
    dt: float,
    record_every: int,
    K: float,
    P: npt.ArrayLike,
    progress: bool = False,
    label: str = "velocity_level",
) -> dict[str, np.ndarray]:
    """Fixed-step RK4 (:func:`eqv.sim.simulate`) of the velocity-level model driven by ``law``.

    Parameters
    ----------
    params : VSCMGParams
    law : Law
        A velocity-type law.
    sigma0, omega0 : array_like, (3,)
    gamma0, Omega0 : array_like, (N,)
        Initial state.
    t_final, dt : float
        End time and RK4 step (s).
    record_every : int
        Record every k-th step (and the initial and final states).
    K, P : float, array_like (3,)
        The regulator's gains, for the recorded Lyapunov function ``V`` (4.58) and its design rate
        ``Vdot_design = -omega^T [P] omega`` (4.49).
    progress : bool
        Show a progress bar.
    label : str
        The run's name.

    Returns
    -------
    dict of str -> ndarray
        The names of :func:`~eqv.vscmg.closed_loop.run_mujoco` that the model has (``t, sigma, omega,
        gamma, gamma_dot, Omega, L_r, L_a, u_s, u_g, delta, O, work_rate_abs, Omega_dot``; ``gamma_dot``
        is the imposed rate) and ``V``, ``Vdot_design``; motor torques from (4.26)/(4.29) with J_t = J_g = 0.
    """
    model = VelocityLevelModel(params, law)
    I_s, Js = model.I_s, model.Js
    K, Pm = float(K), np.diag(np.asarray(P, float))

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, y: Any) -> dict[str, Any]:
        _, cmd, wd = model.evaluate(y, t)
        assert cmd.gamma_dot is not None  # the model refuses laws without gimbal rates
        s, w, g, Om = model.split(y)
        gs, gt, gg = gimbal_frames(params, g)
        wt = gt @ w
        u_s = Js * (cmd.Omega_dot + gs @ wd + cmd.gamma_dot * wt)  # (4.26)
        u_g = -Js * (gs @ w) * wt - Js * Om * wt  # (4.29) with J_t = J_g = 0
        I_tot = I_s + (gs.T * Js) @ gs  # (4.36)
        return {
            "sigma": s,
            "omega": w,
            "gamma": g,
            "gamma_dot": cmd.gamma_dot,
            "Omega": Om,
            "L_r": cmd.L_r,
            "L_a": cmd.L_a,
            "u_s": u_s,
            "u_g": u_g,
            "delta": cmd.delta,
            "O": cmd.O,
            "work_rate_abs": laws.absolute_work_rate(Om, cmd.gamma_dot, u_s, u_g),  # (4.96)
            "Omega_dot": cmd.Omega_dot,
            "V": 0.5 * w @ I_tot @ w + 2 * K * math.log1p(s @ s),  # (4.58)
            "Vdot_design": -w @ Pm @ w,
        }  # (4.49)

    y0 = model.state(
        np.asarray(sigma0, float), np.asarray(omega0, float), np.asarray(gamma0, float), np.asarray(Omega0, float)
    )
    traj = simulate(
        model,
        t_final=float(t_final),
        q0=np.zeros(0),
        y0=y0,
        dt=float(dt),
        record_every=int(record_every),
        signals=signals,
        progress=progress,
        label=label,
    )
    return {k: v for k, v in traj.arrays().items() if k not in ("q", "v", "tau", "y")}
