"""Run registered studies: parameters in, ``results.json`` + ``trajectory.npz`` (+ figures, recording) out."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eqv.errors import InputError, PartialRunError, RunInterrupted
from eqv.lab import manifest
from eqv.lab.flat import flat_arrays
from eqv.lab.format import fmt as _fmt
from eqv.lab.rundir import OutputError, RunDirectory, describe_os_error, write_text_atomic
from eqv.lab.schema import parse_overrides
from eqv.lab.studies.registry import Context, Study, StudyResult, get


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None  # JSON has no NaN/inf; None marks "not measured"
    return x


def table(result: StudyResult) -> str:
    """The side-by-side table: quantity | ours | dissertation | note, then the checks."""
    rows = [("quantity", "ours", "dissertation", "note")]
    rows += [(r.quantity, _fmt(r.ours), _fmt(r.dissertation), r.note) for r in result.rows]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for c in result.checks:
        lines.append(f"[{check_tag(c)}] {c.name}: {c.detail}")
        if c.kind == "claim" and c.why:
            lines.append(f"      expected {c.expected}: {c.why}")
    return "\n".join(lines)


def check_tag(c: Any) -> str:
    """Console tag of a verification (PASS / FAIL), a claim (its status; CHANGED when unexpected) or a
    limit (within / exceeded)."""
    if c.kind == "verification":
        return "PASS" if c.passed else "FAIL"
    if c.kind == "limit":
        return f"limit {c.status}"
    if c.ok:
        return f"claim {c.status}"
    return f"CHANGED: claim {c.status}, expected {c.expected}"


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write numeric arrays (and string ids) to a compressed ``.npz``; object arrays are refused."""
    clean = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype == object:
            raise InputError(f"trajectory signal {k!r} is not a numeric array")
        clean[k] = a
    np.savez_compressed(path, **clean)  # type: ignore[arg-type]  # numpy's stub types **kwds as allow_pickle


#: ``results.json`` ``status`` values.
STATUSES = ("complete", "interrupted", "failed")


def _document(header: dict[str, Any], **fields: Any) -> str:
    return json.dumps(_jsonable({**header, **fields}), indent=2)


def run_study(
    name: str,
    out_dir: Path,
    *,
    overrides: Sequence[str] = (),
    rerun: str = "file",
    url: str | None = None,
    progress: bool = True,
    figures: bool = True,
    echo: Any = print,
) -> bool:
    """Run one study into ``out_dir/name`` under the run-directory contract.

    Returns True when every verification passed and every claim has the status the study expects.

    The run is written into a temporary sibling and committed when its files are written
    (:class:`eqv.lab.rundir.RunDirectory`), its last file ``manifest.json`` listing every file with
    its SHA-256 (:mod:`eqv.lab.manifest`); ``results.json``, the manifest and the trajectory carry
    the same ``run_id``. A run that fails or is interrupted part-way keeps what it computed: the
    partial trajectory (``trajectory.partial.npz``) and ``results.json`` with ``status``
    ``failed`` / ``interrupted``, the error and the time reached; then the exception propagates.
    Write failures of the trajectory, a figure or the recording are reported in ``results.json``
    (``write_errors``). A run that does not complete (failed, interrupted, or with a write failure)
    never replaces a complete run: it is kept beside it as ``out_dir/NAME.STATUS-RUNID``, with one
    line saying so (and, for a write failure, :class:`~eqv.lab.rundir.OutputError` once the table
    is printed); where there was no complete run it takes ``out_dir/name``.
    A bad parameter (:class:`~eqv.errors.InputError`) leaves the previous run untouched; a
    ``results.json`` or manifest that cannot be written raises :class:`~eqv.lab.rundir.OutputError`
    and leaves it untouched too.
    """
    study = get(name)
    params = parse_overrides(study, overrides)
    study.check_params(params)  # metrics defined for these parameters, or a clear error before anything runs
    final = Path(out_dir) / name
    with RunDirectory(Path(out_dir), name) as rd:
        run = _Run(name, study, params, rd, echo, progress=progress)
        run.open_recording(rerun, url)
        result = run.compute()
        wall = time.perf_counter() - run.t0
        run.write_complete(result, wall, figures)
        where = run.commit("complete")
    for e in run.write_errors:
        echo(f"eqv: {e}")
    passed = _print_summary(name, study, result, wall, echo)
    if where != final:
        raise OutputError(f"{name}: a file could not be written; the run is kept in {where}, {final} is unchanged")
    return passed


