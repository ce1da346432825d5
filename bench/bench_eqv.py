"""Per-step cost of the EQV layer relative to one RK4 ``mj_step`` on the same model.

For planar n-link chains (n = 2 ... 64) and the spacecraft model (if registered) it prints, as ratios
to RK4 ``mj_step`` measured in the same run (min of repeats, microseconds in brackets):
the EQV right-hand side; ``eigh`` and one warm-started Jacobi sweep; one EQV feedback control update
(M from MuJoCo, warm Jacobi factors, eta = S C v, Q = -C^T S P eta, i.e. (3.87) with scalar P).

Run: ``PYTHONPATH=. python bench/bench_eqv.py [--repeats R] [--json]``. Not a test. ``--json`` prints
``{"rows": [{"model", "nv", "update_ratio", "rhs_ratio"}, ...]}`` (and the other ratios).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread (as the eqv package sets)

import argparse  # noqa: E402
import json  # noqa: E402
import timeit  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from eqv import dynamics as dy  # noqa: E402
from eqv import eigenfactors as ef  # noqa: E402
from eqv import models  # noqa: E402
from eqv.system import System  # noqa: E402


def _time(fn, number: int, repeats: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6


def bench_model(m: mujoco.MjModel, label: str, repeats: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    d = mujoco.MjData(m)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    from eqv.lab.check import random_state

    q, v = random_state(m, rng)
    v *= 0.1
    d.qpos[:], d.qvel[:] = q, v
    n_step = 200
    t_step = _time(lambda: mujoco.mj_step(m, d), n_step, repeats)
    mech = System(m)
    F = ef.eigenfactors(mech.mass(q))
    eta = ef.eqv_velocity(F, v)
    t_rhs = _time(lambda: dy.eqv_rates(mech, q, eta, F), 50, repeats)
    q2 = q.copy()
    mujoco.mj_integratePos(m, q2, v, m.opt.timestep)
    M2 = mech.mass(q2)
    t_eigh = _time(lambda: np.linalg.eigh(M2), 200, repeats)
    t_sweep = _time(lambda: ef._warm_kernel(M2, F.C, 0.0, 1), 200, repeats)  # one sweep, (A.5)-(A.7)
    P = 0.7
    dd = mujoco.MjData(m)
    Mbuf = np.zeros((m.nv, m.nv))
    state = {"C": F.C}

    def control() -> np.ndarray:
        dd.qpos[:] = q2
        mujoco.mj_kinematics(m, dd)
        mujoco.mj_comPos(m, dd)
        mujoco.mj_makeM(m, dd)
        mujoco.mj_fullM(m, dd, Mbuf)
        if m.nv <= ef.EIGH_ABOVE_N:
            C, lam, _ = ef._warm_kernel(Mbuf, state["C"], 0.0, 1)  # one warm-started sweep (Appendix A)
        else:  # one iteration of simultaneous rotations (the matrix form of one sweep)
            C, lam, _ = ef.rotation_sweeps(Mbuf, state["C"], iterations=1)
        S = np.sqrt(lam)
        e = S * (C @ v)  # (3.20)
        return -C.T @ (S * (P * e))  # (3.87) Q = -C^T S P eta

    t_ctrl = _time(control, 200, repeats)
    return {
        "model": label,
        "nv": m.nv,
        "mj_step_us": t_step,
        "rhs": t_rhs / t_step,
        "eigh": t_eigh / t_step,
        "sweep": t_sweep / t_step,
        "control": t_ctrl / t_step,
        "control_us": t_ctrl,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--sizes", type=int, nargs="*", default=[2, 4, 8, 16, 32, 64])
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args()
    rows = []
    for n in args.sizes:
        m = models.planar_chain([1.0] * n, K=0.2).compile()
        rows.append(bench_model(m, f"chain-{n}", args.repeats))
    try:
        rows.append(bench_model(models.load("spacecraft_vscmg"), "spacecraft_vscmg", args.repeats))
    except (ValueError, KeyError, FileNotFoundError) as exc:
        print(f"note: spacecraft_vscmg not available ({str(exc).splitlines()[0][:80]}); skipped")
    if args.json:
        out = [
            {"model": r["model"], "nv": r["nv"], "update_ratio": r["control"], "rhs_ratio": r["rhs"], **r} for r in rows
        ]
        print(json.dumps({"rows": out}, indent=2))
        return
    print("| model | nv | RK4 mj_step (us) | EQV rhs | eigh | 1 Jacobi sweep | EQV control update (us) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['nv']} | {r['mj_step_us']:.2f} | {r['rhs']:.2f}x | {r['eigh']:.2f}x | "
            f"{r['sweep']:.2f}x | {r['control']:.2f}x ({r['control_us']:.2f}) |"
        )


if __name__ == "__main__":
    main()
