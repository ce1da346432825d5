"""Faults of run directories and of what reads them (issue 26, classes 1 and 5).

A run that does not complete (memory, a full disk, ``ulimit -f``, a signal) never replaces a complete
one: it is kept beside it as ``DIR/NAME.STATUS-RUNID``. A sweep directory is recognised by its own
``sweep.json`` before anything is written. ``eqv report`` trusts nothing it did not check: every file
against the SHA-256 of the run's ``manifest.json``, ``run_id`` across files, names escaped, one
unreadable run never aborting the report; ``eqv compare`` and ``eqv view`` refuse bad input with exit 2.

Runs are ``mrp-tumble`` with a short ``t_final`` (a few wall seconds); the interrupted run is
``mrp-saturated`` with a long one, signalled once its simulation loop runs.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eqv.lab import manifest
from eqv.lab.report import write_report
from eqv.lab.rundir import OutputError
from eqv.lab.runner import run_study

CLI = [sys.executable, "-m", "eqv.lab.cli"]
SHORT = ["--set", "t_final=5", "--no-progress", "--no-figures"]


def _cli(*args: str, timeout: float = 180, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, **kw)  # type: ignore[call-overload]


def _results(d: Path) -> dict:
    return json.loads((d / "results.json").read_text())


def _complete_run(out: Path, *extra: str, study: str = "mrp-tumble") -> dict:
    """A complete run of ``study`` into ``out`` (with its recording); returns its results.json."""
    done = _cli("run", study, "--out", str(out), *SHORT, *extra)
    assert done.returncode in (0, 1), done.stderr  # 1: a claim not evaluable over 5 s; the run is complete
    res = _results(out / study)
    assert res["status"] == "complete" and manifest.holds_whole_run(out / study)
    return res


def _intact(d: Path, res: dict) -> None:
    """``d`` still holds the complete run ``res``: same results.json, every file as committed."""
    assert _results(d) == res
    v = manifest.verify(d, res)
    assert v.manifest and v.trusted, v.problems
    assert str(np.load(d / "trajectory.npz")["run_id"]) == res["run_id"]


def _attempts(out: Path, status: str, study: str = "mrp-tumble") -> list[Path]:
    return sorted(out.glob(f"{study}.{status}-*"))


def _no_temporaries(out: Path) -> None:
    assert not list(out.glob(".*.tmp-*")) and not list(out.glob(".*.old"))


def _with_run(monkeypatch: pytest.MonkeyPatch, run) -> None:
    """``eqv.lab.runner`` sees mrp-tumble with ``run`` as its run function."""
    from eqv.lab import runner
    from eqv.lab.studies import get

    study = dataclasses.replace(get("mrp-tumble"), run=run)
    monkeypatch.setattr(runner, "get", lambda name: study)


# ----------------------------------------------------------------------------- class 1: never replaced
def test_a_memory_error_late_in_a_run_keeps_the_complete_run(tmp_path, monkeypatch, capsys):
    """A MemoryError (as a run too long for memory raises) after a complete run: the complete run stays,
    the failed attempt is kept beside it with its results.json and manifest, named as such."""
    res = _complete_run(tmp_path)

    def out_of_memory(params, ctx):
        raise MemoryError("Unable to allocate 72.8 TiB for an array with shape (10000000000001,)")

    _with_run(monkeypatch, out_of_memory)
    with pytest.raises(MemoryError):
        run_study("mrp-tumble", tmp_path, rerun="none", progress=False, figures=False)
    _intact(tmp_path / "mrp-tumble", res)
    (kept,) = _attempts(tmp_path, "failed")
    failed = _results(kept)
    assert failed["status"] == "failed" and failed["error"].startswith("MemoryError: Unable to allocate 72.8 TiB")
    assert manifest.verify(kept, failed).trusted and not manifest.holds_whole_run(kept)
    out = capsys.readouterr().out
    assert f"it is kept in {kept}, and {tmp_path / 'mrp-tumble'} still holds the complete run {res['run_id']}" in out
    _no_temporaries(tmp_path)


def test_eqv_run_with_a_huge_t_final_never_replaces_the_complete_run(tmp_path):
    """The CLI case of the issue: refused up front or failed late, the complete run is untouched."""
    res = _complete_run(tmp_path)
    out = _cli("run", "mrp-tumble", "--out", str(tmp_path), "--set", "t_final=1e12", "--no-progress", "--no-figures")
    assert out.returncode in (1, 2) and "Traceback" not in out.stderr
    _intact(tmp_path / "mrp-tumble", res)
    for kept in _attempts(tmp_path, "failed"):  # a failure late in the run is kept beside, named as such
        assert _results(kept)["status"] == "failed"
    _no_temporaries(tmp_path)


def _limit_file_size(nbytes: int):
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, resource.RLIM_INFINITY))


def test_ulimit_f_keeps_the_complete_run_and_the_incomplete_one_beside(tmp_path):
    """``ulimit -f`` below the recording's size (~225 kB): Rerun's file writer stops (EFBIG). The run ends
    (no hang on the stopped writer), exits 1 naming the recording, and is kept beside the complete run."""
    res = _complete_run(tmp_path)
    t0 = time.time()
    out = _cli("run", "mrp-tumble", "--out", str(tmp_path), *SHORT, timeout=240, preexec_fn=_limit_file_size(100_000))
    assert time.time() - t0 < 120
    assert out.returncode == 1, out.stderr
    assert "Traceback" not in out.stderr and "internal error" not in out.stderr
    _intact(tmp_path / "mrp-tumble", res)
    (kept,) = _attempts(tmp_path, "incomplete")
    new = _results(kept)
    assert new["status"] == "complete" and new["write_errors"]
    assert new["write_errors"][0].startswith(f"cannot write {tmp_path / 'mrp-tumble' / 'recording.rrd'}: ")
    assert f"the run is kept in {kept}, {tmp_path / 'mrp-tumble'} is unchanged" in out.stderr
    assert not manifest.holds_whole_run(kept) and manifest.verify(kept, new).trusted
    _no_temporaries(tmp_path)
    shutil.rmtree(tmp_path / "mrp-tumble")  # no complete run now: the report shows the kept one as incomplete
    kept.rename(tmp_path / "mrp-tumble")
    assert "(**INCOMPLETE**: a file was not written) |" in _studies_row(
        write_report(tmp_path)[0].read_text(), "mrp-tumble"
    )


def _sink(tmp_path: Path, flush) -> object:
    """A file RerunSink whose stream's flush is ``flush(timeout_sec)`` and whose disconnect must not be
    called (it would wait forever for a stopped writer)."""
    from viz.rerun_sink import RerunSink

    sink = RerunSink(tmp_path / "recording.rrd", study="s")
    sink.rec.flush = flush  # type: ignore[method-assign]

    def never(*a, **k):
        raise AssertionError("disconnect called on a recording whose writer stopped")

    sink.rec.disconnect = never  # type: ignore[method-assign]
    return sink


def test_a_flush_that_makes_no_progress_abandons_the_recording_without_blocking(tmp_path):
    """Rerun's flush on a writer that stopped mid-command times out (it would wait forever without a
    timeout): the recording is abandoned, never flushed or closed again, and finish raises."""
    from viz import rerun_sink

    calls: list[float] = []

    def stalled(*, timeout_sec=None):
        calls.append(timeout_sec)
        raise RuntimeError("Flush timed out - not all log messages were sent")

    sink = _sink(tmp_path, stalled)
    sink.close()
    assert calls == [rerun_sink.FLUSH_STALL] and sink.error.startswith("Rerun's file writer stopped (Flush timed out")
    sink.close()  # abandoned: no second flush
    assert len(calls) == 1
    with pytest.raises(rerun_sink.RecordingError) as info:
        sink.finish()
    assert info.value.filename == str(tmp_path / "recording.rrd") and "file writer stopped" in info.value.strerror
    assert isinstance(sink.rec, rerun_sink._Abandoned) and sink.rec in rerun_sink._ABANDONED


def test_a_slow_flush_that_still_writes_is_waited_for(tmp_path):
    grow = tmp_path / "recording.rrd"
    state = {"n": 0}

    def slow(*, timeout_sec=None):
        state["n"] += 1
        if state["n"] < 3:  # timed out, but the file grew meanwhile
            with open(grow, "ab") as f:
                f.write(b"x" * 1000)
            raise RuntimeError("Flush timed out - not all log messages were sent")

    sink = _sink(tmp_path, slow)
    sink.close()
    assert state["n"] == 3 and sink.error is None
    del sink.rec.flush, sink.rec.disconnect  # the stream's own again (the file has our bytes: not finished)
    sink.rec.disconnect()


def test_a_trajectory_that_cannot_be_written_does_not_replace_the_complete_run(tmp_path, monkeypatch):
    from eqv.lab import runner

    res = _complete_run(tmp_path)

    def full(path, arrays):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runner, "write_npz", full)
    with pytest.raises(OutputError, match="a file could not be written; the run is kept in"):
        run_study(
            "mrp-tumble", tmp_path, overrides=["t_final=5"], rerun="none", progress=False, figures=False, echo=print
        )
    _intact(tmp_path / "mrp-tumble", res)
    (kept,) = _attempts(tmp_path, "incomplete")
    assert _results(kept)["write_errors"] == [
        f"cannot write {tmp_path / 'mrp-tumble' / 'trajectory.npz'}: no space left on the device"
    ]


def test_an_interrupted_run_is_kept_beside_the_complete_run(tmp_path):
    res = _complete_run(tmp_path, study="mrp-saturated")
    proc = subprocess.Popen(
        [*CLI, "run", "mrp-saturated", "--out", str(tmp_path), "--no-progress", "--no-figures", "--no-rerun"]
        + ["--set", "t_final=4000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.time()
    while not any(p.is_dir() for p in tmp_path.glob(".mrp-saturated.tmp-*")) and time.time() - t0 < 60:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    time.sleep(3.0)  # inside the simulation loop
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    _intact(tmp_path / "mrp-saturated", res)
    (kept,) = _attempts(tmp_path, "interrupted", study="mrp-saturated")
    part = _results(kept)
    assert part["status"] == "interrupted" and 0 < part["t_reached"] < 4000
    assert str(np.load(kept / "trajectory.partial.npz")["run_id"]) == part["run_id"]
    _no_temporaries(tmp_path)


def test_a_failed_run_without_a_complete_one_takes_the_directory(tmp_path, monkeypatch):
    """Where there was no complete run, the failed one is committed in place, marked as such."""

    def fails(params, ctx):
        raise MemoryError("too big")

    _with_run(monkeypatch, fails)
    with pytest.raises(MemoryError):
        run_study("mrp-tumble", tmp_path, rerun="none", progress=False, figures=False, echo=lambda *a: None)
    res = _results(tmp_path / "mrp-tumble")
    assert res["status"] == "failed" and not _attempts(tmp_path, "failed")
    v = manifest.verify(tmp_path / "mrp-tumble", res)
    assert v.manifest and v.trusted and not manifest.holds_whole_run(tmp_path / "mrp-tumble")


def test_a_symlinked_run_directory_is_refused_and_stale_links_are_removed(tmp_path):
    out = tmp_path / "runs"
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "keep.txt").write_text("mine")
    out.mkdir()
    (out / "mrp-tumble").symlink_to(target)
    refused = _cli("run", "mrp-tumble", "--out", str(out), *SHORT, "--no-rerun")
    assert refused.returncode == 2
    assert refused.stderr.strip() == (
        f"eqv: error: {out / 'mrp-tumble'} is a symbolic link (to {target}); eqv run replaces DIR/NAME as a "
        "whole: remove the link, or set --out to the directory that holds its target"
    )
    assert (out / "mrp-tumble").is_symlink() and (target / "keep.txt").read_text() == "mine"
    _no_temporaries(out)
    # a temporary left as a link (by the old swap) is removed, never what it points to
    (out / "mrp-tumble").unlink()
    (out / ".mrp-tumble.tmp-20260101T000000-deadbeef").symlink_to(target)
    _complete_run(out, "--no-rerun")
    _no_temporaries(out)
    assert (target / "keep.txt").read_text() == "mine"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("mode", ["--spawn", "--connect"])
def test_the_recording_fallback_names_the_committed_path(tmp_path, mode):
    args = [mode] if mode == "--spawn" else [mode, f"rerun+http://127.0.0.1:{_free_port()}/relay"]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = _cli("run", "mrp-tumble", "--out", str(tmp_path), *SHORT, *args, env=env)
    assert out.returncode in (0, 1), out.stderr
    rrd = tmp_path / "mrp-tumble" / "recording.rrd"
    assert f"writing {rrd} instead" in out.stderr and ".tmp-" not in out.stderr
    assert rrd.is_file() and f"recording: {rrd}" in out.stdout


def test_a_sweep_into_a_directory_with_a_table_but_no_sweep_json_is_refused(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    d = tmp_path / "sw"
    d.mkdir()
    pq.write_table(pa.table({"run_id": list(range(40)), "status": ["ok"] * 40}), d / "runs.parquet")
    before = (d / "runs.parquet").read_bytes()
    out = _cli("sweep", "mrp-tumble", "--out", str(d), "--grid", "K=[5, 6]", "--set", "t_final=2", "--no-progress")
    assert out.returncode == 2
    assert out.stderr.strip() == (
        f"eqv: error: {str(d)!r} holds runs.parquet but no sweep.json: not a sweep this command can write into "
        "(its manifest is missing); choose another --out"
    )
    assert (d / "runs.parquet").read_bytes() == before
    assert sorted(p.name for p in d.iterdir()) == ["runs.parquet"]  # nothing written, not even the lock


# ----------------------------------------------------------------------------- class 5: the report checks
@pytest.fixture(scope="module")
def committed(tmp_path_factory) -> tuple[Path, dict]:
    """A complete mrp-tumble run with its recording and manifest, copied by each test that alters it."""
    out = tmp_path_factory.mktemp("committed")
    return out, _complete_run(out)


def _copy(committed: tuple[Path, dict], to: Path) -> Path:
    shutil.copytree(committed[0] / "mrp-tumble", to / "mrp-tumble")
    return to / "mrp-tumble"


def _studies_row(text: str, study: str) -> str:
    (row,) = [line for line in text.splitlines() if line.startswith(f"| [{study}](")]
    return row


def test_report_of_an_edited_results_json_and_a_deleted_trajectory_shows_no_pass(tmp_path, committed):
    d = _copy(committed, tmp_path)
    res = _results(d)
    for c in res["checks"]:  # every check "passed"
        c.update(passed=True, status=c.get("expected", c["status"]))
    (d / "results.json").write_text(json.dumps(res))
    (d / "trajectory.npz").unlink()
    path, problems = write_report(tmp_path)
    assert problems == [
        "mrp-tumble: results.json differs from the file committed (its SHA-256 in manifest.json): changed after the run",
        "mrp-tumble: trajectory.npz is missing (listed in manifest.json)",
    ]
    text = path.read_text()
    row = _studies_row(text, "mrp-tumble")
    assert "**FILES CHANGED**" in row and "PASS" not in row and "/4 |" not in row
    assert "| PASS |" not in text and "[claim reproduced]" not in text and "| reproduced |" not in text
    assert "![fig" not in text and "**Recording**" not in text
    cli = _cli("report", str(tmp_path), timeout=60)
    assert cli.returncode == 1 and "eqv: mrp-tumble: trajectory.npz is missing" in cli.stderr


def test_report_notices_a_trajectory_of_another_run(tmp_path, committed):
    """Another run's trajectory.npz put in place: named by run_id, with a manifest (where its hash
    differs too) and in a directory without one (written before manifests)."""
    d = _copy(committed, tmp_path)
    other = dict(np.load(d / "trajectory.npz"))
    other["run_id"] = np.array("20250101T000000-00000000")
    np.savez_compressed(d / "trajectory.npz", **other)
    mismatch = "mrp-tumble: trajectory.npz has run_id '20250101T000000-00000000', results.json"
    _, problems = write_report(tmp_path)
    assert any(p.startswith(mismatch) for p in problems)
    assert any("trajectory.npz differs from the file committed" in p for p in problems)
    (d / "manifest.json").unlink()
    res = _results(d)
    del res["manifest"]  # as an old runner wrote it
    (d / "results.json").write_text(json.dumps(res))
    _, problems = write_report(tmp_path)
    assert [p for p in problems if p.startswith(mismatch)] and len(problems) == 1


def test_report_flags_a_deleted_manifest_and_marks_old_runs_unverified(tmp_path, committed):
    d = _copy(committed, tmp_path)
    (d / "manifest.json").unlink()
    _, problems = write_report(tmp_path)
    assert problems == ["mrp-tumble: manifest.json is missing (results.json says the run wrote one)"]
    res = _results(d)
    del res["manifest"]  # a directory written before manifests existed
    (d / "results.json").write_text(json.dumps(res))
    path, problems = write_report(tmp_path)
    assert problems == []
    row = _studies_row(path.read_text(), "mrp-tumble")
    assert row.endswith("| unverified (no manifest) |") and "FILES CHANGED" not in row


def test_report_verifies_an_intact_run_and_ignores_files_added_later(tmp_path, committed):
    d = _copy(committed, tmp_path)
    (d / "fig9_9.png").write_bytes(b"not from the run")
    path, problems = write_report(tmp_path)
    assert problems == []
    text = path.read_text()
    assert _studies_row(text, "mrp-tumble").endswith("| verified |")
    assert "fig9_9" not in text.replace("(added after the run, not shown): fig9_9.png", "")
    assert "**Recording**: [mrp-tumble/recording.rrd](mrp-tumble/recording.rrd)" in text


def test_report_skips_a_killed_writers_temporary_and_lists_the_kept_attempts(tmp_path, committed):
    d = _copy(committed, tmp_path)
    shutil.copytree(d, tmp_path / ".mrp-tumble.tmp-20260101T000000-deadbeef")  # a writer killed mid-run
    kept = tmp_path / "mrp-tumble.failed-20260101T000001-cafef00d"
    kept.mkdir()
    (kept / "results.json").write_text(
        json.dumps({"study": "mrp-tumble", "checks": [], "status": "failed", "error": "MemoryError: 72.8 TiB"})
    )
    path, problems = write_report(tmp_path)
    text = path.read_text()
    assert problems == [] and text.count("| [mrp-tumble](") == 1 and text.count("\n## mrp-tumble") == 1
    assert ".tmp-" not in text
    assert (
        "- [mrp-tumble.failed-20260101T000001-cafef00d](mrp-tumble.failed-20260101T000001-cafef00d/) "
        "(failed: MemoryError: 72.8 TiB)"
    ) in text


def _fake(d: Path, study: object) -> None:
    d.mkdir()
    (d / "results.json").write_text(
        json.dumps({"study": study, "dissertation_ref": "9.9", "checks": [{"name": "c", "passed": True}]})
    )


def test_report_escapes_names(tmp_path):
    _fake(tmp_path / "a", "evil\n# Injected heading\n[link](http://x) <b>")
    text = write_report(tmp_path)[0].read_text()
    assert "\n# Injected" not in text and "\n## evil # Injected" not in text
    assert "\n## evil \\# Injected heading \\[link\\]\\(http://x\\) \\<b\\>\n" in text
    assert "<b>" not in text and "](http://x)" not in text


def test_a_deeply_nested_results_json_does_not_abort_the_report(tmp_path):
    _fake(tmp_path / "healthy", "healthy")
    (tmp_path / "deep").mkdir()
    (tmp_path / "deep" / "results.json").write_text("[" * 100_000 + "]" * 100_000)
    path, problems = write_report(tmp_path)
    assert problems == ["deep/results.json could not be read: nested too deeply to be a study's results"]
    assert "| [healthy](#healthy) | 9.9 | 1/1 | PASS |" in path.read_text()
    cli = _cli("report", str(tmp_path), timeout=60)
    assert cli.returncode == 1 and "Traceback" not in cli.stderr and "internal error" not in cli.stderr


def test_compare_with_an_unknown_metric_exits_2_listing_the_metrics(tmp_path):
    d = tmp_path / "sw"
    sweep = _cli("sweep", "mrp-tumble", "--out", str(d), "--grid", "K=[5, 6]", "--set", "t_final=2", "--workers", "1")
    assert sweep.returncode == 0, sweep.stderr
    out = _cli("compare", str(d), "--metric", "zzz", "--metric", "max_abs", "--no-figures", timeout=60)
    assert out.returncode == 2 and not (d / "COMPARE.md").exists()
    line = out.stderr.strip()
    assert line.startswith("eqv: error: --metric zzz: no metric of the sweep starts with it; metrics: ")
    assert "max_abs_u" in line and len(line.splitlines()) == 1


def test_view_of_a_missing_file_exits_2(tmp_path):
    out = _cli("view", str(tmp_path / "missing.rrd"), timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == (
        f"eqv view: no recording at {tmp_path / 'missing.rrd'}: expected a .rrd file or a run directory holding "
        "recording.rrd"
    )
