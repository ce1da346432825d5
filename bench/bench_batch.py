"""Cost of batched closed-loop runs per environment-step, relative to a bare mj_step on the same model.

Run: ``python bench/bench_batch.py [--json] [--quick]``. For B = 1, 16, 256, 1024 and one thread / all
cores, each case runs ``eqv.sim.simulate_batch`` (and, for B = 1, also ``eqv.sim.simulate``, the
single-run path the studies take: ``path`` says which) and divides the time
per run per step by a bare single-thread RK4 ``mj_step`` of the same model, measured side by side:
three rounds of (bare, the case, bare), the ratio the median over rounds (each bare time the min of
3 x 1000 steps). On a shared machine wall time measures the neighbours too, so one-thread rows
compare CPU times of this process (``time.process_time``) and all-core rows the loop's wall time
with the bare CPU time. Fewer steps for large B keep the whole run to a few minutes.

Cases: the rigid body with the MRP regulator (2.71) and shadow-set switch location, and with the
saturated law (2.88) (kinks located too), from Table 2.1's tumble with dispersed initial states, and
(2.71) written as a user's plain numpy law ``law(t, s)`` (no compiled face: the numpy path); the
spring-free three-link with EQV feedback (3.87), factors warm-started per run; the spacecraft with
VSCMG velocity steering (4.69), acceleration steering (4.83) or the classical CMG SRSL (4.92)-(4.95) and
the gimbal-rate servo (Table 4.1, dispersed rates).

``--json`` prints ``{"cases": [{"case", "B", "path", "threads", "ratio", "us_per_env_step", "bare_us"}, ...]}``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any, Callable

import numpy as np
from common import bare_step

from controllers.mrp import MRPRegulator, SaturatedMRP
from eqv import attitude as att
from eqv.laws import ChainLaw, RigidBodyLoop
from eqv.sim import simulate, simulate_batch
from eqv.system import System
from eqv.vscmg.closed_loop import (
    SteeringLoop,
    VelocitySteeringLoop,
    acceleration_law,
    cmg_law,
    make_plant,
    start_state,
    velocity_law,
)

SIZES = (1, 16, 256, 1024)
ENV_STEPS = 300_000  # runs x steps of one measurement: 2000 steps (20 s of the tumble) up to B = 150
MAX_STEPS = 2000
RECORD_EVERY = 10
ROUNDS = 3  # side-by-side rounds of (bare, case, bare) per row
#: Fewer steps for the costlier spacecraft (dt = 0.05 s: 500 steps are 25 s of the manoeuvre).
STEP_SCALE = {"spacecraft": 0.25}


Case = Callable[[int], tuple[System, Callable[[], Any], np.ndarray, np.ndarray, float]]


def _rigid(saturated: bool) -> Case:
    rb = System("rigid_body")
    K, P = 7.11, [18.67, 2.67, 10.67]

    def law() -> Any:
        inner = SaturatedMRP(K=K, P=P, u_max=1.0) if saturated else MRPRegulator(K=K, P=P)
        return RigidBodyLoop(rb, inner)

    def make(n: int) -> tuple[System, Callable[[], Any], np.ndarray, np.ndarray, float]:
        rng = np.random.default_rng(0)  # Table 2.1's tumble, dispersed
        sig = np.array([0.6, -0.4, 0.2]) + 0.05 * rng.standard_normal((n, 3))
        q = np.zeros((n, 7))
        q[:, 3:7] = [att.quat_from_mrp(s) for s in sig]
        v = np.zeros((n, 6))
        v[:, 3:6] = np.array([0.7, 0.2, -0.15]) + 0.05 * rng.standard_normal((n, 3))
        return rb, law, q, v, 0.01

    return make


class _UserMRP:
    """(2.71) as a user writes it: ``law(t, s)`` in numpy on the runs' states, with the shadow-set switch
    (no compiled face, no adapter)."""

    def __init__(self, K: float, P: Any) -> None:
        self.K, self.P = K, np.asarray(P, dtype=float)

    def start(self, n: int) -> None:
        self.sign = np.ones((n, 1))

    def __call__(self, t: np.ndarray, s: Any) -> np.ndarray:
        sg = self.sign[s.ids]
        tau = np.zeros_like(s.v)
        tau[:, 3:6] = -self.K * (sg * s.q[:, 4:7]) / (1.0 + sg * s.q[:, 3:4]) - self.P * s.v[:, 3:6]  # (2.71)
        return tau

    def switch(self, s: Any) -> np.ndarray:
        return s.q[:, 3]  # |sigma| = 1 where beta_0 = 0

    def select(self, s: Any) -> None:
        self.sign[s.ids, 0] = np.where(s.q[:, 3] < 0, -1.0, 1.0)


def _user_rigid(n: int) -> tuple[System, Callable[[], Any], np.ndarray, np.ndarray, float]:
    rb, _, q, v, dt = _rigid(False)(n)
    return rb, lambda: _UserMRP(7.11, [18.67, 2.67, 10.67]), q, v, dt


def _three_link(n: int) -> tuple[System, Callable[[], Any], np.ndarray, np.ndarray, float]:
    tl = System("three_link", K=0.0)
    rng = np.random.default_rng(1)
    q = tl.initial_state()[0] + 0.2 * rng.standard_normal((n, 3))
    v = 0.5 * rng.standard_normal((n, 3))
    return tl, lambda: ChainLaw(tl, "eqv", 0.5), q, v, 0.005


def _spacecraft(kind: str) -> Case:
    """The Table 4.1 spacecraft with dispersed initial rates under a steering law: ``velocity`` (4.69)
    (:class:`VelocitySteeringLoop`), ``acceleration`` (4.83) or ``cmg`` (the CMG SRSL (4.92)-(4.95)),
    the last two through :class:`SteeringLoop` (its compiled face where numba is present)."""

    def case(n: int) -> tuple[System, Callable[[], Any], np.ndarray, np.ndarray, float]:
        from eqv.lab.studies.chapter4 import CMG_BASELINE, NUMERICS, TABLE_4_1, pyramid_model_params

        p = {**TABLE_4_1, **CMG_BASELINE, **NUMERICS}
        plant = make_plant(pyramid_model_params(NUMERICS["pyramid"]))
        gains = {k: p[k] for k in ("K", "P", "Ws0", "Wg", "mu")}
        laws = {
            "velocity": lambda: velocity_law(plant.params, **gains),
            "acceleration": lambda: acceleration_law(plant.params, **gains, K_gd=p["K_gd"], h_bar=p["h_bar"]),
            "cmg": lambda: cmg_law(
                plant.params, K=p["K"], P=p["P"], alpha0=p["alpha0"], O0=p["O0"], dP0=p["dP0"], h_bar=p["h_bar"]
            ),
        }
        q0, v0 = start_state(
            plant,
            laws[kind](),
            sigma0=p["sigma0"],
            omega0=p["omega0"],
            gamma0=np.radians(p["gamma0_deg"]),
            Omega0=np.full(4, p["Omega0"]),
        )
        rng = np.random.default_rng(2)
        v = np.tile(v0, (n, 1))
        v[:, 3:6] += 0.005 * rng.standard_normal((n, 3))
        k_servo = NUMERICS["servo_gain"]
        if kind == "velocity":
            law = lambda: VelocitySteeringLoop(plant, servo_gain=k_servo, **gains)  # noqa: E731
        else:
            law = lambda: SteeringLoop(plant, laws[kind](), servo_gain=k_servo)  # noqa: E731
        return plant.system, law, np.tile(q0, (n, 1)), v, float(NUMERICS["dt"])

    return case


CASES: dict[str, Case] = {
    "rigid body, MRP regulator (2.71) + shadow switch": _rigid(False),
    "rigid body, saturated law (2.88) + kinks": _rigid(True),
    "rigid body, a user's numpy law(t, s) (2.71) + shadow switch": _user_rigid,
    "three-link, EQV feedback (3.87), warm-started factors": _three_link,
    "spacecraft, VSCMG velocity steering (4.69)": _spacecraft("velocity"),
    "spacecraft, VSCMG acceleration steering (4.83)": _spacecraft("acceleration"),
    "spacecraft, CMG SRSL (4.92)-(4.95)": _spacecraft("cmg"),
}


def _clock(threads: int) -> Callable[[], float]:
    """CPU time of this process for one thread (what the run costs, whatever else the shared machine
    runs), wall time with the batch's thread pool (what the threads buy)."""
    return time.process_time if threads == 1 else time.perf_counter


