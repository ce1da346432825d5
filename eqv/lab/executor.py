"""One way to run work in parallel: local worker processes by default, a Dask cluster when asked.

``eqv run all`` (studies in parallel) and ``eqv sweep`` (chunks of runs) both hand their tasks to
:class:`Executor`. Locally it is a ``concurrent.futures.ProcessPoolExecutor`` whose workers ignore
SIGINT (the parent decides what an interrupt means); with ``scheduler`` it is a
``distributed.Client`` on an existing Dask cluster (``dask scheduler`` plus ``dask worker`` processes,
or dask-jobqueue's ``SLURMCluster`` / ``PBSCluster``): tasks are retried on failure and the tasks of a
lost worker are rerun elsewhere.
"""

from __future__ import annotations

import os
import signal
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from types import TracebackType
from typing import Any, Callable, Iterator, Sequence

from eqv.errors import InputError

Task = tuple[Callable[..., Any], tuple[Any, ...]]

#: Retries of a failed task on a Dask cluster (a worker lost mid-task is not counted by Dask as a failure).
RETRIES = 2


def _ignore_sigint() -> None:
    """Workers of a sweep: an interrupt lets the running chunk finish (the parent stops submitting)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _stop_at_next_step() -> None:
    """Workers of ``eqv run``: SIGINT / SIGTERM ask the worker's simulation to stop at its next step."""
    from eqv.sim import STOP

    def handler(signum: int, frame: Any) -> None:
        STOP.set(signum)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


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
    """

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None, on_signal: str = "ignore") -> None:
        if workers is not None and workers < 1:
            raise InputError(f"--workers must be a positive integer, got {workers}")
        if on_signal not in ("ignore", "stop"):
            raise ValueError(f"on_signal must be 'ignore' or 'stop', got {on_signal!r}")
        self.scheduler = scheduler
        self._initializer = _ignore_sigint if on_signal == "ignore" else _stop_at_next_step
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
            for fn, args in tasks:
                if stop is not None and stop.is_set():
                    return
                yield fn(*args)
            return
        self._pool = ProcessPoolExecutor(max_workers=self.workers, initializer=self._initializer)
        pending = list(tasks)
        running: set[Future[Any]] = set()
        limit = 2 * self.workers  # a few queued per worker: a stop leaves little in flight
        while pending or running:
            while pending and len(running) < limit and not (stop is not None and stop.is_set()):
                fn, args = pending.pop(0)
                running.add(self._pool.submit(fn, *args))
            if stop is not None and stop.is_set():
                pending.clear()
            if not running:
                break
            done, running = wait(running, timeout=0.5, return_when=FIRST_COMPLETED)
            for f in done:
                yield f.result()

    def _dask(self, tasks: Sequence[Task], stop: Any) -> Iterator[Any]:
        from distributed import as_completed

        futures = [self._client.submit(fn, *args, retries=RETRIES, pure=False) for fn, args in tasks]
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
