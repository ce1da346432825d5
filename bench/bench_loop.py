"""Per-step cost of the closed loop (eqv.sim.simulate) relative to a bare mj_step loop, same model.

Run: ``python bench/bench_loop.py`` (``--json``: the same as one JSON object). Prints, per case, the cost of one step in microseconds and its
ratio to a bare RK4 ``mj_step`` measured side by side: the median over three rounds of (bare, loop,
bare) of the loop's time over the mean of the two bare times (each the min of 3 repeats). The library's
laws with compiled batch faces (``RigidBodyLoop`` with ``MRPRegulator`` / ``SaturatedMRP``, ``ChainLaw``
(3.89) and (3.88)) are stepped in one compiled call between two records; (3.87) and a law given as a
Python function are called at every stage.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from common import bare_step

from controllers.mrp import MRPRegulator, SaturatedMRP, mrp_regulator
from eqv.laws import ChainLaw, RigidBodyLoop
from eqv.sim import simulate
from eqv.system import System

STEPS = 3000


ROUNDS = 3  # side-by-side rounds of (bare, loop, bare) per case


def _bare(system: System) -> float:
    q, v = system.initial_state()
    return bare_step(system.model, q, v, steps=STEPS, repeats=3, clock=time.perf_counter)


def _loop(system: System, controller, record_every: int) -> float:
    dt = system.model.opt.timestep
    t0 = time.perf_counter()
    simulate(system, controller, t_final=STEPS * dt, record_every=record_every)
    return (time.perf_counter() - t0) / STEPS


def _measure(system: System, controller, record_every: int) -> tuple[float, float, float]:
    """(bare, loop, ratio): medians over ROUNDS rounds of (bare, loop, bare), the ratio of each round's
    loop to the mean of its two bare times (the machine's speed drifts between measurements)."""
    _loop(system, controller, record_every)  # warm up (compiled faces load from numba's cache)
    bares, loops, ratios = [], [], []
    for _ in range(ROUNDS):
        before = _bare(system)
        loop = _loop(system, controller, record_every)
        bare = 0.5 * (before + _bare(system))
        bares.append(bare)
        loops.append(loop)
        ratios.append(loop / bare)
    return float(np.median(bares)), float(np.median(loops)), float(np.median(ratios))


def main() -> None:
    rb, tl = System("rigid_body"), System("three_link", K=0.0)
    K, P = 7.11, np.array([18.67, 2.67, 10.67])
    cases = [
        ("rigid_body, no control", rb, None),
        ("rigid_body, MRP law (2.71) + shadow switch", rb, RigidBodyLoop(rb, MRPRegulator(K=K, P=P))),
        (
            "rigid_body, (2.71) as a Python function",
            rb,
            RigidBodyLoop(rb, lambda s, w: mrp_regulator(s, w, K=K, P=P)),
        ),
        ("rigid_body, saturated law (2.88)", rb, RigidBodyLoop(rb, SaturatedMRP(K=K, P=P, u_max=1.0))),
        ("three_link, theta-dot damping (3.89) ChainLaw", tl, ChainLaw(tl, "xdot", 0.5)),
        ("three_link, scalar EQV damping (3.88) ChainLaw", tl, ChainLaw(tl, "eqv_scalar", 0.5)),
        ("three_link, EQV damping (3.87) ChainLaw", tl, ChainLaw(tl, "eqv", 0.5)),
        ("three_link, q-dot damping as a Python lambda", tl, lambda t, q, v: -0.5 * v),
        ("three_link, q-dot damping as a user's law(t, s)", tl, lambda t, s: -0.5 * s.v),
    ]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    as_json = parser.parse_args().json
    rows = []
    if not as_json:
        print(f"{'case':52s} {'bare mj_step (us)':>18s} {'loop, record 1/10 (us)':>23s} {'ratio':>7s}")
    for name, system, ctrl in cases:
        b, l, r = _measure(system, ctrl, 10)
        rows.append({"case": name, "bare_us": b * 1e6, "loop_us": l * 1e6, "ratio": r})
        if not as_json:
            print(f"{name:52s} {b * 1e6:18.1f} {l * 1e6:23.1f} {r:7.1f}", flush=True)
    if as_json:
        print(json.dumps({"cases": rows}))


if __name__ == "__main__":
    main()