class _Run:
    """The steps of one :func:`run_study` inside its open :class:`~eqv.lab.rundir.RunDirectory`.

    ``out`` is the temporary directory being written, ``final`` the directory a complete run takes;
    ``write_errors`` collects the files that could not be written (reported in ``results.json``).
    """

    def __init__(
        self, name: str, study: Study, params: dict[str, Any], rd: RunDirectory, echo: Any, *, progress: bool
    ) -> None:
        self.name, self.study, self.params, self.rd, self.echo = name, study, params, rd, echo
        self.out = rd.path
        self.final = rd.final  # == out_dir/name
        self.ctx = Context(out_dir=self.out, progress=progress)
        self.finish: Any = None
        self.header = {
            "study": study.name,
            "dissertation_ref": study.ref,
            "summary": study.summary,
            "params": params,
            "run_id": rd.run_id,
            "manifest": manifest.NAME,  # a reader flags this run if the file is missing
        }
        self.t0 = time.perf_counter()
        self.write_errors: list[str] = []

    def open_recording(self, rerun: str, url: str | None) -> None:
        """Give the study's context the Rerun recording (none when ``rerun == "none"``)."""
        if rerun == "none":
            return
        try:
            from viz.rerun_sink import make_sink_factory
        except ImportError as exc:  # pragma: no cover - rerun-sdk is a dependency
            self.echo(f"note: Rerun recording skipped ({exc})")
        else:
            self.ctx.sink_factory, self.finish = make_sink_factory(
                self.out, self.name, mode=rerun, url=url, figures=self.study.figures, final_dir=self.final
            )

    def close_recording(self, trajectory: dict[str, np.ndarray] | None) -> None:
        """Finish the recording (a write failure is recorded, not raised)."""
        if self.finish is not None:
            try:
                self.finish(trajectory)
            except OSError as err:  # the recording could not be written whole (viz.rerun_sink.RecordingError)
                self.write_errors.append(describe_os_error(err, self.final / "recording.rrd"))

    def commit(self, status: str) -> Path:
        """Write the manifest and commit: in place, or beside the complete run for a run not whole."""
        whole = status == "complete" and not self.write_errors
        previous = _run_id(self.final)
        try:
            manifest.write(self.out, run_id=self.rd.run_id, status=status, whole=whole)
        except OSError as err:
            raise OutputError(describe_os_error(err, self.final / manifest.NAME)) from None
        label = "incomplete" if status == "complete" else status  # complete, but a file was not written
        where = self.rd.commit(whole=whole, status=label)
        if self.rd.kept_beside:
            self.echo(
                f"eqv: this run did not complete ({label}); it is kept in {where}, "
                f"and {self.final} still holds the complete run {previous}"
            )
        if (where / "recording.rrd").is_file():
            self.echo(f"recording: {where / 'recording.rrd'}")
        return where

    def keep_partial(self, exc: BaseException, status: str, partial: Any) -> None:
        """Write and commit what a failed or interrupted run computed (partial trajectory, ``results.json``)."""
        self.close_recording(None)
        t_reached = None
        if partial is not None and len(partial.t):
            t_reached = float(partial.t[-1])
            try:
                write_npz(self.out / "trajectory.partial.npz", {**partial.arrays(), "run_id": np.array(self.rd.run_id)})
            except OSError as err:
                self.write_errors.append(describe_os_error(err, self.final / "trajectory.partial.npz"))
        write_text_atomic(
            self.out / "results.json",
            _document(
                self.header,
                status=status,
                error=f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__,
                t_reached=t_reached,
                metrics={},
                reference={},
                checks=[],
                write_errors=self.write_errors,
                wall_time_s=time.perf_counter() - self.t0,
            ),
        )
        self.commit(status)

    def compute(self) -> StudyResult:
        """Run the study; on failure or interruption keep the partial run, then re-raise."""
        self.t0 = time.perf_counter()
        try:
            return self.study.run(self.params, self.ctx)
        except RunInterrupted as exc:
            self.keep_partial(exc, "interrupted", _one_run(exc))
            raise
        except PartialRunError as exc:
            self.keep_partial(exc, "failed", _one_run(exc))
            raise
        except InputError:
            self.close_recording(None)
            raise  # nothing ran that is worth keeping; the previous run stays
        except KeyboardInterrupt as exc:
            self.keep_partial(exc, "interrupted", None)
            raise
        except Exception as exc:  # e.g. a solver that did not converge, or memory
            self.keep_partial(exc, "failed", None)
            raise

    def write_complete(self, result: StudyResult, wall: float, figures: bool) -> None:
        """Write a complete run's recording, trajectory, figures and ``results.json``."""
        flat = flat_arrays(result.runs, result.main)  # the runs under their flat names
        self.close_recording(flat)  # also logs the study's signals that no simulation run streamed
        try:
            write_npz(self.out / "trajectory.npz", {**flat, "run_id": np.array(self.rd.run_id)})
        except OSError as err:
            self.write_errors.append(describe_os_error(err, self.final / "trajectory.npz"))
        fig_paths = self.write_figures(result) if figures and self.study.figures else []
        doc = _document(
            self.header,
            status="complete",
            metrics=result.metrics,
            reference=result.reference,
            checks=[c.as_dict() for c in result.checks],
            verdict={
                "verifications_failed": [c.name for c in result.checks if c.kind == "verification" and not c.passed],
                "claims_changed": [c.name for c in result.checks if c.kind == "claim" and not c.ok],
            },
            rows=[
                {"quantity": r.quantity, "ours": r.ours, "dissertation": r.dissertation, "note": r.note}
                for r in result.rows
            ],
            figures=fig_paths,
            write_errors=self.write_errors,
            wall_time_s=wall,
        )
        write_text_atomic(self.out / "results.json", doc)

    def write_figures(self, result: StudyResult) -> list[str]:
        """The study's figures (file names); write failures go to ``write_errors``."""
        from viz import figures as figs

        if not figs.available():
            self.echo("note: figures need matplotlib: pip install 'eqv-testbed[plots]'")
            return []
        made, errs = figs.make_figures(self.study.figures, result.runs, self.out, study=self.name)
        self.write_errors += errs
        return [p.name for p in made]


