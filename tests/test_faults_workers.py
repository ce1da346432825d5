"""Faults of worker processes: workers die with their parent however it dies, the parent's SIGINT /
SIGTERM reaches them (they stop at their next step and keep their partial data), and a directory lock
left held for a dead process never blocks the next writer while a live holder still refuses.

Subprocess runs use ``mrp-saturated`` and ``mrp-tumble`` with a long ``t_final`` (tens of wall
seconds), so a signal sent once the workers have run for a second lands inside their simulations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from eqv.errors import InputError
from eqv.lab import rundir
from eqv.lab.rundir import DirectoryLock

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

CLI = [sys.executable, "-m", "eqv.lab.cli"]
RUN = [*CLI, "run", "mrp-saturated", "mrp-tumble", "--workers", "2", "--no-progress", "--no-figures", "--no-rerun"]
LONG = ["--set", "t_final=4000"]  # ~1.5 min of wall time per study here: never over before the signal


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            st = _stat(int(d.name))
            if st is not None and int(st[1]) == pid:
                out.append(int(d.name))
    return out


def _workers(proc: subprocess.Popen[str], n: int = 2, timeout: float = 60.0) -> list[int]:
    """The parent's ``n`` worker processes, once they have run their tasks for a second."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        kids = _children(proc.pid)
        if len(kids) >= n:
            time.sleep(1.5)
            return kids
        assert proc.poll() is None, _end(proc)
        time.sleep(0.05)
    raise AssertionError("the workers did not start")


def _gone_within(pids: list[int], seconds: float) -> float:
    """Seconds until every pid is gone; fails (and kills them) after ``seconds``."""
    t0 = time.time()
    while time.time() - t0 < seconds:
        if not any(_alive(p) for p in pids):
            return time.time() - t0
        time.sleep(0.05)
    alive = [p for p in pids if _alive(p)]
    _kill(alive)
    raise AssertionError(f"workers {alive} still alive {seconds} s after their parent was signalled")


def _kill(pids: list[int]) -> None:
    for p in pids:
        if _alive(p):
            os.kill(p, signal.SIGKILL)


def _results(d: Path) -> dict:
    return json.loads((d / "results.json").read_text())


def _popen(cmd: list[str]) -> subprocess.Popen[str]:
    """The command with its output in files: pipes shared with orphaned workers would never close."""
    log = Path(os.environ.get("TMPDIR", "/tmp")) / f"eqv-{os.getpid()}-{time.monotonic_ns()}.err"
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=open(log, "w"), text=True)
    proc.log = log  # type: ignore[attr-defined]
    return proc


def _end(proc: subprocess.Popen[str], timeout: float | None = None) -> str:
    """Wait for ``proc`` (TimeoutExpired after ``timeout``) and return its stderr."""
    proc.wait(timeout=timeout)
    log: Path = proc.log  # type: ignore[attr-defined]
    err = log.read_text()
    log.unlink(missing_ok=True)
    return err


def _kill_parent(proc: subprocess.Popen[str]) -> list[int]:
    """The parent's worker pids, then SIGKILL of the parent (reaped)."""
    try:
        return _workers(proc)
    finally:
        proc.kill()
        _end(proc)


