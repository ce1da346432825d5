"""The ``eqv`` command: ``list``, ``run``, ``check``, ``report``, ``view``.

Errors a user can fix (unknown names, bad ``--set`` values, missing or malformed files) print one
line ``eqv: error: ...`` and exit 2; a study whose checks fail exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from pathlib import Path
from typing import Any, Iterator, Sequence

from eqv.errors import ConvergenceError, RunInterrupted, SimulationError
from eqv.lab.rundir import OutputError
from eqv.sim import STOP


def _cmd_list(args: argparse.Namespace) -> int:
    from eqv.lab.studies import load_all

    studies = load_all()
    width = max(len(n) for n in studies)
    for name in sorted(studies):
        s = studies[name]
        print(f"{name.ljust(width)}  [{s.ref}]  {s.summary}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from eqv.lab.runner import run_study
    from eqv.lab.studies import get, load_all

    names = sorted(load_all()) if args.names == ["all"] else list(args.names)
    for n in names:
        get(n)  # unknown names fail before anything runs
    if args.set and len(names) > 1:
        # keys must exist in every named study
        from eqv.lab.runner import parse_overrides

        for n in names:
            parse_overrides(get(n), args.set)
    mode = "none" if args.no_rerun else ("spawn" if args.spawn else ("connect" if args.connect is not None else "file"))
    url = args.connect or None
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
def _stop_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM ask the running simulation to stop at its next step (a second signal stops at
    once); the runner then writes the partial results with status ``interrupted``."""

    def handler(signum: int, frame: Any) -> None:
        if STOP.is_set():
            raise KeyboardInterrupt
        STOP.set(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    STOP.clear()
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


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

    return int(view(Path(args.path)) or 0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eqv", description="Schaub (1998) studies on MuJoCo: run, check, report, view")
    sub = p.add_subparsers(dest="command", required=True)

    sp = sub.add_parser("list", help="list the registered studies")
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
        help="stream to a running Rerun viewer (default rerun+http://127.0.0.1:9876/proxy)",
    )
    g.add_argument("--no-rerun", action="store_true", help="do not write a Rerun recording")
    sp.add_argument("--no-figures", action="store_true", help="do not write PNG figures")
    sp.add_argument("--no-progress", action="store_true", help="no progress bars")
    sp.set_defaults(func=_cmd_run)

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

    sp = sub.add_parser("view", help="open a saved Rerun recording")
    sp.add_argument("path", metavar="PATH")
    sp.set_defaults(func=_cmd_view)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except RunInterrupted as exc:
        name = signal.Signals(exc.signum).name if exc.signum else "a stop request"
        t = exc.partial.t[-1] if exc.partial is not None and len(exc.partial.t) else 0.0
        print(
            f"eqv: interrupted by {name} at t = {t:.6g} s; partial results kept (status interrupted)", file=sys.stderr
        )
        return 128 + (exc.signum or signal.SIGINT)
    except KeyboardInterrupt:
        print("eqv: interrupted", file=sys.stderr)
        return 130
    except OutputError as exc:
        print(f"eqv: {exc}", file=sys.stderr)
        return 1
    except (ConvergenceError, SimulationError) as exc:  # a computation failed (partial results were written)
        print(f"eqv: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except (ValueError, TypeError, FileNotFoundError) as exc:  # InputError and the like: the user can fix it
        print(f"eqv: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug: one line, the traceback only when asked for
        if os.environ.get("EQV_DEBUG"):
            raise
        print(f"eqv: internal error: {type(exc).__name__}: {exc} (set EQV_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
