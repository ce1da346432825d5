"""What a study returns: :class:`StudyResult` (metrics, the dissertation's numbers, checks, runs, rows),
its :class:`Check` (verification, claim or limit, made with :func:`claim`, :func:`claim_over`,
:func:`limit`) and :class:`Row` (one line of the side-by-side table).

Re-exported by :mod:`eqv.lab.studies.registry` and :mod:`eqv.lab.studies`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from eqv.errors import InputError
from eqv.lab.flat import flat_arrays
from eqv.sim.records import Trajectory

#: Statuses of a claim: the dissertation's statement holds in our measurement, does not, or cannot be
#: measured with these parameters (the run does not reach what the claim is about).
CLAIM_STATUSES = ("reproduced", "not reproduced", "not evaluable")


@dataclass(frozen=True)
class Check:
    """A verification, a claim or a limit, measured by the program.

    A *verification* (``kind="verification"``) proves our implementation (an identity, MuJoCo against
    an independent integration, a bound, a convergence order): it must pass. A *claim*
    (``kind="claim"``, made with :func:`claim`) is a statement of the dissertation, measured: its
    ``status`` is ``reproduced``, ``not reproduced`` or ``not evaluable``, and the study declares the
    status it ``expected`` (with ``why`` when that is not ``reproduced``), like a strict expected failure.
    A *limit* (``kind="limit"``, made with :func:`limit`) reports whether a run stayed within a physical
    limit that is an assumption of ours, not of the dissertation (the wheel-speed limit): status
    ``within`` or ``exceeded``; it says something about the run, not about our code, so it never fails one.
    """

    name: str
    passed: bool | None
    detail: str
    kind: str = "verification"
    ref: str = ""
    expected: str = "reproduced"
    why: str = ""
    evidence: str = ""  # the sweep (and its summary) that supports the verdict, e.g. "sweeps/x.json, docs/x.md"

    @property
    def status(self) -> str:
        """``passed`` / ``failed`` for a verification; the claim status for a claim."""
        if self.kind == "verification":
            return "passed" if self.passed else "failed"
        if self.kind == "limit":
            return "within" if self.passed else "exceeded"
        return "not evaluable" if self.passed is None else "reproduced" if self.passed else "not reproduced"

    @property
    def ok(self) -> bool:
        """A verification passed, a claim has the status the study expects; a limit is always ok."""
        if self.kind == "limit":
            return True
        return bool(self.passed) if self.kind == "verification" else self.status == self.expected

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "kind": self.kind,
            "passed": self.passed,
            "status": self.status,
            "detail": self.detail,
        }
        if self.kind == "claim":
            out.update(ref=self.ref, expected=self.expected, why=self.why, evidence=self.evidence, changed=not self.ok)
        return out


def claim(
    name: str,
    holds: bool | None,
    detail: str,
    *,
    ref: str,
    expected: str = "reproduced",
    why: str = "",
    evidence: str = "",
) -> Check:
    """A claim of the dissertation (see :class:`Check`): ``holds`` None when it is not evaluable.

    ``expected`` is the status the study declares (``reproduced`` unless a reason, ``why``, is known).
    """
    if expected not in CLAIM_STATUSES:
        raise ValueError(f"expected must be one of {CLAIM_STATUSES}, got {expected!r}")
    if expected != "reproduced" and not why:
        raise ValueError(f"claim {name!r}: an expected status {expected!r} needs its reason (why)")
    return Check(name, None if holds is None else bool(holds), detail, "claim", ref, expected, why, evidence)


def claim_over(
    name: str,
    outcomes: Mapping[str, tuple[bool | None, str]],
    *,
    ref: str,
    expected: str = "reproduced",
    why: str = "",
    evidence: str = "",
) -> Check:
    """A claim measured under each of several readings of a lost or ambiguous parameter (see :func:`claim`).

    Parameters
    ----------
    name : str
        The dissertation's statement.
    outcomes : mapping of reading -> (holds, detail)
        The claim measured under each reading (``holds`` None: not evaluable under that reading).
    ref, expected, why, evidence
        As for :func:`claim`.

    Returns
    -------
    Check
        Reproduced when every reading reproduces it, not reproduced when none does, and not evaluable
        when the outcome hangs on the reading; the detail lists every reading's outcome.
    """
    if not outcomes:
        raise InputError(f"claim {name!r}: no readings to measure it under (expected at least one)")
    verdicts = {None if h is None else bool(h) for h, _ in outcomes.values()}
    holds = verdicts.pop() if len(verdicts) == 1 else None
    word = {True: "yes", False: "no", None: "n/e"}
    detail = "; ".join(f"{label}: {word[None if h is None else bool(h)]}, {d}" for label, (h, d) in outcomes.items())
    return claim(name, holds, detail, ref=ref, expected=expected, why=why, evidence=evidence)


def limit(name: str, within: bool, detail: str) -> Check:
    """A limit of ours (see :class:`Check`): whether the run stayed ``within`` it; reported, never a failure."""
    return Check(name, bool(within), detail, "limit")


#: The kinds of :class:`Check` and their column prefixes in a sweep's run table.
CHECK_KINDS = {"verification": "v", "claim": "c", "limit": "l"}


@dataclass(frozen=True)
class Row:
    """One line of the side-by-side table: our measured value next to the dissertation's."""

    quantity: str
    ours: Any
    dissertation: Any = None
    note: str = ""


@dataclass
class StudyResult:
    """What a study measured.

    Attributes
    ----------
    metrics : dict
        Our measured numbers (JSON-serialisable: floats, ints, lists, nested dicts).
    reference : dict
        The dissertation's numbers for the same quantities.
    checks : list of Check
        Verifications and claims (see :class:`Check`).
    runs : dict of str -> Trajectory
        The runs the dissertation's figures plot, by name (``"eqv"``, ``"xdot"``, ``"cmg"``); signals a
        study computes rather than simulates are a run too (:meth:`eqv.sim.Trajectory.of`).
    rows : list of Row
        The side-by-side table.
    main : str or None
        The run whose signals keep their own names in the flat files (``sigma``, not ``mujoco_sigma``);
        None: every run's are prefixed (:mod:`eqv.lab.flat`).
    """

    metrics: dict[str, Any]
    reference: dict[str, Any]
    checks: list[Check]
    runs: dict[str, Trajectory]
    rows: list[Row] = field(default_factory=list)
    main: str | None = None

    def __post_init__(self) -> None:
        bad = sorted(k for k, v in self.runs.items() if not isinstance(v, Trajectory))
        if bad:
            raise InputError(f"runs {bad} of a study result must be Trajectory objects (eqv.sim.Trajectory.of)")
        flat_arrays(self.runs, self.main)  # a main run that is not a run, or two runs writing one flat name


def runs_of(recorded: Mapping[str, Any], keep: Sequence[str] | None = None) -> dict[str, Trajectory]:
    """A study's runs from each run's recorded arrays (a mapping with ``t``, or a Trajectory), by run name.

    ``keep``: the signals each run keeps (None: all of them).

    Examples
    --------
    >>> runs = runs_of({"K0": {"t": [0.0, 1.0], "V": [2.0, 1.0], "u": [0.0, 0.0]}}, keep=("V",))
    >>> list(runs["K0"].signals)
    ['V']
    """
    out: dict[str, Trajectory] = {}
    for name, arrays in recorded.items():
        names = keep if keep is not None else [k for k in getattr(arrays, "signals", arrays) if k != "t"]
        out[name] = Trajectory.of(name, arrays["t"], **{k: arrays[k] for k in names})
    return out
