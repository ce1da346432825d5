"""Throughput of a sweep: runs/s and environment-steps/s, relative to a bare mj_step on the same model.

Run: ``python bench/bench_sweep.py [--runs N] [--json]``. Three measurements of the three-link
comparison (``eqv-three-link-compare``: EQV feedback (3.87) and theta-dot feedback (3.89) from random
initial link rates, 15 s at dt = 0.005 s, every step recorded with its eigenfactors), side by side in
one run:

* ``sweep``: :func:`eqv.lab.sweep.run` on all cores (local worker processes; runs grouped into
  batches on :func:`eqv.sim.simulate_batch`), wall time including start-up and writing the table;
* ``batch``: one ``run_batch`` of the study in this process, one thread;
* ``single``: the study's single-run function (:func:`eqv.lab.studies.feedback.run_compare`), a few
  runs one after another, one thread (what a sweep cost before runs were batched).

An environment-step is one RK4 step of one run of one law (a comparison run has two laws). The
ratio divides the core-seconds per environment-step (wall x cores for the sweep, CPU time of this
process otherwise) by a bare single-thread RK4 ``mj_step`` of the three-link (CPU time, min of 5).

``--json`` prints ``{"rows": [{"path", "runs", "cores", "runs_per_s", "env_steps_per_s", "ratio"}, ...],
"bare_us": ...}``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from typing import Any

import numpy as np
from common import bare_step

from eqv.lab import sweep
from eqv.lab.studies import Context, get

STUDY = "eqv-three-link-compare"


def bare_three_link() -> float:
    """CPU seconds of one bare RK4 mj_step of the spring-free three-link at the study's step."""
    from eqv.lab.studies.feedback import three_link_system

    system = three_link_system(get(STUDY).params)
    q, v = system.initial_state()
    return bare_step(system.model, q, v)


def env_steps_per_run() -> int:
    p = get(STUDY).params
    return 2 * round(p["t_final"] / p["dt"])


def random_runs(n: int, seed: int = 1) -> list[dict[str, Any]]:
    study = get(STUDY)
    rng = np.random.default_rng(seed)
    return [{**study.params, "thetadot0_deg": rng.uniform(-120.0, 120.0, 3).tolist()} for _ in range(n)]


def row(path: str, runs: int, cores: int, seconds: float, bare: float) -> dict[str, Any]:
    steps = runs * env_steps_per_run()
    return {
        "path": path,
        "runs": runs,
        "cores": cores,
        "runs_per_s": round(runs / seconds, 3),
        "env_steps_per_s": round(steps / seconds, 1),
        "ratio": round(seconds * cores / steps / bare, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=256, help="runs of the sweep (default 256)")
    ap.add_argument("--batch", type=int, default=64, help="runs of the in-process batch (default 64)")
    ap.add_argument("--single", type=int, default=4, help="single runs one after another (default 4)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args()
    study = get(STUDY)
    bare = bare_three_link()
    cores = os.cpu_count() or 1
    rows = []

    study.run_batch(random_runs(2), Context(progress=False))  # warm up (compiled kernels)
    t0 = time.process_time()
    study.run_batch(random_runs(args.batch), Context(progress=False))
    rows.append(row("batch", args.batch, 1, time.process_time() - t0, bare))

    t0 = time.process_time()
    for p in random_runs(args.single):
        study.run(p, Context(progress=False))
    rows.append(row("single", args.single, 1, time.process_time() - t0, bare))

    spec = sweep.SweepSpec(study=STUDY, random={"thetadot0_deg": "uniform(-120, 120)"}, samples=args.runs, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        table = sweep.run(spec, tmp, progress=False, echo=lambda *a: None)
        wall = time.perf_counter() - t0
    ok = sum(s == "ok" for s in table.column("status").to_pylist())
    if ok != args.runs:
        raise SystemExit(f"bench_sweep: only {ok} of {args.runs} runs ok")
    rows.append(row("sweep", args.runs, cores, wall, bare))

    if args.json:
        print(json.dumps({"rows": rows, "bare_us": round(bare * 1e6, 3)}))
        return
    print(f"bare RK4 mj_step, three-link: {bare * 1e6:.2f} us; {env_steps_per_run()} env-steps per run")
    for r in rows:
        print(
            f"{r['path']:7s} {r['runs']:5d} runs on {r['cores']} core(s): {r['runs_per_s']:7.2f} runs/s, "
            f"{r['env_steps_per_s']:10.0f} env-steps/s, {r['ratio']:6.2f}x a bare mj_step per env-step and core"
        )
    single = next(r for r in rows if r["path"] == "single")
    batch = next(r for r in rows if r["path"] == "batch")
    print(f"batched vs single runs, one core: {batch['runs_per_s'] / single['runs_per_s']:.1f}x the runs/s")


if __name__ == "__main__":
    main()
