"""Fault injection: runs interrupted by signals, killed mid-write, run twice into one directory, writes
that fail, and bad inputs. Each case ends with a clear one-line message and nothing lost or mixed.

Subprocess runs use ``mrp-saturated`` (800 s of simulated time, ~40 s of it per wall second here), so
a signal sent a second after the run starts always lands inside the simulation loop.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eqv import attitude, models
from eqv.errors import InputError
from eqv.lab import rundir
from eqv.lab.rundir import RunDirectory
from eqv.lab.runner import run_study

CLI = [sys.executable, "-m", "eqv.lab.cli"]


def _start(out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, "run", "mrp-saturated", "--out", str(out), "--no-progress", "--no-figures", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_simulation(out: Path, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
    """Until the run's temporary directory holds the live recording (the loop is running)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if list(out.glob(".mrp-saturated.tmp-*/recording.rrd")):
            time.sleep(1.0)
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError("the run did not start")


def _results(d: Path) -> dict:
    return json.loads((d / "results.json").read_text())


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_at_the_next_step_and_keeps_the_partial_run(tmp_path, sig, code):
    proc = _start(tmp_path)
    _wait_for_simulation(tmp_path, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert err.strip().splitlines()[-1].startswith(f"eqv: interrupted by {sig.name} at t = ")
    assert "Traceback" not in err
    d = tmp_path / "mrp-saturated"
    res = _results(d)
    assert res["status"] == "interrupted" and 0 < res["t_reached"] < 800
    part = np.load(d / "trajectory.partial.npz")
    assert str(part["run_id"]) == res["run_id"] and part["t"][-1] == pytest.approx(res["t_reached"])
    assert not (d / "trajectory.npz").exists()
    # the recording was closed properly: it has its footer (rerun 0.47's RrdReader.store(), the
    # LazyStore read from the footer's manifest, raises on a file without one) and its chunks
    import rerun_bindings
    from rerun.chunk import RrdReader

    assert rerun_bindings.check_for_rrd_footer(str(d / "recording.rrd"))
    store = RrdReader(str(d / "recording.rrd")).store()
    assert len(store) > 0 and "/world/mujoco/body" in store.schema().entity_paths()
    assert not list(tmp_path.glob(".mrp-saturated.tmp-*"))


def test_a_kill_at_any_moment_leaves_the_previous_or_the_new_run(tmp_path):
    """SIGKILL at several moments of runs over an earlier complete run: the directory always holds one
    whole run (results.json and trajectory.npz with the same run_id, status complete), never a mix."""
    out = tmp_path
    first = subprocess.run(
        [*CLI, "run", "mrp-tumble", "--out", str(out), "--no-progress", "--no-figures"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert first.returncode == 0, first.stderr
    d = out / "mrp-tumble"
    ids = {_results(d)["run_id"]}
    for delay in (0.5, 2.0, 3.5, 5.0):
        proc = subprocess.Popen(
            [*CLI, "run", "mrp-tumble", "--out", str(out), "--no-progress"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(delay)
        proc.kill()
        proc.wait()
        res = _results(d)
        assert res["status"] == "complete"
        assert str(np.load(d / "trajectory.npz")["run_id"]) == res["run_id"]
        ids.add(res["run_id"])
        names = {p.name for p in d.iterdir()}
        assert names <= {"results.json", "trajectory.npz", "recording.rrd", "fig2_5.png", "manifest.json"}
    # the next writer cleans up what the killed ones left
    again = subprocess.run(
        [*CLI, "run", "mrp-tumble", "--out", str(out), "--no-progress", "--no-figures", "--no-rerun"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr
    assert not list(out.glob(".mrp-tumble.tmp-*")) and not (out / ".mrp-tumble.old").exists()
    assert {p.name for p in d.iterdir()} == {
        "results.json",
        "trajectory.npz",
        "manifest.json",
    }  # no stale figure or recording


def test_second_writer_stops_at_once_naming_the_holder(tmp_path):
    # (a first run long enough to outlast the second command's start on a slow machine: it is stopped)
    proc = _start(tmp_path, "--set", "t_final=8000")
    _wait_for_simulation(tmp_path, proc)
    second = subprocess.run(
        [*CLI, "run", "mrp-saturated", "--out", str(tmp_path), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    assert second.returncode == 2
    assert f'"pid": {proc.pid}' in second.stderr and "being written by" in second.stderr
    assert len(second.stderr.strip().splitlines()) == 1


def test_crash_between_the_two_renames_is_recovered(tmp_path, monkeypatch):
    """Without renameat2 the swap is two renames; a crash between them is undone by the next writer."""
    monkeypatch.setattr(rundir, "_exchange", lambda a, b: False)
    with RunDirectory(tmp_path, "s") as rd:
        (rd.path / "results.json").write_text("old")
        rd.commit()
    real_rename = os.rename
    calls = []

    def crash_second(a, b):
        calls.append((a, b))
        if len(calls) == 2:
            raise KeyboardInterrupt  # the process dies after parking the old run
        real_rename(a, b)

    monkeypatch.setattr(rundir.os, "rename", crash_second)
    with pytest.raises(KeyboardInterrupt):
        with RunDirectory(tmp_path, "s") as rd:
            (rd.path / "results.json").write_text("new")
            rd.commit()
    monkeypatch.setattr(rundir.os, "rename", real_rename)
    assert not (tmp_path / "s").exists() and (tmp_path / ".s.old").exists()
    with RunDirectory(tmp_path, "s") as rd:  # the next writer restores the parked run first
        assert (tmp_path / "s" / "results.json").read_text() == "old"
    assert not list(tmp_path.glob(".s.tmp-*"))


def test_exchange_replaces_atomically(tmp_path):
    with RunDirectory(tmp_path, "s") as rd:
        (rd.path / "a").write_text("1")
        rd.commit()
    with RunDirectory(tmp_path, "s") as rd:
        (rd.path / "b").write_text("2")
        rd.commit()
    assert [p.name for p in (tmp_path / "s").iterdir()] == ["b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".s.lock", "s"]


def test_write_failures_are_reported_not_fatal(tmp_path, monkeypatch, capsys):
    from eqv.lab import runner

    def full(path, arrays):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(runner, "write_npz", full)
    ok = run_study("eqv-rigid-body", tmp_path, rerun="none", progress=False, figures=False, echo=print)
    res = _results(tmp_path / "eqv-rigid-body")
    assert res["status"] == "complete" and res["metrics"]
    assert res["write_errors"] == [
        f"cannot write {tmp_path / 'eqv-rigid-body' / 'trajectory.npz'}: no space left on the device"
    ]
    assert "no space left" in capsys.readouterr().out
    assert isinstance(ok, bool)


def test_unwritable_outputs_get_one_line(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    out = subprocess.run(
        [*CLI, "run", "eqv-rigid-body", "--out", str(f), "--no-progress"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().startswith("eqv: error: cannot write") and len(out.stderr.strip().splitlines()) == 1


def test_results_json_that_cannot_be_written_is_one_line(tmp_path, monkeypatch):
    from eqv.lab import runner

    def refuse(path, text):
        raise rundir.OutputError(f"cannot write {path}: the file system is read-only")

    monkeypatch.setattr(runner, "write_text_atomic", refuse)
    with pytest.raises(rundir.OutputError, match="read-only"):
        run_study("eqv-rigid-body", tmp_path, rerun="none", progress=False, figures=False, echo=lambda *a: None)
    assert not (tmp_path / "eqv-rigid-body").exists()  # nothing half-written took the directory's place


def test_report_names_unreadable_results_and_exits_1(tmp_path):
    for name, text in (
        ("a", "{not json"),
        ("b", json.dumps({"study": "b", "checks": "oops"})),
        ("c", json.dumps({"study": "c", "checks": [], "rows": [1, 2]})),
    ):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(text)
    out = subprocess.run([*CLI, "report", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 3 and all(line.startswith("eqv: ") for line in lines)
    assert "'checks' must be a list" in out.stderr and "'rows' must be a list" in out.stderr


def test_library_bad_inputs_raise_clear_errors():
    with pytest.raises(InputError, match="anchor"):
        models.load("two_link", anchor=[float("nan"), 4.0])
    for dt in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="timestep"):
            models.load("two_link", timestep=dt)
    q = attitude.quat_from_mrp([1e200, 0.0, 0.0])
    assert np.all(np.isfinite(q)) and abs(abs(q[0]) - 1.0) < 1e-15  # 360 deg about x: the identity, long set
    q = attitude.quat_from_mrp(np.array([[3e155, -4e155, 0.0], [0.3, 0.0, 0.0]]))
    assert np.all(np.isfinite(q)) and np.allclose(np.linalg.norm(q, axis=1), 1.0)
