"""Independent reference integrations: the truths the studies cross-check MuJoCo and the loop against.

These integrations are deliberately *not* :func:`eqv.sim.simulate`: they share nothing with MuJoCo
or the loop (no ``System``, no MuJoCo RK4, no switch location), only the dissertation's equations
integrated by ``scipy.integrate.solve_ivp`` at tight tolerances, so an agreement with them tests the
model, the bridge and the loop together.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

from eqv import attitude as att
from eqv.errors import InputError, SimulationError

AttitudeLaw = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two (3,) vectors, written out (np.cross costs more than the product at this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def rigid_body_mrp(
    inertia: np.ndarray,
    law: AttitudeLaw,
    sigma0: np.ndarray,
    omega0: np.ndarray,
    t_eval: np.ndarray,
    *,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    gyroscopic: bool = True,
) -> dict[str, np.ndarray]:
    """The same closed loop by Euler's equations (2.59) + MRP kinematics (2.41) with shadow switching.

    With ``gyroscopic=False`` the rates obey [I] omega-dot = u without the term -[omega~][I] omega: with
    ``law`` = -K sigma - [P] omega this is the tracking error dynamics (2.75) with (2.61) (``omega`` then
    stands for delta omega), which no reference trajectory enters.

    Returns ``sigma``, ``omega`` at ``t_eval`` and the switch times.
    """
    I = np.asarray(inertia, float)
    I_inv = np.linalg.inv(I)

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        s, w = x[:3], x[3:]
        u = law(s, w)
        out = np.empty(6)
        out[:3] = 0.25 * ((1.0 - s @ s) * w + 2.0 * _cross(s, w) + 2.0 * (s @ w) * s)  # (2.41), (2.61)
        out[3:] = I_inv @ ((u - _cross(w, I @ w)) if gyroscopic else u)  # (2.59), (2.75)
        return out

    x0 = np.r_[att.mrp_switch(np.asarray(sigma0, float)), omega0]
    sig, om, switches, _ = _switched_attitude(rhs, x0, t_eval, 1.0, att.mrp_shadow, rtol, atol)  # (2.36)
    return {"sigma": sig, "omega": om, "switch_times": switches}


def _switched_attitude(
    rhs: Callable[[float, np.ndarray], np.ndarray],
    x0: np.ndarray,
    t_eval: np.ndarray,
    switch_norm: float,
    shadow: Callable[[np.ndarray], np.ndarray],
    rtol: float,
    atol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Integrate ``x = (attitude coordinates, omega)`` by DOP853, replacing the coordinates by their shadow
    set whenever their norm reaches ``switch_norm`` (a terminal event): the coordinates and omega at
    ``t_eval``, the switch times, and per sample the number of switches made so far."""

    def outside(t: float, x: np.ndarray) -> float:
        return float(x[:3] @ x[:3]) - switch_norm**2

    setattr(outside, "terminal", True)  # solve_ivp reads event attributes
    setattr(outside, "direction", 1.0)
    x = np.array(x0, float)
    t0, t_end = float(t_eval[0]), float(t_eval[-1])
    att_, om = np.zeros((len(t_eval), 3)), np.zeros((len(t_eval), 3))
    count = np.zeros(len(t_eval), dtype=int)
    switches: list[float] = []
    while True:
        sol = solve_ivp(rhs, (t0, t_end), x, method="DOP853", rtol=rtol, atol=atol, events=outside, dense_output=True)
        if not sol.success:
            raise SimulationError(f"independent integration failed at t = {sol.t[-1]:.6g}: {sol.message}")
        t1 = float(sol.t[-1])
        mask = (t_eval >= t0) & (t_eval <= t1)
        xs = sol.sol(t_eval[mask])
        att_[mask], om[mask] = xs[:3].T, xs[3:].T
        count[mask] = len(switches)
        if sol.status != 1:
            break
        x = sol.y[:, -1].copy()
        x[:3] = shadow(x[:3])  # same attitude
        switches.append(t1)
        t0 = t1
    return att_, om, np.asarray(switches), count


