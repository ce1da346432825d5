"""What the statements of 4.3.1-4.3.2 (:mod:`eqv.lab.studies.chapter4_text`) share: the runs they are
measured on (:class:`Runs`), the :class:`Statement` record, the criteria's thresholds and the helpers of
their evaluators. The criteria are described in :mod:`eqv.lab.studies.chapter4_text`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from eqv.metrics import intervals
from eqv.vscmg import VSCMGParams, angular_momentum

#: "about T": within this relative distance of T.
ABOUT = 0.3
#: "very close" to the preferred gimbal angles (deg, every gimbal).
CLOSE_DEG = 5.0
#: The text's gimbal-rate capability of state-of-the-art CMGs (rad/s, 4.3.2).
CMG_RATE_CAPABILITY = 2.0
#: "small" gimbal rates: below this share of :data:`CMG_RATE_CAPABILITY`.
SMALL_RATE_SHARE = 0.1
#: "of the same order" of magnitude.
SAME_ORDER = 10.0
#: "very comparable".
COMPARABLE = 2.0
#: Wheel speeds "essentially constant" / "close" / "minimal" change: share of Omega0.
WHEEL_TOL = 0.05
#: "equal" torques: share of the largest required torque.
EQUAL_TORQUE = 0.01
#: "almost zero" rates, "stationary" gimbals: share of the run's peak.
ALMOST_ZERO = 0.05
#: Momentum "zero" / "non-zero": share of one wheel's momentum J_s Omega0.
MOMENTUM_ZERO, MOMENTUM_NONZERO = 1e-9, 1e-3
#: Gimbal angles "relatively close" to 0 or to +-180 deg (deg).
NEAR_ANGLE_DEG = 30.0


@dataclass
class Runs:
    """What the statements are measured on.

    Attributes
    ----------
    params : VSCMGParams
        The spacecraft (effective parameters of the built model).
    Omega0 : float
        Nominal wheel speed (rad/s).
    delta_tol : float
        "delta is zero" below ``delta_tol (J_s Omega0)^6 / h_bar^2``.
    h_bar : float
        Momentum scale of delta (4.71).
    runs : dict
        Recorded runs of :func:`eqv.vscmg.run_mujoco` by name: ``vel`` (velocity law (4.69)), ``cmg``
        (CMG SRSL (4.92)-(4.95)), ``acc`` (acceleration law (4.83)) of 4.3.1; ``null<k>`` (VSCMG null
        motion k), ``null<k>_cmg``, ``null6_rw`` (the dashed runs of Figs 4.7-4.12).
    gamma0 : dict
        Initial gimbal angles (rad) by scenario: ``vel`` (4.3.1), ``null<k>``.
    gamma_f, Omega_f : dict
        Preferred gimbal angles (rad) and wheel speeds (rad/s) of null motion ``null<k>``.
    """

    params: VSCMGParams
    Omega0: float
    delta_tol: float
    h_bar: float = 1.0
    runs: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    gamma0: dict[str, np.ndarray] = field(default_factory=dict)
    gamma_f: dict[str, np.ndarray] = field(default_factory=dict)
    Omega_f: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def h_nom(self) -> float:
        """One wheel's momentum J_s Omega0 (N m s)."""
        return float(self.params.J_s[0]) * self.Omega0

    @property
    def delta_scale(self) -> float:
        """(J_s Omega0)^6 / h_bar^2, the scale of the dimensional delta."""
        return self.h_nom**6 / self.h_bar**2

    def near_zero(self, run: str) -> list[list[float]]:
        """Intervals (s) where the run's delta is zero in the sense of ``delta_tol``."""
        r = self.runs[run]
        return rounded_intervals(r["t"], r["delta"] / self.delta_scale < self.delta_tol)

    def cluster_momentum(self, gamma: np.ndarray, Omega: np.ndarray | None = None) -> np.ndarray:
        """The VSCMG cluster momentum (N m s) with hub and gimbals at rest: sum I_Ws Omega g_s."""
        n = self.params.N
        Om = np.full(n, self.Omega0) if Omega is None else Omega
        return np.asarray(angular_momentum(self.params, np.zeros(3), gamma, np.zeros(n), Om))


