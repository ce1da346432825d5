"""One way to run work in parallel: local worker processes by default, a Dask cluster when asked.

``eqv run NAME NAME ...`` (studies in parallel) and ``eqv sweep`` (chunks of runs) both hand their
tasks to :class:`Executor`. Locally it is a ``concurrent.futures.ProcessPoolExecutor``; with
``scheduler`` it is a ``distributed.Client`` on an existing Dask cluster (``dask scheduler`` plus
``dask worker`` processes, or dask-jobqueue's ``SLURMCluster`` / ``PBSCluster``): tasks are retried on
failure and the tasks of a lost worker are rerun elsewhere.

Local workers and signals. The parent decides what an interrupt means: once its stop request
(:data:`eqv.sim.STOP`, set by the CLI's SIGINT / SIGTERM handlers) is set, no further task starts and
the signal is forwarded to the workers (``on_signal="stop"``), whose running task stops at its next
step as a single-process run does (``eqv run`` keeps the partial results, a sweep chunk returns its
finished runs); a task that had not started yet is skipped. With ``on_signal="ignore"`` a worker
lets its running task finish.

Local workers never outlive their parent, however it dies (SIGKILL included). On Linux each worker
asks the kernel for SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``) and checks, right
after, that its parent is still the process that started it (it may have died in between). On other
POSIX systems (macOS, BSD) a thread of the worker polls its parent pid every half second instead.
An orphaned worker exits at once when idle; a running task is asked to stop at its next step (an
``eqv run`` study keeps its partial results) and the worker exits when it returns, or after
:data:`ORPHAN_GRACE` seconds (``SIGALRM``) if it does not. On Windows the same poll ends the worker
with ``TerminateProcess`` (no partial results). Forked workers do not hold the parent's run-directory
locks (:mod:`eqv.lab.rundir` closes them in every forked child).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from types import TracebackType
from typing import Any, Callable, Iterator, Sequence

from eqv.errors import InputError

Task = tuple[Callable[..., Any], tuple[Any, ...]]

#: Retries of a failed task on a Dask cluster (a worker lost mid-task is not counted by Dask as a failure).
RETRIES = 2

#: Seconds an orphaned worker's running task has to stop at its next step before the worker is ended.
ORPHAN_GRACE = 5

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

# The state of a worker process (set by _worker_init in the worker; unused in the parent).
_parent_pid = 0
_on_signal = "stop"
_in_task = False
_orphaned = False


class _Skipped:
    """What a worker returns for a task it did not start because a stop request had reached it."""


def _parent_gone() -> bool:
    return _parent_pid != 0 and os.getppid() != _parent_pid


def _set_parent_death_signal(signum: int) -> bool:
    """Linux: the kernel sends ``signum`` to this process when its parent dies. False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0)) == 0
    except (OSError, AttributeError):  # pragma: no cover - a libc without prctl
        return False


def _watch_parent() -> None:  # pragma: no cover - the fallback where there is no parent-death signal
    """Other platforms: poll the parent pid and signal this process once the parent is gone."""
    while not _parent_gone():
        time.sleep(0.5)
    os.kill(os.getpid(), signal.SIGTERM)


def _orphan_exit(signum: int) -> None:
    """The parent is gone: an idle worker exits now; a running task stops at its next step (and keeps its
    partial results, as ``eqv run`` does), the worker exits when it returns or after ORPHAN_GRACE s."""
    global _orphaned
    if not _in_task:
        os._exit(128 + signum)
    if not _orphaned:
        _orphaned = True
        from eqv.sim import STOP

        STOP.set(signum)
        if hasattr(signal, "alarm"):
            signal.signal(signal.SIGALRM, signal.SIG_DFL)  # the default action ends the process
            signal.alarm(ORPHAN_GRACE)


def _worker_signal(signum: int, frame: Any) -> None:
    """SIGINT / SIGTERM in a worker: from a dead parent (the parent-death signal), end the worker;
    otherwise, with ``on_signal="stop"``, ask the running simulation to stop at its next step."""
    if _parent_gone():
        _orphan_exit(signum)
    elif _on_signal == "stop":
        from eqv.sim import STOP

        STOP.set(signum)


def _compile_once() -> None:
    """Processes running tasks compile a numba kernel one at a time (:mod:`eqv.compile_lock`)."""
    from eqv import compile_lock

    compile_lock.install()


def _name(fn: Callable[..., Any]) -> str:
    """A task function's name (for its Dask key)."""
    return str(getattr(fn, "__name__", type(fn).__name__))


def _dask_task(fn: Callable[..., Any], *args: Any) -> Any:
    """A task on a Dask worker: :func:`_compile_once`, then the task."""
    _compile_once()
    return fn(*args)


def _worker_init(parent_pid: int, on_signal: str) -> None:
    """Initializer of every local worker process: die with the parent, handle SIGINT / SIGTERM, one
    compile of a kernel at a time."""
    _compile_once()
    global _parent_pid, _on_signal
    _parent_pid, _on_signal = parent_pid, on_signal
    signal.signal(signal.SIGINT, _worker_signal)
    signal.signal(signal.SIGTERM, _worker_signal)
    if not _set_parent_death_signal(signal.SIGTERM):
        threading.Thread(target=_watch_parent, name="eqv-watch-parent", daemon=True).start()
    if _parent_gone():  # the parent died before the death signal was armed: nobody would send it
        os._exit(128 + signal.SIGTERM)