def _signal_parent(proc: subprocess.Popen[str], sig: int, workers: list[int], what: str) -> str:
    """Send ``sig`` to the parent alone (as ``kill -INT PID`` does) and return its stderr once it has
    exited, which must be within 10 s; past 15 s everything is killed and the test fails with ``what``."""
    t0 = time.time()
    proc.send_signal(sig)
    try:
        err = _end(proc, timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        _end(proc)
        _kill(workers)
        raise AssertionError(f"{what}: the parent still ran 15 s after the signal") from None
    assert time.time() - t0 < 10
    return err


# ----------------------------------------------------------------------------- the parent dies
def test_sigkill_of_a_sweep_ends_its_workers_and_frees_the_lock(tmp_path, capfd):
    out = tmp_path / "sw"
    proc = _popen(
        [*CLI, "sweep", "mrp-tumble", "--out", str(out), "--workers", "2", "--grid", "K=[5, 6, 7, 8]", *LONG]
        + ["--no-progress"]
    )
    workers = _kill_parent(proc)
    _gone_within(workers, 5.0)
    lock = DirectoryLock(out / ".sweep.lock")
    lock.acquire(what=str(out))  # the kernel freed it: no orphan shares it, no take-over needed
    lock.release()
    assert "took over" not in capfd.readouterr().err


def test_sigkill_of_eqv_run_ends_its_workers_which_keep_their_partial_runs(tmp_path):
    proc = _popen([*RUN, "--out", str(tmp_path), *LONG])
    workers = _kill_parent(proc)
    _gone_within(workers, 5.0)
    for name in ("mrp-saturated", "mrp-tumble"):  # each orphan stopped its study at the next step
        res = _results(tmp_path / name)
        assert res["status"] == "interrupted" and 0 < res["t_reached"] < 4000
        assert (tmp_path / name / "trajectory.partial.npz").exists()
    assert not list(tmp_path.glob(".*.tmp-*"))


# ----------------------------------------------------------------------------- the parent is signalled
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_to_the_parent_of_eqv_run_stops_its_workers_at_their_next_step(tmp_path, sig, code):
    proc = _popen([*RUN, "--out", str(tmp_path), *LONG])
    workers = _workers(proc)
    err = _signal_parent(proc, sig, workers, f"{sig.name} was not forwarded")
    assert proc.returncode == code, err
    assert "Traceback" not in err
    for name in ("mrp-saturated", "mrp-tumble"):
        assert f"eqv: {name}: interrupted by {sig.name} at t = " in err
        res = _results(tmp_path / name)
        assert res["status"] == "interrupted" and 0 < res["t_reached"] < 4000
        assert (tmp_path / name / "trajectory.partial.npz").exists()
    _gone_within(workers, 2.0)


def test_sigint_to_a_sweep_stops_its_running_chunks_and_keeps_the_finished_runs(tmp_path):
    """Four short runs, then four long ones: SIGINT once the short ones are written stops the long
    ones at their next step (not after their ~1.5 min); the finished runs stay for --resume."""
    out = tmp_path / "sw"
    spec = tmp_path / "spec.json"
    rows = [{"K": 5 + i, "t_final": 2.0} for i in range(4)] + [{"K": 5 + i, "t_final": 4000.0} for i in range(4)]
    spec.write_text(json.dumps({"study": "mrp-tumble", "rows": rows, "chunk": 1}))
    proc = _popen([*CLI, "sweep", "--spec", str(spec), "--out", str(out), "--workers", "2", "--no-progress"])
    t0 = time.time()
    while len(list((out / "parts").glob("part-*.parquet"))) < 4 and time.time() - t0 < 60:
        assert proc.poll() is None, _end(proc)
        time.sleep(0.05)
    workers = _workers(proc)
    err = _signal_parent(proc, signal.SIGINT, workers, "the running chunks did not stop")
    assert proc.returncode == 130, err
    from eqv.lab import sweep

    assert sweep.read_table(out).column("run_id").to_pylist() == [0, 1, 2, 3]
    assert not (out / "runs.parquet").exists()
    _gone_within(workers, 2.0)


# ----------------------------------------------------------------------------- the directory lock
def _holder(lock_path: Path, info: dict | None) -> subprocess.Popen[str]:
    """A process that holds the flock of ``lock_path`` (as an orphan of a dead writer does) after writing
    ``info`` into it, or that acquires it as a :class:`DirectoryLock` (``info`` None)."""
    code = (
        "import fcntl, json, os, sys, time\n"
        "from pathlib import Path\n"
        f"p = Path({str(lock_path)!r}); info = json.loads({json.dumps(json.dumps(info))})\n"
        "if info is None:\n"
        "    from eqv.lab.rundir import DirectoryLock\n"
        "    DirectoryLock(p).acquire(what='x')\n"
        "else:\n"
        "    fd = os.open(p, os.O_RDWR | os.O_CREAT)\n"
        "    fcntl.flock(fd, fcntl.LOCK_EX)\n"
        "    os.ftruncate(fd, 0); os.write(fd, json.dumps(info).encode())\n"
        "print('held', flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _info(pid: int, **extra: object) -> dict:
    import socket

    return {"pid": pid, "host": socket.gethostname(), "started": "2026-12-24 00:00:00", "run_id": "", **extra}


def test_a_lock_held_for_a_dead_pid_is_taken_over_by_eqv_run(tmp_path):
    """The tester's case: the writer was killed, an orphan still holds the flock of its lock file."""
    dead = _dead_pid()
    orphan = _holder(tmp_path / ".mrp-tumble.lock", _info(dead))
    try:
        r = subprocess.run(
            [*CLI, "run", "mrp-tumble", "--out", str(tmp_path), "--set", "t_final=1", "--no-progress"]
            + ["--no-figures", "--no-rerun"],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        orphan.kill()
        orphan.communicate()
    assert r.returncode in (0, 1), r.stderr  # 1: a claim of the 300 s study changes at t_final = 1 s
    notes = [line for line in r.stderr.splitlines() if "took over" in line]
    assert notes == [
        f"eqv: note: took over the stale lock {tmp_path / '.mrp-tumble.lock'} of pid {dead} (no longer running)"
    ]
    assert _results(tmp_path / "mrp-tumble")["status"] == "complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".mrp-tumble.lock", "mrp-tumble"]


def test_a_lock_naming_a_reused_pid_is_taken_over(tmp_path, capfd):
    """The pid in the file is alive but started at another time than recorded: not the holder."""
    path = tmp_path / ".s.lock"
    orphan = _holder(path, _info(os.getpid(), start_ticks=rundir._proc_stat(os.getpid())[1] + 1))
    try:
        lock = DirectoryLock(path)
        lock.acquire(what="s")
        assert json.loads(path.read_text())["pid"] == os.getpid()
        lock.release()
    finally:
        orphan.kill()
        orphan.communicate()
    assert "(pid now belongs to another process)" in capfd.readouterr().err


def test_a_live_holder_refuses_naming_its_pid_and_the_command_to_check(tmp_path, capfd):
    path = tmp_path / ".s.lock"
    holder = _holder(path, None)
    try:
        with pytest.raises(InputError) as exc:
            DirectoryLock(path).acquire(what="s")
        assert json.loads(path.read_text())["pid"] == holder.pid  # untouched
    finally:
        holder.kill()
        holder.communicate()
    msg = str(exc.value)
    assert f'"pid": {holder.pid}' in msg and "being written by" in msg
    assert f"ps -o pid,lstart,args -p {holder.pid}" in msg and "\n" not in msg
    assert "took over" not in capfd.readouterr().err


def test_a_live_holder_of_an_old_lock_file_without_its_start_time_refuses(tmp_path):
    path = tmp_path / ".s.lock"
    holder = _holder(path, _info(os.getpid()))  # alive, and nothing to tell it from the holder
    try:
        with pytest.raises(InputError, match=f"ps -o pid,lstart,args -p {os.getpid()}"):
            DirectoryLock(path).acquire(what="s")
    finally:
        holder.kill()
        holder.communicate()


def test_concurrent_takers_of_a_stale_lock_one_wins(tmp_path):
    path = tmp_path / ".s.lock"
    orphan = _holder(path, _info(_dead_pid()))
    locks = [DirectoryLock(path) for _ in range(6)]
    errors: list[BaseException] = []
    start = threading.Barrier(len(locks))

    def take(lock: DirectoryLock) -> None:
        start.wait()
        try:
            lock.acquire(what="s")
        except InputError as exc:
            errors.append(exc)

    try:
        threads = [threading.Thread(target=take, args=(lk,)) for lk in locks]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
    finally:
        orphan.kill()
        orphan.communicate()
    winners = [lk for lk in locks if lk._fd is not None]
    assert len(winners) == 1 and len(errors) == len(locks) - 1, errors
    assert all("being written by" in str(e) for e in errors)
    for lk in winners:
        lk.release()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".s.lock"]


def test_a_forked_child_does_not_hold_its_parents_lock(tmp_path):
    path = tmp_path / ".s.lock"
    lock = DirectoryLock(path)
    lock.acquire(what="s")
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child (os.fork returns here after the at-fork hooks ran)
        os.write(w, b"x")
        time.sleep(30)
        os._exit(0)
    os.close(w)
    assert os.read(r, 1) == b"x"
    os.close(r)
    try:
        os.close(lock._fd)  # the parent "dies": its descriptor is gone, the child's copy would keep the flock
        lock._fd = None
        rundir._HELD.discard(lock)
        other = DirectoryLock(path)
        other.acquire(what="s")
        other.release()
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
