"""The closed loop the MRP feedback studies of Chapter II share (2.3.4): a tumbling rigid body on MuJoCo under
an MRP law, each run with its independent integration, and Table 2.1's body, state and gains.

The free-floating ``rigid_body`` model in MuJoCo (RK4), the MRP attitude sigma taken from MuJoCo's quaternion
as the short set (|sigma| <= 1, so the shadow switch happens at |sigma| = 1), and the law evaluated at every
Runge-Kutta stage. The same closed loop is integrated independently (Euler's equations (2.59) with the MRP
kinematics (2.41), switching to the shadow set (2.36) at |sigma| = 1 by a terminal event, scipy ``solve_ivp``
with rtol 1e-10: :func:`eqv.reference.rigid_body_mrp`) and compared with MuJoCo's trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from controllers.mrp import MRPRegulator, SaturatedMRP, mrp_lyapunov, mrp_lyapunov_rate, mrp_regulator, mrp_saturated
from eqv import attitude as att
from eqv.lab.studies.registry import Context, StudyResult, param, results_per_run, simulate_runs
from eqv.laws import RigidBodyLoop
from eqv.reference import rigid_body_mrp
from eqv.system import System

Law = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Table21Body:
    """Table 2.1 (2.3.4.1) but its attitude gain K: the body's principal inertias, its initial attitude and rates,
    and the rate gains of (2.71) (for a study that sets K itself, as ``mrp-saturated-stability``)."""

    inertia: list = param(
        [140.0, 100.0, 80.0],
        "kg m^2: body inertia [I] (principal moments, or the full 3x3 matrix)",
        dissertation=[140.0, 100.0, 80.0],
    )
    sigma0: list = param([0.6, -0.4, 0.2], "initial MRP attitude sigma(0) (2.31)", dissertation=[0.6, -0.4, 0.2])
    omega0: list = param(
        [0.7, 0.2, -0.15], "rad/s: initial body angular velocity omega(0)", dissertation=[0.7, 0.2, -0.15]
    )
    P: list = param(
        [18.67, 2.67, 10.67], "N m s: rate gains [P] (diagonal) of (2.71)", dissertation=[18.67, 2.67, 10.67]
    )


@dataclass(frozen=True)
class Table21Params(Table21Body):
    """Table 2.1 (2.3.4.1): the body's principal inertias, its initial attitude and rates, and the gains of (2.71)."""

    K: float = param(7.11, "N m: MRP attitude gain K of (2.71)", dissertation=7.11)


#: A run's recorded arrays (with ``t``) and its independent integration.
Loop = tuple[dict[str, np.ndarray], dict[str, np.ndarray]]


def mrp_laws(params: dict[str, Any]) -> tuple[Any, Law]:
    """The study's law for the MuJoCo loop (with located kinks if it has any) and as a plain function:
    the saturated law (2.88) where ``params`` has ``u_max``, the regulator (2.71) otherwise."""
    K, P = float(params["K"]), np.asarray(params["P"], float)
    if "u_max" in params:
        u_max = float(params["u_max"])
        return SaturatedMRP(K=K, P=P, u_max=u_max), lambda s, w: mrp_saturated(s, w, K=K, P=P, u_max=u_max)
    return MRPRegulator(K=K, P=P), lambda s, w: mrp_regulator(s, w, K=K, P=P)


def inertia_matrix(params: dict[str, Any]) -> np.ndarray:
    """``params["inertia"]`` as a 3x3 matrix (principal moments on the diagonal, or the matrix itself)."""
    I = params["inertia"]
    return np.diag(np.asarray(I, float)) if np.ndim(I) == 1 else np.asarray(I, float)


def run_loops(runs: list[dict[str, Any]], ctx: Context) -> list[Loop | Exception]:
    """The MuJoCo closed loops of runs that differ only in their initial state (``sigma0``, ``omega0``),
    in one batch, each with its independent integration: (recorded arrays, independent solution) per
    run, or the exception that ended that run."""
    p0 = runs[0]
    I = inertia_matrix(p0)
    systems = [
        System("rigid_body", inertia=p["inertia"], sigma0=p["sigma0"], omega0=p["omega0"], timestep=p["dt"])
        for p in runs
    ]
    states = [s.initial_state() for s in systems]
    law, plain = mrp_laws(p0)
    K = float(p0["K"])

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, data: Any) -> dict[str, Any]:
        s, w, u = att.mrp_from_quat(q[:, 3:7]), v[:, 3:6], tau[:, 3:6]
        return {
            "sigma": s,
            "omega": w,
            "u": u,
            "quat": q[:, 3:7],
            "V": mrp_lyapunov(s, w, K=K, inertia=I),  # (2.62)
            "Vdot": mrp_lyapunov_rate(s, w, u, K=K),  # (2.86)
            "Phi": att.principal_angle(q[:, 3:7]),
        }

    runs_out = simulate_runs(
        systems[0],
        RigidBodyLoop(systems[0], law),
        np.array([q for q, _ in states]),
        np.array([v for _, v in states]),
        p0,
        ctx,
        signals=signals,
        keys=("sigma", "omega", "u", "V", "Vdot", "Phi", "quat"),
    )
    return with_independent(
        runs,
        runs_out,
        lambda p, t: rigid_body_mrp(I, plain, np.asarray(p["sigma0"], float), np.asarray(p["omega0"], float), t),
    )


def with_independent(
    runs: list[dict[str, Any]],
    outcomes: list[Any],
    independent: Callable[[dict[str, Any], np.ndarray], dict[str, np.ndarray]],
) -> list[Loop | Exception]:
    """Each run's recorded arrays (from :func:`eqv.lab.studies.registry.simulate_runs`) with its independent
    integration ``independent(params, t)`` on the recorded times, or the exception that ended that run."""
    out: list[Loop | Exception] = []
    for p, res in zip(runs, outcomes):
        if isinstance(res, Exception):
            out.append(res)
            continue
        arrays, traj = res
        out.append((arrays, independent(p, traj.t)))
    return out


def batched(result: Callable[[dict[str, Any], Loop], StudyResult]) -> Callable[..., list[StudyResult | Exception]]:
    """A study's batched run from its result function: the loops of the runs together, then each run's result."""

    def run_batch(runs: list[dict[str, Any]], ctx: Context) -> list[StudyResult | Exception]:
        return results_per_run(runs, run_loops(runs, ctx), result)

    return run_batch


def compare_independent(arrays: dict[str, np.ndarray], ind: dict[str, np.ndarray]) -> dict[str, float]:
    """Largest attitude angle (rad) and rate (rad/s) between MuJoCo's run and the independent integration."""
    q_ind = att.quat_from_mrp(ind["sigma"])
    ang = att.attitude_error_angle(arrays["quat"], q_ind)
    return {
        "max_attitude_difference_rad": float(np.max(ang)),
        "max_omega_difference": float(np.max(np.linalg.norm(arrays["omega"] - ind["omega"], axis=1))),
    }


def unmeasured(values: Any) -> str:
    """'' if every value was measured, else why not (the decay fit's extrema are missing)."""
    if np.all(np.isfinite(values)):
        return ""
    return " (not evaluable: the run ends before the near-linear regime has two extrema on every axis; raise t_final)"


def pct(a: float, b: float) -> float:
    """The percent difference of ``a`` from ``b``."""
    return 100.0 * (a - b) / b