Outcome = tuple[bool, str]


def rounded_intervals(t: np.ndarray, mask: np.ndarray) -> list[list[float]]:
    """:func:`eqv.metrics.intervals` to the ms (the record grid's 0.1 s steps print as 4.3, not 4.300000000000001)."""
    return [[round(a, 3), round(b, 3)] for a, b in intervals(t, mask)]


@dataclass(frozen=True)
class Statement:
    """One statement of the text, measured.

    Attributes
    ----------
    key : str
    section, figure : str
        Where the text says it (``"4.3.2"``, ``"Fig 4.7(ii)"``).
    quote : str
        The text's words.
    criterion : str
        How we decide it, in words.
    needs : tuple of str
        The runs (keys of :attr:`Runs.runs`) it is measured on; none for a geometric statement.
    measure : callable Runs -> (bool, str)
        Whether it holds, and the measured numbers (with units).
    """

    key: str
    section: str
    figure: str
    quote: str
    criterion: str
    needs: tuple[str, ...]
    measure: Callable[[Runs], Outcome]

    @property
    def ref(self) -> str:
        """``"4.3.2, Fig 4.7(ii)"``."""
        return f"{self.section}, {self.figure}" if self.figure else self.section

    @property
    def kind(self) -> str:
        """``geometric`` (no run) or ``simulation``."""
        return "geometric" if not self.needs else "simulation"


def about(x: float | None, target: float) -> bool:
    """Whether ``x`` is "about" ``target``: within :data:`ABOUT` of it (False when ``x`` is None)."""
    return x is not None and abs(x - target) <= ABOUT * target


def err_deg(r: dict[str, np.ndarray], gamma_f: np.ndarray, t: float | None = None) -> float:
    """The largest gimbal error from ``gamma_f`` (deg) at the end of run ``r`` (or at the sample nearest ``t``)."""
    i = -1 if t is None else int(np.argmin(np.abs(r["t"] - t)))
    return float(np.degrees(np.max(np.abs(r["gamma"][i] - gamma_f))))


def aligned(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> int:
    """Samples two runs share from t = 0 (on one grid: the same step and record interval)."""
    n = min(len(a["t"]), len(b["t"]))
    if not np.allclose(a["t"][:n], b["t"][:n], rtol=0, atol=1e-9):
        raise ValueError("the runs compared by a statement must share their time grid")
    return n


def max_u_s(r: dict[str, np.ndarray]) -> float:
    """The largest wheel motor torque of run ``r`` (N m)."""
    return float(np.max(np.abs(r["u_s"])))


def max_rate(r: dict[str, np.ndarray]) -> float:
    """The largest gimbal rate of run ``r`` (rad/s)."""
    return float(np.max(np.abs(r["gamma_dot"])))


def wheel_dev(r: dict[str, np.ndarray], Omega_ref: float | np.ndarray) -> float:
    """The largest wheel-speed deviation of run ``r`` from ``Omega_ref`` (rad/s)."""
    return float(np.max(np.abs(r["Omega"] - Omega_ref)))


def lyapunov_balance(r: dict[str, np.ndarray]) -> float:
    """``max |V(t) - V(0) - int_0^t Vdot_design dt| / V(0)`` on a run that records the Lyapunov function
    ``V`` (4.58) and its design rate ``Vdot_design = -omega^T [P] omega`` (4.49): the rate the realised
    motion implies against the design (trapezoidal integral on the recorded grid)."""
    V, Vd, t = r["V"], r["Vdot_design"], r["t"]
    Vint = np.concatenate([[0.0], np.cumsum(0.5 * (Vd[1:] + Vd[:-1]) * np.diff(t))])
    return float(np.max(np.abs(V - V[0] - Vint)) / V[0])
