"""The ``eqv`` command: ``list``, ``run``, ``check``, ``report``, ``view``.

Errors a user can fix (unknown names, bad ``--set`` values, missing or malformed files) print one
line ``eqv: error: ...`` and exit 2; a study whose checks fail exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

from eqv.errors import InputError
from eqv.lab.executor import check_workers, default_workers
from eqv.sim import STOP


def _cmd_list(args: argparse.Namespace) -> int:
    from eqv.lab.studies import get, load_all

    if args.study:
        s = get(args.study)
        print(f"{s.name}  [{s.ref}]  {s.summary}\n")
        print("parameters (what --set, --grid and --random accept):")
        width = max(len(k) for k in s.params)
        for k, v in s.params.items():
            print(f"  {k.ljust(width)}  = {json.dumps(v)}  {s.describe(k)}")
        if s.run_batch is not None:
            print(
                f"\nsweeps run this study's runs in batches: runs that differ only in {', '.join(s.batch_over)} "
                "share one batched simulation"
            )
        return 0
    studies = load_all()
    width = max(len(n) for n in studies)
    for name in sorted(studies):
        s = studies[name]
        tag = "  (on demand: not in 'all')" if s.on_demand else ""
        print(f"{name.ljust(width)}  [{s.ref}]  {s.summary}{tag}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from eqv.lab.runner import run_study
    from eqv.lab.studies import get, load_all

    check_workers(args.workers)
    if args.names == ["all"]:
        studies = load_all()
        names = sorted(n for n, s in studies.items() if not s.on_demand)
        for n in sorted(set(studies) - set(names)):
            print(f"eqv: 'all' leaves out {n} (about {studies[n].cost / 60:.0f} min): run it by name", file=sys.stderr)
    else:
        names = list(args.names)
    for n in names:
        get(n)  # unknown names fail before anything runs
    if args.set and len(names) > 1:
        # keys must exist in every named study
        from eqv.lab.runner import parse_overrides

        for n in names:
            parse_overrides(get(n), args.set)
    mode = "none" if args.no_rerun else ("spawn" if args.spawn else ("connect" if args.connect is not None else "file"))
    url = args.connect or None
    workers = min(args.workers or default_workers(), len(names))
    if workers > 1:
        return _run_parallel(names, args, mode, url, workers)
    failed = []
    with _stop_on_signals():
        for n in names:
            ok = run_study(
                n,
                Path(args.out),
                overrides=args.set or (),
                rerun=mode,
                url=url,
                progress=not args.no_progress and sys.stderr.isatty(),
                figures=not args.no_figures,
            )
            if not ok:
                failed.append(n)
            if STOP.is_set():  # a signal arrived after the study's last step: its results are whole; stop here
                print(f"eqv: stopped by {signal.Signals(STOP.signum).name} after {n}", file=sys.stderr)
                return 128 + STOP.signum
    if failed:
        print(f"\na verification failed or a claim changed its status in: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


@contextlib.contextmanager
def _stop_on_signals(forward: Any = None) -> Iterator[None]:
    """SIGINT and SIGTERM ask the running simulation to stop at its next step (a second signal stops at
    once); the runner then writes the partial results with status ``interrupted``. ``forward(signum)``
    passes the first signal on at once (to worker processes, which stop their running study at its next
    step: a ``kill -INT`` or ``kill -TERM`` reaches the parent alone)."""

    def handler(signum: int, frame: Any) -> None:
        if STOP.is_set():
            raise KeyboardInterrupt
        STOP.set(signum)
        if forward is not None:
            forward(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    STOP.clear()
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _expected_cost(name: str, out: Path) -> float:
    """Seconds a study is expected to take, for scheduling only: its last run's wall time in ``out``, else
    the study's ``cost`` hint."""
    from eqv.lab.studies import get

    try:
        return float(json.loads((out / name / "results.json").read_text())["wall_time_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return get(name).cost


def _run_parallel(names: list[str], args: argparse.Namespace, mode: str, url: str | None, workers: int) -> int:
    """Studies in worker processes; each study's console output printed whole, in the order of ``names``."""
    from tqdm import tqdm

    from eqv.lab.executor import Executor
    from eqv.lab.runner import run_study_task

    order = sorted(names, key=lambda n: -_expected_cost(n, Path(args.out)))  # longest first: a short makespan
    tasks = [(run_study_task, (n, str(args.out), list(args.set or ()), mode, url, not args.no_figures)) for n in order]
    results: dict[str, dict[str, Any]] = {}
    printed = 0
    codes: list[int] = []
    failed: list[str] = []
    bar = tqdm(total=len(names), desc="studies", unit="study", disable=args.no_progress or not sys.stderr.isatty())
    with Executor(workers=workers, on_signal="stop") as ex, _stop_on_signals(forward=ex.signal_workers):
        for res in ex.map_unordered(tasks, stop=STOP):
            results[res["name"]] = res
            bar.update(1)
            while printed < len(names) and names[printed] in results:  # stable order, each study whole
                r = results[names[printed]]
                if r["output"]:
                    bar.write(r["output"])
                if r["error"]:
                    bar.write(f"eqv: {r['name']}: {r['error']}", file=sys.stderr)
                    codes.append(r["exit"])
                elif not r["ok"]:
                    failed.append(r["name"])
                printed += 1
    if STOP.is_set():  # a stop skipped some studies: print the others' output (the interrupted ones) anyway
        for n in names[printed:]:
            if n not in results:
                continue
            r = results[n]
            if r["output"]:
                bar.write(r["output"])
            if r["error"]:
                bar.write(f"eqv: {r['name']}: {r['error']}", file=sys.stderr)
                codes.append(r["exit"])
    bar.close()
    interrupted = [c for c in codes if c > 128]
    if interrupted or STOP.is_set():
        return interrupted[0] if interrupted else 128 + STOP.signum
    if codes:
        return max(codes)
    if failed:
        print(f"\na verification failed or a claim changed its status in: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def _fixed_values(items: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` of eqv sweep as fixed values: JSON, or a bare word (a string parameter's value)."""
    from eqv.lab import schema, sweep

    fixed: dict[str, Any] = {}
    for k, v in sweep.parse_assignments(items, "--set").items():
        try:
            fixed[k] = schema.loads(v, f"--set {k}")
        except InputError:
            fixed[k] = v  # a bare word: a string parameter's value (the schema checks it)
    return fixed


def _cmd_sweep(args: argparse.Namespace) -> int:
    from eqv.lab import schema, sweep

    check_workers(args.workers)
    if args.spec:
        spec = sweep.SweepSpec.from_file(_spec_path(args.spec))
        if args.study and args.study != spec.study:
            raise InputError(f"the spec is a sweep of {spec.study!r}, not {args.study!r}")
        if args.samples is not None:  # e.g. a short look at a large Monte Carlo spec
            spec = dataclasses.replace(spec, samples=args.samples)
        if args.seed is not None:
            spec = dataclasses.replace(spec, seed=args.seed)
        for option, given in (("--grid", args.grid), ("--random", args.random), ("--from", args.rows_from)):
            if given:
                raise InputError(
                    f"{option} cannot be combined with --spec: put it in the spec file (its {option[2:]!r} key)"
                )
        if args.set:  # fixed overrides on top of the spec's (a key the spec sweeps is refused by the schema)
            spec = dataclasses.replace(spec, fixed={**spec.fixed, **_fixed_values(args.set)})
    else:
        if not args.study:
            raise InputError("eqv sweep needs a STUDY or --spec FILE")
        grid = {}
        for k, v in sweep.parse_assignments(args.grid or [], "--grid").items():
            try:
                grid[k] = schema.loads(v, f"--grid {k}")
            except InputError:
                raise InputError(f"--grid {k}: {v!r} is not a JSON list of values") from None
        fixed = _fixed_values(args.set or [])
        rows = sweep.read_rows(args.rows_from) if args.rows_from else []
        spec = sweep.SweepSpec(
            study=args.study,
            fixed=fixed,
            grid=grid,
            random=sweep.parse_assignments(args.random or [], "--random"),
            samples=1 if args.samples is None else args.samples,
            seed=0 if args.seed is None else args.seed,
            rows=rows,
        )
    view, live = _live_view(args, spec)
    with _stop_on_signals():
        table = sweep.run(
            spec,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            keep_trajectories=args.keep_trajectories,
            progress=not args.no_progress and sys.stderr.isatty(),
            view=view,
        )
        status = table.column("status").to_pylist() if table.num_rows else []
        print(
            f"{args.out}: {len(status)} runs ({status.count('ok')} ok, {status.count('failed')} failed, "
            f"{status.count('error')} errors)"
        )
        if live and not STOP.is_set() and args.serve:  # the relay and web viewer live in this process
            print("rerun: the sweep is done; the web viewer stays up until Ctrl-C", flush=True)
            while not STOP.is_set():
                time.sleep(0.2)
            live[0].shutdown()
            return 0
    if STOP.is_set():
        return 128 + STOP.signum
    return 0


def _live_view(args: argparse.Namespace, spec: Any) -> tuple[Any, list[Any]]:
    """The ``view`` of :func:`eqv.lab.sweep.run` for ``--spawn``/``--connect``/``--serve``/``--record``
    (None without), and a list that holds the view once made."""
    mode = (
        "spawn"
        if args.spawn
        else "connect"
        if args.connect is not None
        else "serve"
        if args.serve
        else "file"
        if args.record
        else None
    )
    if mode is None:
        if args.view_metric:
            raise InputError("--view-metric needs a live view: --spawn, --connect, --serve or --record")
        return None, []
    from eqv.lab.sweep_rerun import live_view

    where = {"bind": args.bind, "grpc_port": args.grpc_port, "web_port": args.web_port} if mode == "serve" else {}
    make = live_view(spec, args.out, mode, url=args.connect or None, metric=args.view_metric, **where)
    live: list[Any] = []

    def view() -> Any:
        live.append(make())
        return live[-1]

    return view, live


def _spec_path(spec: str) -> Path:
    """A spec file, or the name of a sweep shipped in sweeps/ (``three-link-eqv-vs-rate``)."""
    p = Path(spec)
    if p.exists():
        return p
    shipped = Path(__file__).resolve().parents[2] / "sweeps" / f"{spec}.json"
    if shipped.exists():
        return shipped
    raise InputError(f"--spec {spec!r}: no such file, and no shipped sweep of that name in sweeps/")


def _cmd_compare(args: argparse.Namespace) -> int:
    from eqv.lab.compare import compare

    if args.recordings:
        from eqv.lab.sweep_rerun import parse_run_ids, write_recordings

        if args.metric and len(args.metric) > 1:
            raise InputError("--recordings chooses runs by one --metric; give it once")
        paths = write_recordings(
            args.dir,
            metric=(args.metric or [None])[0],
            run_ids=parse_run_ids(args.runs or []),
            better=args.better,
            picks=[w.strip() for w in (args.pick or "best,median,worst").split(",")],
        )
        for p in paths:
            print(p)
        if args.view:
            from viz.rerun_sink import view

            return int(view(paths) or 0)
        print(f"open them with: eqv view {args.dir}")
        return 0
    extra = [o for o, given in (("--runs", args.runs), ("--view", args.view), ("--pick", args.pick)) if given]
    if extra:
        raise InputError(f"{extra[0]} goes with --recordings")
    print(
        compare(
            args.dir, by=args.by or (), metrics=args.metric or (), figures=not args.no_figures, every_run=args.every_run
        )
    )
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from eqv.lab import check

    return check.run(args)


def _cmd_report(args: argparse.Namespace) -> int:
    from eqv.lab.report import write_report

    path, problems = write_report(Path(args.dir))
    print(path)
    for p in problems:
        print(f"eqv: {p}", file=sys.stderr)
    return 1 if problems else 0


def _cmd_view(args: argparse.Namespace) -> int:
    from viz.rerun_sink import view

    p = Path(args.path)
    if p.is_dir() and (p / "sweep.json").is_file():  # a sweep: its live view and its selected runs
        from eqv.lab.sweep_rerun import recording_paths

        paths = recording_paths(p)
        if not paths:
            raise InputError(
                f"{str(p)!r} holds no recordings: write them with `eqv compare {p} --recordings` "
                f"(or run the sweep with --record)"
            )
        return int(view(paths) or 0)
    return int(view(p) or 0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eqv", description="Schaub (1998) studies on MuJoCo: run, check, report, view")
    sub = p.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("list", help="list the registered studies, or one study's parameters")
    sp.add_argument("study", nargs="?", metavar="STUDY", help="show this study's parameters, defaults and meaning")
    sp.set_defaults(func=_cmd_list)

    sp = sub.add_parser("run", help="run studies and write DIR/NAME/{results.json,trajectory.npz,recording.rrd}")
    sp.add_argument("names", nargs="+", metavar="NAME", help="study names (see `eqv list`) or `all`")
    sp.add_argument("--out", default="runs", metavar="DIR", help="output folder (default: runs)")
    sp.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a study parameter (JSON value), repeatable"
    )
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--spawn", action="store_true", help="also open the Rerun viewer (falls back to the file)")
    g.add_argument(
        "--connect",
        nargs="?",
        const="",
        metavar="URL",
        help="stream to a running Rerun viewer (default rerun+http://127.0.0.1:9876/relay)",
    )
    g.add_argument("--no-rerun", action="store_true", help="do not write a Rerun recording")
    sp.add_argument("--no-figures", action="store_true", help="do not write PNG figures")
    sp.add_argument("--no-progress", action="store_true", help="no progress bars")
    sp.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="run studies in N worker processes (default: all cores; 1: in this process)",
    )
    sp.set_defaults(func=_cmd_run)

    _add_sweep_parser(sub)
    _add_compare_parser(sub)

    sp = sub.add_parser("check", help="cross-check the EQV layer against MuJoCo on any MJCF model")
    try:
        from eqv.lab import check

        check.configure_parser(sp)
    except ImportError:
        sp.add_argument("model")
    sp.set_defaults(func=_cmd_check)

    sp = sub.add_parser("report", help="write DIR/REPORT.md from the studies run into DIR")
    sp.add_argument("dir", metavar="DIR")
    sp.set_defaults(func=_cmd_report)

    sp = sub.add_parser("view", help="open a saved Rerun recording (or a sweep folder's), its time cursor at the end")
    sp.add_argument("path", metavar="PATH", help="a .rrd file, a run directory, or a sweep folder")
    sp.set_defaults(func=_cmd_view)
    return p


def _add_sweep_parser(sub: Any) -> None:
    """``eqv sweep``: the spec, the engine, the live view."""
    sp = sub.add_parser("sweep", help="run a study over a parameter space into DIR/runs.parquet")
    sp.add_argument("study", nargs="?", metavar="STUDY", help="the study (see `eqv list`)")
    sp.add_argument("--out", required=True, metavar="DIR", help="sweep folder (runs.parquet, parts/, sweep.json)")
    sp.add_argument("--spec", metavar="FILE", help="a sweep spec (JSON) or the name of one in sweeps/")
    sp.add_argument("--grid", action="append", metavar="KEY=JSON_LIST", help="grid values (cartesian product)")
    sp.add_argument(
        "--random",
        action="append",
        metavar="KEY=DIST",
        help="Monte Carlo: uniform(a,b), normal(mu,sigma), loguniform(a,b), inertia(lo,hi), mrp_uniform, quat_uniform",
    )
    sp.add_argument("--samples", type=int, default=None, help="draws per grid point with --random (overrides a spec's)")
    sp.add_argument("--seed", type=int, default=None, help="seed of the draws (default 0, or the spec's)")
    sp.add_argument("--from", dest="rows_from", metavar="FILE", help="rows of parameters (CSV, Parquet, JSON)")
    sp.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="a fixed override, as in eqv run (also on top of --spec)"
    )
    sp.add_argument(
        "--workers", type=int, default=None, metavar="N", help="local worker processes (default: all cores)"
    )
    sp.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster (tcp://host:8786)")
    sp.add_argument("--resume", action="store_true", help="finish an interrupted sweep without redoing runs")
    sp.add_argument("--keep-trajectories", action="store_true", help="also keep every run's trajectory (Parquet)")
    sp.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--spawn", action="store_true", help="live view: open the Rerun viewer (also writes DIR/sweep.rrd)")
    g.add_argument(
        "--connect",
        nargs="?",
        const="",
        metavar="URL",
        help="live view: stream to a running Rerun viewer (default rerun+http://127.0.0.1:9876/relay)",
    )
    g.add_argument("--serve", action="store_true", help="live view: serve a web viewer and print its address")
    g.add_argument("--record", action="store_true", help="live view: write DIR/sweep.rrd only")
    sp.add_argument("--view-metric", metavar="NAME", help="the live view's metric (scatter, distributions)")
    sp.add_argument("--bind", default="0.0.0.0", metavar="IP", help="--serve: address to listen on (default 0.0.0.0)")
    sp.add_argument("--web-port", type=int, default=9090, metavar="PORT", help="--serve: web viewer port (9090)")
    sp.add_argument("--grpc-port", type=int, default=9876, metavar="PORT", help="--serve: Rerun relay port (9876)")
    sp.set_defaults(func=_cmd_sweep)


def _add_compare_parser(sub: Any) -> None:
    """``eqv compare``: COMPARE.md, or the selected runs as recordings."""
    sp = sub.add_parser("compare", help="write DIR/COMPARE.md (and figures) from a sweep")
    sp.add_argument("dir", metavar="DIR")
    sp.add_argument("--by", action="append", metavar="KEY", help="group by this parameter (repeatable)")
    sp.add_argument("--metric", action="append", metavar="NAME", help="only metrics starting with NAME (repeatable)")
    sp.add_argument("--every-run", action="store_true", help="also a table with one row per run")
    sp.add_argument("--no-figures", action="store_true", help="no PNG figures")
    sp.add_argument(
        "--recordings",
        action="store_true",
        help="write DIR/recordings/: best, median and worst run per law for --metric (or --runs), rerun if not kept",
    )
    sp.add_argument("--runs", action="append", metavar="IDS", help="--recordings: these run ids (3,7; repeatable)")
    sp.add_argument("--pick", metavar="WHICH", help="--recordings: some of best,median,worst (default all three)")
    sp.add_argument("--view", action="store_true", help="--recordings: then open them in the viewer (as eqv view DIR)")
    sp.add_argument(
        "--better", choices=("lower", "higher"), default="lower", help="--recordings: which values of --metric are best"
    )
    sp.set_defaults(func=_cmd_compare)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (Exception, KeyboardInterrupt) as exc:
        from eqv.lab.runner import describe_failure

        message, code, internal = describe_failure(exc)
        if internal and os.environ.get("EQV_DEBUG"):
            raise
        print(f"eqv: {message}" + (" (set EQV_DEBUG=1 for the traceback)" if internal else ""), file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
