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
from eqv.errors import SimulationError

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

    def outside(t: float, x: np.ndarray) -> float:
        return float(x[:3] @ x[:3]) - 1.0

    setattr(outside, "terminal", True)  # solve_ivp reads event attributes
    setattr(outside, "direction", 1.0)
    x = np.r_[att.mrp_switch(np.asarray(sigma0, float)), omega0]
    t0, t_end = float(t_eval[0]), float(t_eval[-1])
    sig, om = np.zeros((len(t_eval), 3)), np.zeros((len(t_eval), 3))
    switches: list[float] = []
    while True:
        sol = solve_ivp(rhs, (t0, t_end), x, method="DOP853", rtol=rtol, atol=atol, events=outside, dense_output=True)
        if not sol.success:
            raise SimulationError(f"independent integration failed at t = {sol.t[-1]:.6g}: {sol.message}")
        t1 = float(sol.t[-1])
        mask = (t_eval >= t0) & (t_eval <= t1)
        xs = sol.sol(t_eval[mask])
        sig[mask], om[mask] = xs[:3].T, xs[3:].T
        if sol.status != 1:
            break
        x = sol.y[:, -1].copy()
        x[:3] = att.mrp_shadow(x[:3])  # (2.36): same attitude, |sigma^S| = 1 / |sigma|
        switches.append(t1)
        t0 = t1
    return {"sigma": sig, "omega": om, "switch_times": np.asarray(switches)}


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