def rigid_body_eta(
    inertia: np.ndarray,
    eta0: np.ndarray,
    omega0: np.ndarray,
    t_eval: np.ndarray,
    *,
    switch_norm: float = 2.0,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> dict[str, np.ndarray]:
    """The torque-free rigid body by Euler's equations (2.59) and the asymmetric-set kinematics (2.140).

    ``eta`` is replaced by its shadow set (2.139) whenever ``|eta|`` reaches ``switch_norm`` (> 1, so that
    a body whose ``|eta|`` stays near 1 never chatters between the sets).

    Returns ``eta``, ``omega`` at ``t_eval``, the switch times and ``sign``: per sample +1 where ``eta`` is
    the projection of the initial quaternion's continuation, -1 where it is that of its negative.
    """
    if not switch_norm > 1.0:
        raise InputError(f"switch_norm must exceed 1 (|eta^S| = 1 / |eta|), got {switch_norm!r}")
    I = np.asarray(inertia, float)
    I_inv = np.linalg.inv(I)

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        e, w = x[:3], x[3:]
        out = np.empty(6)
        # (2.140) by the chain rule through the quaternion: beta from (2.137) inverted, beta-dot (2.11),
        # eta-dot = (beta_r-dot - eta beta_1-dot) / (1 + beta_1), r = 0, 2, 3 (not eqv.attitude.eta_B)
        d = 1.0 + e @ e
        b0, b1, b2, b3 = 2.0 * e[0] / d, (2.0 - d) / d, 2.0 * e[1] / d, 2.0 * e[2] / d
        bd0 = -0.5 * (b1 * w[0] + b2 * w[1] + b3 * w[2])
        bd1 = 0.5 * (b0 * w[0] - b3 * w[1] + b2 * w[2])
        bd2 = 0.5 * (b3 * w[0] + b0 * w[1] - b1 * w[2])
        bd3 = 0.5 * (-b2 * w[0] + b1 * w[1] + b0 * w[2])
        out[:3] = (np.array([bd0, bd2, bd3]) - e * bd1) * (0.5 * d)
        out[3:] = I_inv @ -_cross(w, I @ w)  # (2.59), u = 0
        return out

    x0 = np.r_[np.asarray(eta0, float), omega0]
    eta, om, switches, count = _switched_attitude(rhs, x0, t_eval, switch_norm, _eta_shadow, rtol, atol)
    return {"eta": eta, "omega": om, "switch_times": switches, "sign": np.where(count % 2, -1.0, 1.0)}


def _eta_shadow(eta: np.ndarray) -> np.ndarray:
    return -eta / float(eta @ eta)  # (2.139)


def euler_rate_feedback(I: np.ndarray, omega0: np.ndarray, gain: float, t_eval: np.ndarray) -> np.ndarray:
    """Independent truth: Euler's equation (3.73) with u = -P omega, scipy solve_ivp (rtol 1e-11)."""
    from scipy.integrate import solve_ivp

    Iinv = np.linalg.inv(I)
    sol = solve_ivp(
        lambda t, w: Iinv @ (-np.cross(w, I @ w) - gain * w),
        (t_eval[0], t_eval[-1]),
        omega0,
        t_eval=t_eval,
        rtol=1e-11,
        atol=1e-13,
        method="DOP853",
    )
    return sol.y.T


def tracking_error_dynamics(
    inertia: Callable[[float], np.ndarray],
    inertia_rate: Callable[[float], np.ndarray],
    K: float,
    P: np.ndarray,
    sigma0: np.ndarray,
    delta_omega0: np.ndarray,
    t_eval: np.ndarray,
    *,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> dict[str, np.ndarray]:
    """The closed-loop tracking errors of a body with a time-varying inertia, by the designed error dynamics.

    [I(t)] delta omega-dot = -K sigma - [P] delta omega - 1/2 [I-dot(t)] delta omega (4.50), with the MRP
    kinematics of sigma = sigma_B/R (2.61) and the shadow switch (2.36) at |sigma| = 1. ``inertia(t)`` and
    ``inertia_rate(t)`` give [I] and its body-frame derivative (e.g. from a recorded gimbal motion, (4.36) and
    (4.48)); no reference trajectory and no VSCMG command enters.

    Returns ``sigma``, ``delta_omega`` at ``t_eval`` and the switch times.
    """
    Pm = np.asarray(P, float)

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        s, w = x[:3], x[3:]
        out = np.empty(6)
        out[:3] = 0.25 * ((1.0 - s @ s) * w + 2.0 * _cross(s, w) + 2.0 * (s @ w) * s)  # (2.61)
        out[3:] = np.linalg.solve(inertia(t), -K * s - Pm @ w - 0.5 * inertia_rate(t) @ w)  # (4.50)
        return out

    x0 = np.r_[att.mrp_switch(np.asarray(sigma0, float)), delta_omega0]
    sig, dw, switches, _ = _switched_attitude(rhs, x0, t_eval, 1.0, att.mrp_shadow, rtol, atol)  # (2.36)
    return {"sigma": sig, "delta_omega": dw, "switch_times": switches}
