"""Stop requests: a run ends at its next step boundary when its :class:`StopRequest` is set.

:data:`STOP` is the process-wide request the CLI's signal handlers (and the parallel run tasks) set;
:func:`eqv.sim.simulate` and :func:`eqv.sim.simulate_batch` check it after every step by default.
"""

from __future__ import annotations

import threading


class StopRequest:
    """A request to stop runs at their next step boundary (set from a signal handler or a thread).

    :func:`simulate` checks it after every step and raises :class:`~eqv.errors.RunInterrupted` with
    the trajectory recorded so far. ``STOP`` is the process-wide request the CLI's handlers set.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum = 0

    def set(self, signum: int = 0) -> None:
        self.signum = signum
        self._event.set()

    def clear(self) -> None:
        self.signum = 0
        self._event.clear()

    def is_set(self) -> bool:
        return self._event.is_set()


STOP = StopRequest()
