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
from eqv.errors import InputError, SimulationError
from eqv.sim import simulate
from eqv.system import MDOT_STEP, System

TOLERANCES = {
    "acceleration": 1e-8,
    "non_working": 1e-10,
    "energy": 1e-10,
    "reconstruction": 1e-12,
    "orthogonality": 1e-12,
    "trajectory": 1e-6,
}


#: Most random states a check may take (each costs a few milliseconds to tens of milliseconds, growing
#: with nv^3: up to about an hour at the cap); a larger check is several with other --seed values.
MAX_STATES = 100_000
#: Checks of at least this many states show a progress bar (on a terminal).
PROGRESS_FROM = 200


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


#: Scale of the non-working floor: the round-off bound of the five-point Mdot (System.MDOT_STEP),
#: 1.5 eps |M| |v| / h, over the non-working tolerance, with a margin of 10 (see :func:`non_working_floor`).
NON_WORKING_FLOOR = 10 * 1.5 * np.finfo(float).eps / MDOT_STEP / TOLERANCES["non_working"]
#: RK4 step of the trajectory comparison times the model's fastest rate (:func:`stiffness_rate`): at
#: 0.2 RK4 resolves the stiffest mode (fish.xml, rate 1.8e3/s: 2.6e-3 at dt = 1e-3, 1e-7 here).
STIFF_STEP = 0.2
#: Most RK4 steps of the trajectory comparison (at the finer step of the order measurement: twice this).
MAX_TRAJ_STEPS = 1000
#: Growth of a perturbation of v0 (MuJoCo's own RK4, twice) at which the comparison stops: beyond it two
#: correct integrations that differ by round-off (1e-13 per step: LU vs MuJoCo's LDL) part by > 1e-7.
SENSITIVITY_LIMIT = 1e5


def non_working_floor(M: np.ndarray, v: np.ndarray, eta: np.ndarray, F: ef.Eigenfactors) -> float:
    """Absolute floor of the size of H's terms in the non-working figure: what round-off alone makes of them.

    The five-point Mdot carries round-off up to ~1.5 eps |M| |v| / h (h = ``MDOT_STEP``), and H's terms
    are Mdot-sized times |eta| / min(lam), while eta^T H carries at most |w|^2 |dMdot| <= |eta|^2 |dMdot| /
    min(lam) of it. Where M is constant all three terms of H (3.71) vanish and eta^T H / (|eta| sum |H_k|)
    is a ratio of round-off terms (1/3 on pendulum.xml); against this floor (the bound over the tolerance,
    times 10: a single-dof pendulum reaches the bound) such round-off stays below a tenth of the tolerance,
    while models whose terms exceed 3e-2 |M| |v| |eta| / min(lam) are judged by the terms as before.
    """
    return float(NON_WORKING_FLOOR * np.linalg.norm(M) * np.linalg.norm(v) * np.linalg.norm(eta) / F.lam.min())


def stiffness_rate(system: System, q: np.ndarray, v: np.ndarray) -> float:
    """Largest |eigenvalue| of MuJoCo's linearised dynamics d(q, v)/dt at (q, v) (central differences of
    ``qacc``, ``mj_forward``), 1/s: the rate an explicit RK4 step must resolve."""
    nv = system.nv

    def acc(qq: np.ndarray, vv: np.ndarray) -> np.ndarray:
        return system.dynamics(qq, vv)["qacc"]

    A = np.zeros((2 * nv, 2 * nv))
    A[:nv, nv:] = np.eye(nv)
    step = 1e-6
    for k in range(nv):
        e = np.zeros(nv)
        e[k] = step
        qp, qm = system.integrate(q, e), system.integrate(q, -e)
        A[nv:, k] = (acc(qp, v) - acc(qm, v)) / (2 * step)
        A[nv:, nv + k] = (acc(q, v + e) - acc(q, v - e)) / (2 * step)
    ev = np.linalg.eigvals(A)
    return float(np.abs(ev).max()) if np.all(np.isfinite(ev)) else float("inf")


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
) -> dict[str, float]:
    """The figures of the check (see the module docstring): {figure: worst value}."""
    return check_model(model, states=states, seed=seed, traj_time=traj_time, traj_dt=traj_dt)["figures"]