def _print_summary(name: str, study: Study, result: StudyResult, wall: float, echo: Any) -> bool:
    """Print the verdict line and the table; True when every check is as expected."""
    passed = all(c.ok for c in result.checks)
    n_claims = sum(c.kind == "claim" for c in result.checks)
    failed = sum(c.kind == "verification" and not c.passed for c in result.checks)
    changed = sum(c.kind == "claim" and not c.ok for c in result.checks)
    verdict = (
        "every verification passed, every claim as expected"
        if passed
        else f"{failed} verification(s) FAILED, {changed} claim(s) CHANGED"
    )
    echo(f"\n== {name} ({study.ref}) - {wall:.1f} s - {verdict} ({n_claims} claims)")
    echo(table(result))
    return passed


def _run_id(run_dir: Path) -> str:
    """The ``run_id`` in ``run_dir/results.json``, for messages ("?" when unreadable)."""
    try:
        doc = json.loads((run_dir / "results.json").read_text())
        return str(doc["run_id"])
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return "?"


def _one_run(exc: PartialRunError | RunInterrupted) -> Any:
    """The partial trajectory of a study's run; a batch of one (``simulate_batch`` raises with the list
    of its runs' partial trajectories) becomes that run's, in the exception too (its message reads it)."""
    if isinstance(exc.partial, list):
        exc.partial = exc.partial[0] if len(exc.partial) == 1 else None
    return exc.partial


def run_study_task(
    name: str, out_dir: str, overrides: Sequence[str], rerun: str, url: str | None, figures: bool
) -> dict[str, Any]:
    """:func:`run_study` in a worker process with its console output kept whole (for ``eqv run --workers``).

    Returns ``{"name", "ok", "output", "error", "exit"}``: ``exit`` is the code the CLI would give for
    an exception (1 failure, 2 bad input, 128 + signal for an interrupt), 0 when the study ran.
    """
    lines: list[str] = []
    out: dict[str, Any] = {"name": name, "ok": False, "output": "", "error": None, "exit": 0}
    try:
        out["ok"] = run_study(
            name,
            Path(out_dir),
            overrides=overrides,
            rerun=rerun,
            url=url,
            progress=False,
            figures=figures,
            echo=lambda *a: lines.append(" ".join(str(x) for x in a)),
        )
    except Exception as exc:
        message, code, _ = describe_failure(exc)
        out.update(error=message, exit=code)
    out["output"] = "\n".join(lines)
    return out


def describe_failure(exc: BaseException) -> tuple[str, int, bool]:
    """The one line, the exit code and whether it is a bug, for an exception that ended a command.

    Interrupts 128 + signal; a failed computation or write 1; bad input (an :class:`InputError`) 2;
    anything else, a ``ValueError`` from deep inside included, is a bug (exit 1, ``internal`` True). The CLI and the ``eqv run --workers`` tasks both use it.
    """
    import signal

    from eqv.errors import ConvergenceError, SimulationError

    if isinstance(exc, RunInterrupted) and exc.partial is None and str(exc):  # stopped before any run
        return str(exc), 128 + (exc.signum or signal.SIGINT), False
    if isinstance(exc, RunInterrupted):
        name = signal.Signals(exc.signum).name if exc.signum else "a stop request"
        t = exc.partial.t[-1] if exc.partial is not None and len(exc.partial.t) else 0.0
        return (
            f"interrupted by {name} at t = {t:.6g} s; partial results kept (status interrupted)",
            128 + (exc.signum or signal.SIGINT),
            False,
        )
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted", 130, False
    if isinstance(exc, OutputError):
        return str(exc), 1, False
    if isinstance(exc, (ConvergenceError, SimulationError)):  # a computation failed (partial results were written)
        return f"{type(exc).__name__}: {exc}", 1, False
    if isinstance(exc, InputError):  # the project's input errors: the user can fix them
        return f"error: {exc}", 2, False
    return f"internal error: {type(exc).__name__}: {exc}", 1, True
