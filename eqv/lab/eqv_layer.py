"""What the studies of Chapter III's EQV layer share (3.3, 3.5): the signals recomputed at the recorded states of
an EQV solution (:func:`eqv_signals`), the planar snapshots of a chain (Figs 3.3, 3.6) and degrees to radians.

The studies integrate the EQV state (q, eta, C, S) of :mod:`eqv.dynamics` (constrained by :mod:`eqv.constraints`
for the forked chain) in the dissertation's absolute link angles theta = T q, on MuJoCo's M, Mdot and forces.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from eqv import constraints as cs
from eqv import dynamics as dy
from eqv import eigenfactors as ef
from eqv.sim import Trajectory
from eqv.system import System


def chain_xy(system: System, q_hist: np.ndarray, path: tuple[str, ...] | None = None) -> np.ndarray:
    """Planar (x, y) points of a chain at each recorded q, shape (N, points, 2), for Figs 3.3/3.6."""
    model = system.model
    names = path or ("",) + tuple(model.body(i).name for i in range(1, model.nbody))
    ids = [None if name == "" else model.body(name).id for name in names]
    out = np.zeros((len(q_hist), len(names), 2))
    for k, q in enumerate(q_hist):
        com = system.body_com_positions(q)
        for j, b in enumerate(ids):
            out[k, j] = 0.0 if b is None else com[b, :2]
    return out


def eqv_signals(model: dy.EQVModel, sol: Trajectory) -> dict[str, np.ndarray]:
    """Signals at the recorded states of an EQV solution.

    Keys: t, q, theta, thetadot, eta, eta_dot, theta_ddot, lam (tracked order), lam_sorted (fresh eigh),
    omega (n, n), T (1/2 eta^T eta), V, E, factor_error (max |S_int - S_eigh| and |C_int - C_eigh|
    after matching order and sign).
    """
    mech = model.system
    out: dict[str, list[Any]] = {
        k: []
        for k in (
            "q",
            "theta",
            "thetadot",
            "eta",
            "eta_dot",
            "theta_ddot",
            "lam",
            "lam_sorted",
            "omega",
            "T",
            "V",
            "factor_error",
            "lam_multiplier",
        )
    }
    for t, q, y in zip(sol.t, sol["q"], sol["y"]):
        base = y[: mech.nv * (mech.nv + 2)]
        eta, F = model.layout.unpack(base)
        if isinstance(model, cs.ConstrainedEQVModel):
            cr, yd = model.crates(float(t), q, y)
            eta_dot, lam_c = cr.eta_dot, cr.lam
            n = mech.nv
            acc = yd[:n]
            wdot = cr.C_dot.T @ (eta / F.S) + F.C.T @ ((acc - cr.S_dot * eta / F.S) / F.S)
            omega = cr.omega
        else:
            r = model.rates(float(t), q, base)
            eta_dot, lam_c, omega = r.eta_dot, np.zeros(0), r.omega
            wdot = r.acceleration(F, eta)
        fresh = ef.eigenfactors(mech.mass(q))
        al = ef.align(fresh, F)
        out["q"].append(q)
        out["theta"].append(mech.to_x(q) if mech.nq == mech.nv else q)
        out["thetadot"].append(ef.velocity_from_eqv(F, eta))
        out["eta"].append(eta)
        out["eta_dot"].append(eta_dot)
        out["theta_ddot"].append(wdot)
        out["lam"].append(F.lam)
        out["lam_sorted"].append(fresh.lam)
        out["omega"].append(omega)
        out["T"].append(0.5 * float(eta @ eta))
        out["V"].append(mech.potential_energy(q))
        out["factor_error"].append(max(float(np.abs(al.S - F.S).max()), float(np.abs(al.C - F.C).max())))
        out["lam_multiplier"].append(lam_c)
    sig = {k: np.array(v) for k, v in out.items()}
    sig["t"] = sol.t
    sig["E"] = sig["T"] + sig["V"]
    return sig


def deg(x: Any) -> np.ndarray:
    """Degrees to radians, as a float array."""
    return np.radians(np.asarray(x, dtype=float))