def _check_states(states: Any) -> None:
    if isinstance(states, bool) or not isinstance(states, (int, np.integer)) or not 1 <= states <= MAX_STATES:
        raise InputError(
            f"--states must be an integer from 1 to {MAX_STATES:,} (a larger check is several runs with other "
            f"--seed values), got {states}"
        )


def check_model(
    model: mujoco.MjModel,
    *,
    states: int = 20,
    seed: int = 0,
    traj_time: float = 1.0,
    traj_dt: float = 1e-3,
    progress: bool = False,
) -> dict[str, Any]:
    """The figures and the trajectory details (:func:`trajectory_comparison`); a JSON-able dict.

    ``states`` is at most :data:`MAX_STATES`; ``progress`` shows a bar over the states (from
    :data:`PROGRESS_FROM` of them).
    """
    if model.nv == 0:
        raise InputError("the model has no degrees of freedom (nv = 0); nothing to check")
    _check_states(states)
    if not (traj_time > 0 and traj_dt > 0):
        raise InputError("--traj-time and --traj-dt must be positive")
    rng = np.random.default_rng(seed)
    mech = System(model)
    m = mech.model
    worst = {k: 0.0 for k in TOLERANCES}
    from tqdm import tqdm

    for _ in tqdm(range(states), desc="states", unit="state", disable=not progress or states < PROGRESS_FROM):
        q, v = random_state(m, rng)
        tau = rng.normal(size=m.nv)
        ctrl = rng.uniform(-1, 1, m.nu)
        act = rng.uniform(0, 1, m.na)
        ref = mech.dynamics(q, v, tau, ctrl=ctrl, act=act)  # MuJoCo's mj_forward: the reference
        qacc, M, T_mj = ref["qacc"], ref["M"], mech.kinetic_energy(q, v)
        F = ef.eigenfactors(M)
        eta = ef.eqv_velocity(F, v)
        r = dy.eqv_rates(mech, q, eta, F, tau + ref["constraint"])
        wdot = r.acceleration(F, eta)
        worst["acceleration"] = max(
            worst["acceleration"], float(np.abs(wdot - qacc).max() / max(np.abs(qacc).max(), 1e-300))
        )
        # |eta^T H| relative to |eta| times the size of the terms that make H: H itself can be a small
        # difference of large terms (the two-link's Omega_12 = 0), and their finite-difference error
        # (~1e-12 of Mdot) is what eta^T H then measures
        H, parts = dy.coriolis_H(mech, q, eta, F, terms=True)
        ne = float(np.linalg.norm(eta))
        nH = ne * max(float(np.linalg.norm(H)), float(parts.sum()), non_working_floor(M, v, eta, F))
        if nH > 0:
            worst["non_working"] = max(worst["non_working"], float(abs(eta @ H) / nH))
        worst["energy"] = max(worst["energy"], abs(0.5 * float(eta @ eta) - T_mj) / max(T_mj, 1e-300))
        # warm start from the factors of a nearby configuration
        q2 = mech.integrate(q, rng.normal(size=m.nv), 1e-3)
        G = ef.eigenfactors(mech.mass(q2), F, max_rotation=None)
        M2 = mech.mass(q2)
        for X, MM in ((F, M), (G, M2)):
            worst["reconstruction"] = max(
                worst["reconstruction"], float(np.linalg.norm(X.matrix() - MM) / np.linalg.norm(MM))
            )
            worst["orthogonality"] = max(worst["orthogonality"], float(np.linalg.norm(X.C @ X.C.T - np.eye(m.nv))))
    traj = trajectory_comparison(model, rng, traj_time, traj_dt)
    worst["trajectory"] = traj.pop("difference")
    return {"figures": worst, "trajectory": traj}


