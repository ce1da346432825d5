"""``eqv check MODEL.xml``: prove the EQV layer against MuJoCo on any model.

For N seeded random states (q uniform in joint ranges or +-pi, random unit quaternions for ball/free
joints, v ~ N(0, 1), random applied forces and controls) it reports

* ``acceleration``: max |w-dot(EQV) - qacc(MuJoCo)| / |qacc|, the acceleration implied by the EQV
  right-hand side d/dt (C^T S^-1 eta) against ``mj_forward``;
* ``non_working``: max |eta^T H| / (|eta| sum_k |H_k|) of the generalised Coriolis term (3.71), (3.83), H_k its three terms;
* ``energy``: max |1/2 eta^T eta - T_MuJoCo| / T_MuJoCo;
* ``reconstruction``: max ||C^T S^2 C - M|| / ||M|| (eigh start and warm Jacobi start);
* ``orthogonality``: max ||C C^T - I||;
* ``trajectory``: max |q_EQV - q_MuJoCo| and |v_EQV - v_MuJoCo| (relative to max |v|) over a short
  EQV-integrated RK4 run against MuJoCo's RK4 at the same step.

Contacts, equality constraints and joint limits: at each random state MuJoCo's solver force
``qfrc_constraint`` (from ``mj_forward``) is passed to the EQV right-hand side as a known applied force,
so the acceleration comparison covers them; the EQV layer does not solve them itself. The trajectory
comparison switches the constraint solver off in both integrations (``mjDSBL_CONSTRAINT``), since
contact makes trajectories non-smooth. Activation states (``act``) are held at their random value.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import mujoco
import numpy as np

from eqv import dynamics as dy
from eqv import eigenfactors as ef
from eqv import models as _models
from eqv.errors import InputError
from eqv.sim import simulate
from eqv.system import System

TOLERANCES = {
    "acceleration": 1e-8,
    "non_working": 1e-10,
    "energy": 1e-10,
    "reconstruction": 1e-12,
    "orthogonality": 1e-12,
    "trajectory": 1e-6,
}


def configure_parser(p: argparse.ArgumentParser) -> None:
    """Add ``MODEL`` and the options (tolerance defaults shown in --help)."""
    p.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    p.add_argument("model", metavar="MODEL", help="MJCF file (or a built-in model name)")
    p.add_argument("--states", type=int, default=20, help="number of random states")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--traj-time", type=float, default=1.0, help="length (s) of the trajectory comparison")
    p.add_argument("--traj-dt", type=float, default=1e-3, help="RK4 step (s) of the trajectory comparison")
    for key, tol in TOLERANCES.items():
        p.add_argument(
            f"--tol-{key.replace('_', '-')}", type=float, default=tol, dest=f"tol_{key}", help=f"tolerance on {key}"
        )


def _load(spec: str) -> mujoco.MjModel:
    if os.path.exists(spec) or spec.endswith(".xml"):
        if not os.path.exists(spec):
            raise InputError(f"model file {spec!r} does not exist")
        try:
            return mujoco.MjModel.from_xml_path(spec)
        except Exception as exc:
            raise InputError(
                f"cannot load {spec!r}: {' '.join(str(exc).split())}"
            ) from None  # keeps MuJoCo's line number
    return _models.load(spec)


def random_state(model: mujoco.MjModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random (qpos, qvel): hinge/slide in their range (or +-pi / +-1 m), random unit quaternions."""
    q = model.qpos0.copy()
    for j in range(model.njnt):
        a, jt = model.jnt_qposadr[j], model.jnt_type[j]
        if jt == mujoco.mjtJoint.mjJNT_FREE:
            q[a : a + 3] += rng.uniform(-1, 1, 3)
            u = rng.normal(size=4)
            q[a + 3 : a + 7] = u / np.linalg.norm(u)
        elif jt == mujoco.mjtJoint.mjJNT_BALL:
            u = rng.normal(size=4)
            q[a : a + 4] = u / np.linalg.norm(u)
        else:
            lo, hi = (
                model.jnt_range[j]
                if model.jnt_limited[j]
                else ((-np.pi, np.pi) if jt == mujoco.mjtJoint.mjJNT_HINGE else (-1.0, 1.0))
            )
            q[a] = rng.uniform(lo, hi) if model.jnt_limited[j] else q[a] + rng.uniform(lo, hi)
    return q, rng.normal(size=model.nv)