def _measure(case: str, n: int, threads: int, single: bool) -> tuple[float, float, float]:
    """(seconds per run-step, bare mj_step CPU seconds, ratio) of one case; ``single``: :func:`simulate`.

    The machine's speed drifts by tens of percent within a minute, so the case and the bare step are
    measured side by side in ROUNDS rounds (bare, the case, bare again; each round a third of the
    steps): the ratio is the median over rounds of the case's time over the mean of the round's two
    bare times, and the times reported are medians too."""
    system, law, q, v, dt = CASES[case](n)
    scale = next((f for key, f in STEP_SCALE.items() if key in case), 1.0)
    steps = max(20, int(scale * min(MAX_STEPS, max(50, ENV_STEPS // n))) // ROUNDS)
    model = system.model
    if single:
        simulate(system, law(), t_final=5 * dt, q0=q[0], v0=v[0], dt=dt)  # compile / warm up
    else:
        simulate_batch(system, law(), t_final=5 * dt, q0=q[:2], v0=v[:2], dt=dt, threads=threads)
    clock = _clock(1 if single else threads)
    pers, bares, ratios = [], [], []
    for _ in range(ROUNDS):
        before = bare_step(model, q[0], v[0], dt=dt, steps=1000, repeats=3)
        t0 = clock()
        if single:
            simulate(system, law(), t_final=steps * dt, q0=q[0], v0=v[0], dt=dt, record_every=RECORD_EVERY)
        else:
            trs = simulate_batch(
                system, law(), t_final=steps * dt, q0=q, v0=v, dt=dt, record_every=RECORD_EVERY, threads=threads
            )
            if not all(tr.complete for tr in trs):
                raise RuntimeError(f"{case}: a run failed: {next(tr.error for tr in trs if not tr.complete)}")
        per = (clock() - t0) / (steps * n)
        bare = 0.5 * (before + bare_step(model, q[0], v[0], dt=dt, steps=1000, repeats=3))
        pers.append(per)
        bares.append(bare)
        ratios.append(per / bare)
    return float(np.median(pers)), float(np.median(bares)), float(np.median(ratios))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("--quick", action="store_true", help="B = 1 and 256 only")
    ap.add_argument("--case", default="", help="only the cases whose name contains this text")
    ap.add_argument("--sizes", default="", help="comma-separated batch sizes (default 1,16,256,1024)")
    args = ap.parse_args()
    sizes = (1, 256) if args.quick else SIZES
    if args.sizes:
        sizes = tuple(int(x) for x in args.sizes.split(","))
    cores = os.cpu_count() or 1
    rows = []
    for case in [c for c in CASES if args.case in c]:
        for n in sizes:
            for threads, single in ((1, True), (1, False)) if n == 1 else ((1, False), (0, False)):
                per, bare, ratio = _measure(case, n, threads, single)
                rows.append(
                    {
                        "case": case,
                        "B": n,
                        "path": "simulate" if single else "simulate_batch",
                        "threads": 1 if threads == 1 else cores,
                        "ratio": round(ratio, 3),
                        "us_per_env_step": round(per * 1e6, 2),
                        "bare_us": round(bare * 1e6, 2),
                    }
                )
                if not args.json:
                    r = rows[-1]
                    print(
                        f"{case:55s} B={n:5d} {r['path']:14s} threads={r['threads']}: {r['us_per_env_step']:8.2f} us/env-step, "
                        f"bare {r['bare_us']:6.2f} us, ratio {r['ratio']:5.2f}",
                        flush=True,
                    )
    if args.json:
        print(json.dumps({"cases": rows}))


if __name__ == "__main__":
    main()