def _records(sol: Any, eq: dy.EQVModel | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = np.array([eq.velocity(y) for y in sol["y"]]) if eq is not None else sol["v"]
    return sol["t"], sol["q"], v


def trajectory_comparison(model: mujoco.MjModel, rng: np.random.Generator, t_final: float, dt: float) -> dict[str, Any]:
    """EQV-integrated RK4 against MuJoCo's RK4 from one random state, at a step and at half of it.

    The step is ``dt`` or ``STIFF_STEP / rate`` for the model's fastest rate (:func:`stiffness_rate`), if
    smaller; the length ``t_final`` or ``MAX_TRAJ_STEPS`` steps, if shorter, or up to the time at which
    MuJoCo's own trajectory has magnified a 1e-9 change of v0 by ``SENSITIVITY_LIMIT`` (chaotic motion,
    where any two correct integrations part). The difference is max |q_EQV - q_MuJoCo| (manifold
    difference) and |v_EQV - v_MuJoCo| / max(1, max |v|) over the records; ``order`` is log2 of its ratio
    at the step and at half the step (4 for RK4 truncation; None when both are at round-off).
    """
    system = System(model, constraints=False)  # a copy: the caller's model keeps its options
    mc = system.model
    q0, v0 = random_state(mc, rng)
    v0 *= 0.5
    rate = stiffness_rate(system, q0, v0)
    h = min(dt, STIFF_STEP / rate) if rate > 0 else dt
    T = min(t_final, MAX_TRAJ_STEPS * h)
    every = max(1, int(round(T / h)) // 100)
    dv = rng.normal(size=mc.nv)
    dv *= 1e-9 * max(1.0, float(np.abs(v0).max())) / np.linalg.norm(dv)
    try:
        ref = simulate(system, None, q0=q0, v0=v0, dt=h, t_final=T, record_every=every)
        pert = simulate(system, None, q0=q0, v0=v0 + dv, dt=h, t_final=T, record_every=every)
    except SimulationError as exc:  # MuJoCo's own run diverged: nothing to compare against; the rest stands
        return _no_reference(exc, h, T, rate)
    growth = []
    for qa, qb, va, vb in zip(pert["q"], ref["q"], pert["v"], ref["v"]):
        dq = system.difference(qa, qb)
        growth.append(max(float(np.abs(dq).max()), float(np.abs(va - vb).max())) / 1e-9)
    beyond = [i for i, g in enumerate(growth) if g > SENSITIVITY_LIMIT]
    if beyond:
        T = max(float(ref["t"][max(beyond[0] - 1, 1)]), h)
    T = round(T / h) * h
    out: dict[str, Any] = {"dt": h, "time": T, "stiffness_rate": rate, "sensitivity": max(growth[: len(growth)])}
    diffs = []
    for hh in (h, h / 2):
        rec = max(1, int(round(T / hh)) // 100)
        eq = dy.EQVModel(system)
        try:
            sol = simulate(eq, q0=q0, v0=v0, dt=hh, t_final=T, record_every=rec, label="eqv")
        except SimulationError as exc:
            out["error"] = f"the EQV run failed: {' '.join(str(exc).split())}"
            diffs.append(float("inf"))
            break
        try:
            mj = simulate(system, None, q0=q0, v0=v0, dt=hh, t_final=T, record_every=rec)
        except SimulationError as exc:
            out["error"] = f"MuJoCo's reference run failed: {' '.join(str(exc).split())}"
            diffs.append(float("inf"))
            break
        worst = 0.0
        _, qs, vs = _records(sol, eq)
        vscale = max(1.0, float(np.abs(mj["v"]).max()))
        for qa, qb, va, vb in zip(qs, mj["q"], vs, mj["v"]):
            dq = system.difference(qa, qb)
            worst = max(worst, float(np.abs(dq).max()), float(np.abs(va - vb).max()) / vscale)
        diffs.append(worst)
        if hh == h:
            out.update(eq.stats())
    out["difference"] = diffs[0]
    out["difference_half_dt"] = diffs[1] if len(diffs) > 1 else None
    floor = 1e-13 * max(1.0, out["sensitivity"]) * max(1.0, float(np.abs(ref["v"]).max()))  # magnified round-off
    out["order"] = (
        float(np.log2(diffs[0] / diffs[1])) if len(diffs) > 1 and diffs[1] > floor and np.isfinite(diffs[0]) else None
    )
    if out.get("min_gap") == float("inf"):
        out["min_gap"] = None
    return out


def _no_reference(exc: BaseException, h: float, T: float, rate: float) -> dict[str, Any]:
    """The trajectory figure when MuJoCo's own reference run fails: infinite (a FAIL), with the reason."""
    return {
        "dt": h,
        "time": T,
        "stiffness_rate": rate,
        "sensitivity": None,
        "difference": float("inf"),
        "difference_half_dt": None,
        "order": None,
        "error": f"MuJoCo's reference run failed: {' '.join(str(exc).split())}",
    }


def format_table(name: str, worst: dict[str, float], tol: dict[str, float], traj: dict[str, Any] | None = None) -> str:
    lines = [f"eqv check {name}", f"{'figure':<16} {'max':>11} {'tolerance':>11}  result", "-" * 48]
    for k, val in worst.items():
        extra = ""
        if k == "trajectory" and traj is not None:
            order = traj.get("order")
            extra = f"  order {order:.1f}" if order is not None else "  order n/a (round-off)"
        lines.append(f"{k:<16} {val:11.3e} {tol[k]:11.1e}  {'ok' if val <= tol[k] else 'FAIL'}{extra}")
    if traj is not None:
        gap = traj.get("min_gap")
        lines.append(
            f"trajectory: {traj['time']:.4g} s at dt = {traj['dt']:.3g} s (fastest rate {traj['stiffness_rate']:.3g}/s); "
            f"smallest eigenvalue gap {gap if gap is None else f'{gap:.2e}'} max(lam); "
            f"near-equal branch steps {traj.get('branch_steps', 0)}, re-factorisations {traj.get('refactorisations', 0)}, "
            f"velocity-form steps {traj.get('velocity_steps', 0)}"
        )
        if "error" in traj:
            lines.append(traj["error"])
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the check; print the table or JSON; exit code 0 if every figure is within tolerance, else 1."""
    _check_states(args.states)
    if args.seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {args.seed}")
    for opt in ("traj_time", "traj_dt"):
        v = getattr(args, opt)
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"--{opt.replace('_', '-')} must be a positive number of seconds, got {v}")
    tol = {k: float(getattr(args, f"tol_{k}")) for k in TOLERANCES}
    for k, v in tol.items():
        if not (np.isfinite(v) and v >= 0):
            raise InputError(f"--tol-{k.replace('_', '-')} must be a non-negative finite number, got {v}")
    model = _load(args.model)
    if model.nv == 0:
        msg = "the model has no degrees of freedom (nv = 0); nothing to check"
        if args.json:
            print(json.dumps({"model": str(args.model), "nq": model.nq, "nv": 0, "ok": True, "skipped": msg}, indent=2))
        else:
            print(f"eqv check {args.model}: {msg}")
        return 0
    report = check_model(
        model,
        states=args.states,
        seed=args.seed,
        traj_time=args.traj_time,
        traj_dt=args.traj_dt,
        progress=not args.json and sys.stderr.isatty(),
    )
    worst, traj = report["figures"], report["trajectory"]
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
                    "trajectory": traj,
                    "tolerances": tol,
                    "passed": passed,
                    "ok": all(passed.values()),
                },
                indent=2,
            )
        )
    else:
        print(format_table(str(args.model), worst, tol, traj))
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