def run_checks(
    model: mujoco.MjModel, *, states: int = 20, seed: int = 0, traj_time: float = 1.0, traj_dt: float = 1e-3
) -> dict[str, Any]:
    """Compute the figures of the check (see the module docstring); returns a JSON-able dict."""
    if model.nv == 0:
        raise InputError("the model has no degrees of freedom (nv = 0); nothing to check")
    if states < 1:
        raise InputError(f"--states must be a positive integer, got {states}")
    if not (traj_time > 0 and traj_dt > 0):
        raise InputError("--traj-time and --traj-dt must be positive")
    rng = np.random.default_rng(seed)
    mech = System(model)
    m = mech.model
    dref = mujoco.MjData(m)
    worst = {k: 0.0 for k in TOLERANCES}
    for _ in range(states):
        q, v = random_state(m, rng)
        tau = rng.normal(size=m.nv)
        ctrl = rng.uniform(-1, 1, m.nu)
        act = rng.uniform(0, 1, m.na)
        for d in (dref, mech.data):
            d.ctrl[:] = ctrl
            d.act[:] = act
        dref.qpos[:], dref.qvel[:], dref.qfrc_applied[:] = q, v, tau
        mujoco.mj_forward(m, dref)
        mujoco.mj_energyVel(m, dref)
        qacc, T_mj = dref.qacc.copy(), float(dref.energy[1])
        M = np.empty((m.nv, m.nv))
        mujoco.mj_fullM(m, dref, M)
        F = ef.eigenfactors(M)
        eta = ef.eqv_velocity(F, v)
        r = dy.eqv_rates(mech, q, eta, F, tau + dref.qfrc_constraint)
        wdot = r.acceleration(F, eta)
        worst["acceleration"] = max(
            worst["acceleration"], float(np.abs(wdot - qacc).max() / max(np.abs(qacc).max(), 1e-300))
        )
        # |eta^T H| relative to |eta| times the size of the terms that make H: H itself can be a small
        # difference of large terms (the two-link's Omega_12 = 0), and their finite-difference error
        # (~1e-12 of Mdot) is what eta^T H then measures
        H, parts = dy.coriolis_H(mech, q, eta, F, terms=True)
        nH = float(np.linalg.norm(eta)) * max(float(np.linalg.norm(H)), float(parts.sum()))
        if nH > 0:
            worst["non_working"] = max(worst["non_working"], float(abs(eta @ H) / nH))
        worst["energy"] = max(worst["energy"], abs(0.5 * float(eta @ eta) - T_mj) / max(T_mj, 1e-300))
        # warm start from the factors of a nearby configuration
        q2 = q.copy()
        mujoco.mj_integratePos(m, q2, rng.normal(size=m.nv), 1e-3)
        G = ef.eigenfactors(mech.mass(q2), F, max_rotation=None)
        M2 = mech.mass(q2)
        for X, MM in ((F, M), (G, M2)):
            worst["reconstruction"] = max(
                worst["reconstruction"], float(np.linalg.norm(X.matrix() - MM) / np.linalg.norm(MM))
            )
            worst["orthogonality"] = max(worst["orthogonality"], float(np.linalg.norm(X.C @ X.C.T - np.eye(m.nv))))
    worst["trajectory"] = _trajectory_difference(model, rng, traj_time, traj_dt)
    return worst


def _trajectory_difference(model: mujoco.MjModel, rng: np.random.Generator, t_final: float, dt: float) -> float:
    system = System(model, constraints=False)  # a copy: the caller's model keeps its options
    mc = system.model
    q0, v0 = random_state(mc, rng)
    v0 *= 0.5
    eq = dy.EQVModel(system)
    sol = simulate(eq, q0=q0, v0=v0, dt=dt, t_final=t_final, record_every=10, label="eqv")
    ref = simulate(system, None, q0=q0, v0=v0, dt=dt, t_final=t_final, record_every=10)
    dq = np.zeros(mc.nv)
    worst = 0.0
    vscale = max(1.0, float(np.abs(ref["v"]).max()))
    for qa, qb, ya, vb in zip(sol["q"], ref["q"], sol["y"], ref["v"]):
        mujoco.mj_differentiatePos(mc, dq, 1.0, qb, qa)
        worst = max(worst, float(np.abs(dq).max()), float(np.abs(eq.velocity(ya) - vb).max() / vscale))
    return worst


def format_table(name: str, worst: dict[str, float], tol: dict[str, float]) -> str:
    lines = [f"eqv check {name}", f"{'figure':<16} {'max':>11} {'tolerance':>11}  result", "-" * 48]
    for k, val in worst.items():
        lines.append(f"{k:<16} {val:11.3e} {tol[k]:11.1e}  {'ok' if val <= tol[k] else 'FAIL'}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the check; print the table or JSON; exit code 0 if every figure is within tolerance, else 1."""
    if args.states < 1:
        raise InputError(f"--states must be a positive integer, got {args.states}")
    if args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {args.seed}")
    for opt in ("traj_time", "traj_dt"):
        v = getattr(args, opt)
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"--{opt.replace('_', '-')} must be a positive number of seconds, got {v}")
    model = _load(args.model)
    worst = run_checks(model, states=args.states, seed=args.seed, traj_time=args.traj_time, traj_dt=args.traj_dt)
    tol = {k: float(getattr(args, f"tol_{k}")) for k in TOLERANCES}
    passed = {k: bool(worst[k] <= tol[k]) for k in worst}
    if args.json:
        print(
            json.dumps(
                {
                    "model": str(args.model),
                    "nq": model.nq,
                    "nv": model.nv,
                    "states": args.states,
                    "seed": args.seed,
                    "figures": worst,
                    "tolerances": tol,
                    "passed": passed,
                    "ok": all(passed.values()),
                },
                indent=2,
            )
        )
    else:
        print(format_table(str(args.model), worst, tol))
    return 0 if all(passed.values()) else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="eqv check", description=__doc__.splitlines()[0])
    configure_parser(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except ValueError as exc:
        print(f"eqv check: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