def _run_task(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    """A task in a worker: skipped once a stop request reached the worker; the worker ends after it if
    its parent died meanwhile (nobody reads the result)."""
    global _in_task
    from eqv.sim import STOP

    if STOP.is_set():
        return _Skipped()
    _in_task = True
    try:
        return fn(*args)
    finally:
        _in_task = False
        if _orphaned or _parent_gone():
            os._exit(128 + signal.SIGTERM)


def check_workers(workers: int | None) -> None:
    """Refuse a number of local worker processes below one (None: the default, all cores)."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InputError(f"--workers must be a positive integer (worker processes), got {workers}")


def default_workers() -> int:
    """All the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class Executor:
    """Run tasks ``(function, args)`` in parallel and yield their results as they finish.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: all cores). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler, e.g. ``tcp://10.0.0.5:8786``.
    on_signal : {"stop", "ignore"}
        What SIGINT / SIGTERM (received or forwarded) do to a local worker whose parent is alive:
        ``"stop"`` (default) stops its running task at the next step, ``"ignore"`` lets it finish.
        Either way a worker whose parent died ends (see the module docstring).
    """

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None, on_signal: str = "stop") -> None:
        check_workers(workers)
        if on_signal not in ("ignore", "stop"):
            raise InputError(f"on_signal must be 'ignore' or 'stop', got {on_signal!r}")
        self.scheduler = scheduler
        self._on_signal = on_signal
        self._client: Any = None
        self._pool: ProcessPoolExecutor | None = None
        if scheduler:
            try:
                from distributed import Client
            except ImportError:
                raise InputError("--scheduler needs Dask: pip install 'eqv-testbed[cluster]'") from None
            try:
                self._client = Client(scheduler, timeout="10s")
            except OSError as exc:
                raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
            n = sum(w.get("nthreads", 1) for w in self._client.scheduler_info().get("workers", {}).values())
            self.workers = max(1, n)
        else:
            self.workers = workers or default_workers()

    def __enter__(self) -> Executor:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(cancel=exc is not None)

    def close(self, *, cancel: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=cancel)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def signal_workers(self, signum: int) -> None:
        """Forward a signal to the local worker processes (e.g. a SIGTERM the parent alone received)."""
        if self._pool is not None:
            for proc in list(getattr(self._pool, "_processes", {}).values()):
                try:
                    os.kill(proc.pid, signum)
                except (ProcessLookupError, AttributeError):
                    pass

    def map_unordered(self, tasks: Sequence[Task], *, stop: Any = None) -> Iterator[Any]:
        """Yield each task's result as it finishes (an exception inside a task propagates).

        ``stop`` (anything with ``is_set()``): once set, no further task starts; the running ones
        finish and their results are still yielded.
        """
        if not tasks:
            return
        if self._client is not None:
            yield from self._dask(tasks, stop)
            return
        if self.workers == 1:  # no processes to start for one worker: the tasks run here, in order
            _compile_once()
            for fn, args in tasks:
                if stop is not None and stop.is_set():
                    return
                yield fn(*args)
            return
        self._pool = ProcessPoolExecutor(
            max_workers=self.workers, initializer=_worker_init, initargs=(os.getpid(), self._on_signal)
        )
        pending = list(tasks)
        running: set[Future[Any]] = set()
        limit = 2 * self.workers  # a few queued per worker: a stop leaves little in flight
        forwarded = False
        while pending or running:
            while pending and len(running) < limit and not (stop is not None and stop.is_set()):
                fn, args = pending.pop(0)
                running.add(self._pool.submit(_run_task, fn, args))
            if stop is not None and stop.is_set():
                pending.clear()
                for f in running:
                    f.cancel()  # those not handed to a worker yet
                if not forwarded and self._on_signal == "stop":
                    # the workers stop at their next step (a signal the parent alone received)
                    self.signal_workers(getattr(stop, "signum", 0) or signal.SIGINT)
                    forwarded = True
            if not running:
                break
            done, running = wait(running, timeout=0.25, return_when=FIRST_COMPLETED)
            for f in done:
                if f.cancelled():
                    continue
                res = f.result()
                if not isinstance(res, _Skipped):
                    yield res

    def _dask(self, tasks: Sequence[Task], stop: Any) -> Iterator[Any]:
        from distributed import as_completed

        futures = [  # (keyed by the task's own name, as the dashboard shows it)
            self._client.submit(_dask_task, fn, *args, key=f"{_name(fn)}-{uuid.uuid4().hex}", retries=RETRIES)
            for fn, args in tasks
        ]
        yielded: set[str] = set()
        for f in as_completed(futures):
            yielded.add(f.key)
            yield f.result()
            if stop is not None and stop.is_set():
                for g in futures:  # finished meanwhile: keep them; the rest is cancelled (--resume redoes it)
                    if g.key not in yielded and g.status == "finished":
                        yield g.result()
                self._client.cancel([g for g in futures if g.status != "finished"])
                return
