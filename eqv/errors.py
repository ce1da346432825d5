"""The project's exceptions: one base class, and input errors apart from failures of a computation.

- :class:`InputError` (a ``ValueError``): the caller passed something wrong (a shape, a value out of
  range, an unknown name, a malformed file). The CLI prints one line and exits 2.
- :class:`SimulationError`: a simulation blew up (non-finite state, MuJoCo's bad-acceleration
  warning); :class:`PartialRunError` carries the trajectory recorded up to the failure. Exit 1.
- :class:`RunInterrupted`: a run stopped on request (SIGINT, SIGTERM, a caller). Not a failure and not
  a :class:`SimulationError`: ``except PartialRunError`` does not catch it. It carries ``partial`` too.
  Exit 128 + the signal.
- :class:`ConvergenceError`: an iterative solver (shooting, Newton, a fixed point) did not converge.
  Exit 1.
- Anything else that reaches the CLI is a bug: exit 1 with ``internal error:`` and its type.
- :class:`SingularityError` (an :class:`InputError`): a coordinate set is evaluated at its
  singularity (e.g. a CRP at 180 deg); the dissertation's answer is a shadow set.
"""

from __future__ import annotations

from typing import Any


class EqvError(Exception):
    """Base class of every exception this project raises on purpose."""


class InputError(EqvError, ValueError):
    """Bad input: what was given and what was expected (CLI exit 2)."""


class InputTypeError(InputError, TypeError):
    """An argument of the wrong kind (complex, a string, an object array where real numbers are expected):
    an :class:`InputError` that is also the ``TypeError`` such input has always raised."""


class SingularityError(InputError):
    """A coordinate set evaluated at (or numerically at) its singularity."""


class SimulationError(EqvError, RuntimeError):
    """A simulation failed: a non-finite state or MuJoCo's bad-acceleration warning (CLI exit 1)."""


class PartialRunError(SimulationError):
    """A run that failed part-way; ``partial`` holds the trajectory recorded up to the failure."""

    def __init__(self, message: str, partial: Any) -> None:
        super().__init__(message)
        self.partial = partial


class RunInterrupted(EqvError):
    """A run stopped at a step boundary because a stop was requested (SIGINT, SIGTERM, a caller);
    ``partial`` holds what was recorded, ``signum`` the signal (0 for a programmatic request).

    An interruption is not a failure: it is neither a :class:`SimulationError` nor a
    :class:`PartialRunError`, so handlers of failed runs do not catch it."""

    def __init__(self, message: str, partial: Any, signum: int = 0) -> None:
        super().__init__(message)
        self.partial = partial
        self.signum = signum


class ConvergenceError(EqvError, RuntimeError):
    """An iterative solver did not converge (CLI exit 1)."""
