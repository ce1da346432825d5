"""How much the Rerun sink adds to a study's wall time (target: at most 25 %).

Runs, with and without the file sink (``DIR/recording.rrd``, as ``eqv run`` writes it):

1. the closed loop of ``mrp-tumble`` alone (rigid body, MRP law (2.71) at every RK4 stage, its
   signals sigma, omega, u, V, Vdot, Phi, quat), 300 s at dt = 0.01, recording every k-th step;
2. the whole ``mrp-tumble`` study (loop + independent scipy integration + metrics), if registered.

Prints the rerun-sdk version, the wall times (min of ``--repeats`` alternating runs, after a warm-up) and the
ratios measured in this one run.
Usage: ``PYTHONPATH=. python bench/bench_rerun.py [--record-every 10] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from eqv.sim import simulate
from eqv.system import System
from viz.rerun_sink import make_sink_factory


def _paired(base: Callable[[], Any], sink: Callable[[], Any], repeats: int) -> tuple[float, float]:
    """Min wall time of each, after one warm-up of each, alternating runs (the machine is shared)."""
    best = [float("inf"), float("inf")]
    base(), sink()
    for _ in range(repeats):
        for i, fn in enumerate((base, sink)):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best[0], best[1]


def loop_once(sinks: list[Any], *, t_final: float, record_every: int) -> None:
    """The mrp-tumble closed loop (Table 2.1, law (2.71)) with that study's recorded signals."""
    from controllers.mrp import mrp_lyapunov, mrp_lyapunov_rate, mrp_regulator
    from eqv import attitude as att

    inertia, K, P = [140.0, 100.0, 80.0], 7.11, np.array([18.67, 2.67, 10.67])
    system = System("rigid_body", inertia=inertia, sigma0=[0.6, -0.4, 0.2], omega0=[0.7, 0.2, -0.15], timestep=0.01)
    I = np.diag(inertia)
    tau = np.zeros(system.nv)

    def controller(t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        tau[3:6] = mrp_regulator(att.mrp_from_quat(q[3:7]), v[3:6], K=K, P=P)
        return tau

    def signals(t, q, v, u6, data):
        s, w, u = att.mrp_from_quat(q[3:7]), v[3:6], u6[3:6]
        return {
            "sigma": s,
            "omega": w,
            "u": u,
            "quat": q[3:7],
            "V": mrp_lyapunov(s, w, K=K, inertia=I),
            "Vdot": mrp_lyapunov_rate(s, w, u, K=K),
            "Phi": att.principal_angle(q[3:7]),
        }

    simulate(system, controller, t_final=t_final, dt=0.01, record_every=record_every, signals=signals, sinks=sinks)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=300.0)
    ap.add_argument("--record-every", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-study", action="store_true", help="only the closed loop")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_rerun_"))

    def with_sink(tag: str, run: Callable[[Callable[[str], list[Any]]], Any]) -> Callable[[], None]:
        def go() -> None:
            factory, finish = make_sink_factory(tmp / tag, "mrp-tumble", mode="file")
            run(factory)
            finish()

        return go

    import rerun

    print(f"rerun-sdk {rerun.__version__}", flush=True)
    print(f"{'case':<46} {'no sink (s)':>11} {'rerun (s)':>10} {'ratio':>6} {'rrd (MB)':>9}", flush=True)

    def report(name: str, base: float, sink: float, size: float) -> None:
        print(f"{name:<46} {base:>11.3f} {sink:>10.3f} {sink / base:>6.3f} {size:>9.2f}", flush=True)

    for every in sorted({a.record_every, 1}, reverse=True):

        def loop(factory: Callable[[str], list[Any]] | None, every: int = every) -> None:
            loop_once(factory("mujoco") if factory else [], t_final=a.t_final, record_every=every)

        base, sink = _paired(lambda: loop(None), with_sink(f"loop{every}", loop), a.repeats)
        size = (tmp / f"loop{every}" / "recording.rrd").stat().st_size / 1e6
        report(f"closed loop, {a.t_final:g} s, record every {every}", base, sink, size)

    if not a.skip_study:
        from eqv.lab.studies import Context, get

        study = get("mrp-tumble")
        params = dict(study.params, t_final=a.t_final)

        def run_study(factory: Callable[[str], list[Any]] | None) -> None:
            study.run(params, Context(out_dir=tmp, progress=False, sink_factory=factory))

        base, sink = _paired(lambda: run_study(None), with_sink("study", run_study), a.repeats)
        size = (tmp / "study" / "recording.rrd").stat().st_size / 1e6
        report(f"mrp-tumble study (record every {params['record_every']})", base, sink, size)


if __name__ == "__main__":
    main()
