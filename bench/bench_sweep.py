"""Throughput of a sweep: runs/s and environment-steps/s, relative to a bare mj_step on the same model.

Run: ``python bench/bench_sweep.py [--runs N] [--json]``. Three measurements of the three-link
comparison (``eqv-three-link-compare``: EQV feedback (3.87) and theta-dot feedback (3.89) from random
initial link rates, 15 s at dt = 0.005 s, every step recorded with its eigenfactors), side by side in
one run:

* ``sweep``: :func:`eqv.lab.sweep.run` on all cores (local worker processes; runs grouped into
  batches on :func:`eqv.sim.simulate_batch`), wall time including start-up and writing the table;
* ``batch``: one ``run_batch`` of the study in this process, one thread;
* ``single``: the study's single-run function (:func:`eqv.lab.studies.feedback_comparison.run_compare`), a few
  runs one after another, one thread (what a sweep cost before runs were batched).

An environment-step is one RK4 step of one run of one law (a comparison run has two laws). The
ratio divides the core-seconds per environment-step (wall x cores for the sweep, CPU time of this
process otherwise) by a bare single-thread RK4 ``mj_step`` of the three-link (CPU time, min of 5).

``--json`` prints ``{"rows": [{"path", "runs", "cores", "runs_per_s", "env_steps_per_s", "ratio"}, ...],
"bare_us": ..., "live_view": {...}, "chapter4": {...}}``.

The live view (``eqv sweep --record``, :mod:`eqv.lab.sweep_rerun`): the same sweep of ``--view-runs``
runs (default 200) with the view logging to a file sink and without, alternating, min of
``--view-repeats`` (default 2) wall times each; ``live_view`` holds both, their ratio (target: at most
1.10), the parent process's CPU seconds (where the view's logging runs) and the recording's size.
``--view-only`` skips the throughput rows.

Chapter IV (``chapter4`` in the JSON): runs per second of a VSCMG sweep, vscmg-velocity over random
initial attitudes and rates (the spec of ``sweeps/vscmg-vs-cmg-random.json`` with ``--ch4-t-final``,
default 20 s; each run a VSCMG and a CMG MuJoCo run, recorded every 0.1 s), ``--ch4-batch`` runs
(default 32) in one ``run_batch`` against ``--ch4-single`` (default 4) single runs one after another,
both in this process on one thread (CPU time), and the ratio of their runs/s. ``--ch4-only`` runs only it.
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
    from eqv.lab.eqv_feedback import three_link_system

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


def chapter4_params(n: int, t_final: float, seed: int = 2) -> list[dict[str, Any]]:
    """The parameters of ``n`` runs of the Chapter IV sweep (vscmg-velocity, random sigma0 and omega0,
    no velocity-level model) ending at ``t_final``."""
    spec = sweep.SweepSpec(
        study="vscmg-velocity",
        random={"sigma0": "mrp_uniform", "omega0": "uniform(-0.05, 0.05)"},
        fixed={"t_final": float(t_final), "ideal": False},
        samples=n,
        seed=seed,
    )
    base = get("vscmg-velocity").params
    return [{**base, **r["params"]} for r in sweep.expand(spec)]


def chapter4_case(batch: int, single: int, t_final: float) -> dict[str, Any]:
    """Runs per second (CPU time, this process, one thread) of vscmg-velocity over random attitudes:
    ``batch`` runs in one ``run_batch`` and ``single`` runs one at a time with ``run``."""
    study = get("vscmg-velocity")
    ctx = Context(progress=False)
    assert study.run_batch is not None
    study.run_batch(chapter4_params(2, 1.0), ctx)  # warm up (compiled kernels)
    out: dict[str, Any] = {"study": study.name, "t_final_s": t_final}
    t0 = time.process_time()
    done = study.run_batch(chapter4_params(batch, t_final), ctx)
    cpu = time.process_time() - t0
    if any(isinstance(r, Exception) for r in done):
        raise SystemExit("bench_sweep: a Chapter IV batched run failed")
    out["batch"] = {"runs": batch, "cpu_s": round(cpu, 3), "runs_per_s": round(batch / cpu, 3)}
    t0 = time.process_time()
    for p in chapter4_params(single, t_final, seed=3):
        study.run(p, ctx)
    cpu = time.process_time() - t0
    out["single"] = {"runs": single, "cpu_s": round(cpu, 3), "runs_per_s": round(single / cpu, 3)}
    out["ratio"] = round(out["batch"]["runs_per_s"] / out["single"]["runs_per_s"], 2)
    return out


def _chapter4_text(c: dict[str, Any]) -> str:
    b, s = c["batch"], c["single"]
    return (
        f"Chapter IV ({c['study']}, t_final {c['t_final_s']:g} s, VSCMG + CMG run each, one core): batched "
        f"{b['runs']} runs {b['runs_per_s']:.2f} runs/s, single {s['runs']} runs {s['runs_per_s']:.2f} runs/s; "
        f"batched vs single {c['ratio']:.1f}x the runs/s"
    )


def live_view_overhead(runs: int, repeats: int) -> dict[str, Any]:
    """Wall and parent CPU seconds of one sweep with and without the live view (file sink), min of ``repeats``."""
    from eqv.lab.sweep_rerun import live_view

    spec = sweep.SweepSpec(study=STUDY, random={"thetadot0_deg": "uniform(-120, 120)"}, samples=runs, seed=1)
    wall: dict[str, list[float]] = {"without": [], "with": []}
    cpu: dict[str, list[float]] = {"without": [], "with": []}
    size = 0
    for _ in range(repeats):
        for mode in ("without", "with"):
            with tempfile.TemporaryDirectory() as tmp:
                view = live_view(spec, tmp, "file", echo=lambda *a: None) if mode == "with" else None
                t0, c0 = time.perf_counter(), time.process_time()
                table = sweep.run(spec, tmp, progress=False, echo=lambda *a: None, view=view)
                wall[mode].append(time.perf_counter() - t0)
                cpu[mode].append(time.process_time() - c0)
                if mode == "with":
                    size = os.path.getsize(os.path.join(tmp, "sweep.rrd"))
            ok = sum(s == "ok" for s in table.column("status").to_pylist())
            if ok != runs:
                raise SystemExit(f"bench_sweep: only {ok} of {runs} runs ok")
    return {
        "runs": runs,
        "repeats": repeats,
        "without_s": round(min(wall["without"]), 3),
        "with_s": round(min(wall["with"]), 3),
        "ratio": round(min(wall["with"]) / min(wall["without"]), 4),
        "parent_cpu_without_s": round(min(cpu["without"]), 3),
        "parent_cpu_with_s": round(min(cpu["with"]), 3),
        "rrd_bytes": size,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=256, help="runs of the sweep (default 256)")
    ap.add_argument("--batch", type=int, default=64, help="runs of the in-process batch (default 64)")
    ap.add_argument("--single", type=int, default=4, help="single runs one after another (default 4)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("--view-runs", type=int, default=200, help="runs of the live-view comparison (default 200)")
    ap.add_argument("--view-repeats", type=int, default=2, help="repeats of the live-view comparison (default 2)")
    ap.add_argument("--view-only", action="store_true", help="only the live-view comparison")
    ap.add_argument("--ch4-batch", type=int, default=32, help="Chapter IV runs in one batch (default 32)")
    ap.add_argument("--ch4-single", type=int, default=4, help="Chapter IV single runs (default 4)")
    ap.add_argument("--ch4-t-final", type=float, default=20.0, help="Chapter IV runs' t_final (default 20 s)")
    ap.add_argument("--ch4-only", action="store_true", help="only the Chapter IV case")
    args = ap.parse_args()
    if args.ch4_only:
        ch4 = chapter4_case(args.ch4_batch, args.ch4_single, args.ch4_t_final)
        print(json.dumps({"chapter4": ch4}) if args.json else _chapter4_text(ch4))
        return
    if args.view_only:
        live = live_view_overhead(args.view_runs, args.view_repeats)
        print(json.dumps({"live_view": live}) if args.json else _live_text(live))
        return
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
    live = live_view_overhead(args.view_runs, args.view_repeats)
    ch4 = chapter4_case(args.ch4_batch, args.ch4_single, args.ch4_t_final)

    if args.json:
        print(json.dumps({"rows": rows, "bare_us": round(bare * 1e6, 3), "live_view": live, "chapter4": ch4}))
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
    print(_live_text(live))
    print(_chapter4_text(ch4))


def _live_text(live: dict[str, Any]) -> str:
    return (
        f"live view (file sink), {live['runs']} runs, min of {live['repeats']}: {live['with_s']:.2f} s vs "
        f"{live['without_s']:.2f} s without, ratio {live['ratio']:.3f} (target <= 1.10); parent CPU "
        f"{live['parent_cpu_with_s']:.2f} s vs {live['parent_cpu_without_s']:.2f} s; sweep.rrd {live['rrd_bytes'] / 1e6:.1f} MB"
    )


if __name__ == "__main__":
    main()
