"""Cost of the VSCMG recording per row-sample: the recorded signals of B runs at one sample.

Run: ``python bench/bench_record.py [--rows 1 32 128] [--json]``. For the velocity law (4.69) and the CMG
SRSL (4.92)-(4.95) on the Table 4.1 spacecraft (``vscmg-velocity``'s plant), the states of B runs from
random initial attitudes and rates after 0.1 s of the batched loop, then the recording of those B rows
(:func:`eqv.vscmg.closed_loop._signal_rows`, what ``run_mujoco_batch`` records at each sample, and
``run_mujoco`` with B = 1) timed in two ways: all rows in one call, and one row at a time (B calls of one
row each, the cost of a per-run recording). CPU time of this process, minimum of 5 repeats, in
microseconds per row-sample (one run at one recorded sample).

``--json`` prints ``{"rows": [{"law", "B", "batched_us", "one_at_a_time_us"}, ...]}``.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any, Callable

import numpy as np

from eqv.lab.studies.chapter4 import (
    VEL_PARAMS,
    cmg_law_from,
    common_params,
    pyramid_model_params,
    start_of,
    velocity_law_from,
)
from eqv.sim import simulate_batch
from eqv.vscmg import closed_loop as cl
from eqv.vscmg import make_plant


def recorded_inputs(plant: cl.Plant, law: cl.Law, p: dict[str, Any], B: int) -> tuple[Any, ...]:
    """``(t, q, v, tau, qacc)`` of B runs at their sample after 0.1 s of the batched loop."""
    rng = np.random.default_rng(B)
    runs = [dict(p, sigma0=list(rng.uniform(-0.5, 0.5, 3)), omega0=list(rng.uniform(-0.05, 0.05, 3))) for _ in range(B)]
    starts = [start_of(plant, law, q) for q in runs]
    got: dict[str, Any] = {}

    def grab(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, fields: Any) -> dict[str, Any]:
        got["at"] = (t, q.copy(), v.copy(), tau.copy(), np.array(fields.qacc))
        return {"_": np.zeros(len(q))}

    q0, v0 = np.array([s[0] for s in starts]), np.array([s[1] for s in starts])
    loop = cl.SteeringLoop(plant, law, p["servo_gain"])
    simulate_batch(plant.system, loop, t_final=0.1, q0=q0, v0=v0, dt=p["dt"], record_every=1000, signals=grab)
    return got["at"]


def per_row_sample(fn: Callable[[], Any], B: int, calls: int) -> float:
    """Microseconds per row-sample of ``fn`` (which records B rows): min over 5 repeats of ``calls`` calls."""
    fn()
    best = np.inf
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.process_time() - t0) / calls / B)
    return float(best * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[1, 32, 128], help="batch sizes B (default 1 32 128)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args()
    p = common_params({**VEL_PARAMS, "t_final": 1.0, "ideal": False})
    plant = make_plant(pyramid_model_params(p["pyramid"]))
    out = []
    for name, law in (("velocity", velocity_law_from(plant, p)), ("cmg", cmg_law_from(plant, p))):
        rows = cl._signal_rows(plant, law)
        for B in args.rows:
            t, q, v, tau, qa = recorded_inputs(plant, law, p, B)
            calls = max(2, 4000 // B)
            batched = per_row_sample(lambda: rows(t, q, v, tau, qa), B, calls)
            one = per_row_sample(
                lambda: [rows(t, q[i : i + 1], v[i : i + 1], tau[i : i + 1], qa[i : i + 1]) for i in range(B)], B, calls
            )
            out.append({"law": name, "B": B, "batched_us": round(batched, 2), "one_at_a_time_us": round(one, 2)})
    if args.json:
        print(json.dumps({"rows": out}))
        return
    for r in out:
        print(
            f"{r['law']:8s} B = {r['B']:4d}: {r['batched_us']:7.2f} us a row-sample batched, "
            f"{r['one_at_a_time_us']:7.2f} us one row at a time ({r['one_at_a_time_us'] / r['batched_us']:.1f}x)"
        )


if __name__ == "__main__":
    main()
