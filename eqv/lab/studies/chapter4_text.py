"""The statements of sections 4.3.1 and 4.3.2, each quoted and measured on the runs that show it.

A :class:`Statement` is one sentence (or clause) of the text about the simulations of Chapter IV, the
section and figure it refers to, the criterion that turns it into a yes / no on our runs, and the runs
it needs. :func:`evaluate` measures it on a :class:`Runs` bundle. The Chapter IV studies declare their
claims from these statements (:mod:`eqv.lab.studies.chapter4`), and ``vscmg-pyramid-score`` scores every
reading of the missing Fig 4.3 against all of them (:mod:`eqv.lab.studies.pyramid_score`).

Criteria shared by the statements (chosen before the runs, the same for every reading):

* "about T s": within 30 % of T (:data:`ABOUT`);
* "delta is zero": ``delta / (J_s Omega0)^6 < delta_tol`` (the studies' ``delta_tol``, 1e-3);
* "very close" to the preferred gimbal angles: every gimbal within 5 deg (:data:`CLOSE_DEG`);
* "small" gimbal rates: below a tenth of the 2 rad/s the text quotes for state-of-the-art CMGs;
* "of the same order" of magnitude: within a factor 10 (:data:`SAME_ORDER`); "very comparable": within
  a factor 2 (:data:`COMPARABLE`);
* wheel speeds "essentially constant", "close", "minimal": within 5 % of Omega0 (:data:`WHEEL_TOL`);
* "equal" torques: the difference at most 1 % of the largest required torque (a line width of
  Fig 4.5(iii)).

Units: delta is dimensional, (N m s)^6 (4.70) with h_bar = 1; O is (N m s)^2 (4.73); torques N m,
energies J, angles deg, wheel speeds rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from eqv.metrics import energy_used, intervals
from eqv.vscmg import VSCMGParams, angular_momentum, gimbal_frames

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


def _about(x: float | None, target: float) -> bool:
    return x is not None and abs(x - target) <= ABOUT * target


def _err_deg(r: dict[str, np.ndarray], gamma_f: np.ndarray, t: float | None = None) -> float:
    i = -1 if t is None else int(np.argmin(np.abs(r["t"] - t)))
    return float(np.degrees(np.max(np.abs(r["gamma"][i] - gamma_f))))


def _aligned(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> int:
    """Samples two runs share from t = 0 (on one grid: the same step and record interval)."""
    n = min(len(a["t"]), len(b["t"]))
    if not np.allclose(a["t"][:n], b["t"][:n], rtol=0, atol=1e-9):
        raise ValueError("the runs compared by a statement must share their time grid")
    return n


def _max_u_s(r: dict[str, np.ndarray]) -> float:
    return float(np.max(np.abs(r["u_s"])))


def _max_rate(r: dict[str, np.ndarray]) -> float:
    return float(np.max(np.abs(r["gamma_dot"])))


def _wheel_dev(r: dict[str, np.ndarray], Omega_ref: float | np.ndarray) -> float:
    return float(np.max(np.abs(r["Omega"] - Omega_ref)))


def _h(x: np.ndarray) -> float:
    return float(np.linalg.norm(x))


# ----------------------------------------------------------------------------- geometric statements
def _delta_zero_at_gamma0(R: Runs) -> Outcome:
    gs, gt, _ = gimbal_frames(R.params, R.gamma0["vel"])
    D1 = gt.T * (R.params.J_s * R.Omega0)
    d = float(np.linalg.det(D1 @ D1.T)) / R.h_bar**2
    return abs(d) < 1e-12 * R.delta_scale, f"delta(gamma0) = {d:.2e} (N m s)^6, (J_s Omega0)^6 = {R.delta_scale:.3g}"


def _momentum_zero_null1(R: Runs) -> Outcome:
    h0, hf = (_h(R.cluster_momentum(g)) for g in (R.gamma0["null1"], R.gamma_f["null1"]))
    ok = max(h0, hf) < MOMENTUM_ZERO * R.h_nom
    return (
        ok,
        f"|h| = {h0:.2e} N m s at (0, 0, 0, 0) deg, {hf:.2e} N m s at (45, 45, -45, -45) deg (J_s Omega0 = {R.h_nom:.3g})",
    )


def _momentum_nonzero_null2(R: Runs) -> Outcome:
    h0, hf = (_h(R.cluster_momentum(g)) for g in (R.gamma0["null2"], R.gamma_f["null2"]))
    ok = h0 > MOMENTUM_NONZERO * R.h_nom and hf < MOMENTUM_ZERO * R.h_nom
    return ok, f"|h| = {h0:.3g} N m s at (0, 0, 0, 2) deg, {hf:.2e} N m s at the preferred angles"


def _momentum_change_null5(R: Runs) -> Outcome:
    d = _h(R.cluster_momentum(R.gamma_f["null5"], R.Omega_f["null5"]) - R.cluster_momentum(R.gamma0["null5"]))
    return (
        d > 0.1 * R.h_nom,
        f"|h(gamma_f, Omega_f) - h(gamma0, Omega0)| = {d:.3g} N m s = {d / R.h_nom:.2f} J_s Omega0",
    )


# ----------------------------------------------------------------------------- 4.3.1, velocity law and CMG
def _vscmg_delta_until_18s(R: Runs) -> Outcome:
    near = R.near_zero("vel")
    ok = len(near) >= 2 and near[0][0] == 0.0 and _about(near[-1][1], 18.0)
    return ok, f"VSCMG delta ~ 0 at {near[:4]} s (the last must end at 18 s +- 30 %)"


def _rw_mode_twice(R: Runs) -> Outcome:
    r, near = R.runs["vel"], R.near_zero("vel")
    act = np.sum(np.abs(r["Omega_dot"]), axis=1) * np.diff(r["t"], append=r["t"][-1])
    mask = r["delta"] / R.delta_scale < R.delta_tol
    share = float(np.sum(act[mask]) / np.sum(act)) if np.sum(act) > 0 else 0.0
    ok = len(near) == 2 and share > 0.5
    return ok, f"{len(near)} intervals with delta ~ 0 {near[:4]} s; {100 * share:.1f} % of int |Omega_dot| dt in them"


def _wheels_constant_away(R: Runs) -> Outcome:
    r, near = R.runs["vel"], R.near_zero("vel")
    start = int(np.searchsorted(r["t"], near[-1][1])) if near else 0
    start = min(start, len(r["t"]) - 1)
    dev = float(np.max(np.abs(r["Omega"][start:] - r["Omega"][start])))
    return (
        dev < WHEEL_TOL * R.Omega0,
        f"after the last delta ~ 0 interval the wheel speeds move by {dev:.3g} rad/s (< {WHEEL_TOL * R.Omega0:.3g} asked)",
    )


def _cmg_delta_zero_from_5s(R: Runs) -> Outcome:
    r, near = R.runs["cmg"], R.near_zero("cmg")
    last = near[-1] if near else None
    ok = last is not None and last[1] >= r["t"][-1] and _about(last[0], 5.0)
    return ok, f"CMG delta ~ 0 at {near[:4]} s (the last must start at 5 s +- 30 % and last to {r['t'][-1]:g} s)"


def _cmg_O_zero_vscmg_O_not(R: Runs) -> Outcome:
    c, v = R.runs["cmg"], R.runs["vel"]
    O0 = 0.01  # the orthogonality threshold O_0 of (4.95), "set to 0.01"
    o_v = float(np.min(v["O"]))
    again = [iv for iv in R.near_zero("cmg") if iv[0] > 0.0]
    if not again:
        return False, f"the CMG's delta is not ~ 0 again after the start; VSCMG min O {o_v:.3g} (N m s)^2"
    a, b = again[-1]
    o_c = float(np.median(c["O"][(c["t"] >= a) & (c["t"] <= b)]))
    return o_c < O0 <= o_v, (
        f"CMG median O while delta ~ 0 again ({a:g}-{b:g} s) {o_c:.3g}, VSCMG min O {o_v:.3g} (N m s)^2 (O_0 = {O0:g})"
    )


def _cmg_rates_zero_after_6s(R: Runs) -> Outcome:
    r = R.runs["cmg"]
    after = r["t"] >= 6.0 * (1 + ABOUT)
    peak = _max_rate(r)
    late = float(np.max(np.abs(r["gamma_dot"][after]))) if after.any() else math.inf
    return (
        late <= ALMOST_ZERO * peak,
        f"CMG max |gammadot| after {6 * (1 + ABOUT):g} s = {late:.3g} rad/s, peak {peak:.3g} rad/s",
    )


def _cmg_approaches_slowly(R: Runs) -> Outcome:
    r = R.runs["cmg"]
    s0, sf = (float(np.linalg.norm(r["sigma"][i])) for i in (0, -1))
    return 1e-3 < sf < s0, f"CMG |sigma| {s0:.3g} at 0 s, {sf:.3g} at {r['t'][-1]:g} s (slow: still > 1e-3)"


def _vscmg_decays_as_designed(R: Runs) -> Outcome:
    r = R.runs["vel"]
    sf = float(np.linalg.norm(r["sigma"][-1]))
    bal = lyapunov_balance(r)
    return sf < 1e-3 and bal <= 0.05, (
        f"VSCMG |sigma({r['t'][-1]:g} s)| = {sf:.2e}; on MuJoCo max |V - V(0) - int(-omega^T P omega) dt| = "
        f"{100 * bal:.2f} % of V(0)"
    )


def _cmg_torque_short(R: Runs) -> Outcome:
    r = R.runs["cmg"]
    gap = np.linalg.norm(r["L_r"] - r["L_a"], axis=1) > 0.1 * np.linalg.norm(r["L_r"], axis=1)
    segs = rounded_intervals(r["t"], gap)
    return len(
        segs
    ) > 0, f"{len(segs)} segments with |L_r - L_a| > 10 % |L_r| ({sum(b - a for a, b in segs):.1f} s in all)"


def _vscmg_torque_equals_Lr(R: Runs) -> Outcome:
    r = R.runs["vel"]
    peak = float(np.max(np.linalg.norm(r["L_r"], axis=1)))
    d_act = float(np.max(np.linalg.norm(r["L_a_actual"] - r["L_r"], axis=1)))
    d_hub = float(np.max(np.linalg.norm(-r["hub_torque"] - r["L_r"], axis=1)))
    return d_act <= EQUAL_TORQUE * peak, (
        f"max |[D0] Omega_dot + [D1] gammadot_realised - L_r| = {d_act:.3g} N m = {100 * d_act / peak:.1f} % of max |L_r| "
        f"{peak:.3g} N m; torque on the hub (MuJoCo) vs L_r: {d_hub:.3g} N m"
    )


# ----------------------------------------------------------------------------- 4.3.1, acceleration law (Fig 4.6)
def _rate_diff(R: Runs) -> tuple[np.ndarray, np.ndarray, float]:
    a, v = R.runs["acc"], R.runs["vel"]
    n = _aligned(a, v)
    return a["t"][:n], np.max(np.abs(a["gamma_dot"][:n] - v["gamma_dot"][:n]), axis=1), _max_rate(v)


def _acc_rates_differ_initially(R: Runs) -> Outcome:
    t, d, peak = _rate_diff(R)
    early = float(np.max(d[t <= 10.0]))
    return (
        early > 0.2 * peak,
        f"max |gammadot_acc - gammadot_vel| in 0-10 s = {early:.3g} rad/s, velocity-law peak {peak:.3g} rad/s",
    )


def _acc_approaches_vel(R: Runs) -> Outcome:
    t, d, peak = _rate_diff(R)
    late = float(np.max(d[t >= 20.0])) if (t >= 20.0).any() else math.inf
    return late <= ALMOST_ZERO * peak, (
        f"max |gammadot_acc - gammadot_vel| after 20 s = {late:.3g} rad/s = {100 * late / peak:.1f} % of the "
        f"velocity-law peak {peak:.3g} rad/s"
    )


def _mode_energies(r: dict[str, np.ndarray], mask: np.ndarray) -> tuple[float, float]:
    t = r["t"][mask]
    rw = np.sum(np.abs(r["Omega"] * r["u_s"]), axis=1)[mask]
    cmg = np.sum(np.abs(r["gamma_dot"] * r["u_g"]), axis=1)[mask]
    return energy_used(t, rw), energy_used(t, cmg)


def _rw_energy_large_near_singular(R: Runs) -> Outcome:
    r, near = R.runs["acc"], R.near_zero("acc")
    if not near:
        return False, "the acceleration-law run never has delta ~ 0"
    a, b = near[0]
    mask = (r["t"] >= a) & (r["t"] <= max(b, a + 2 * (r["t"][1] - r["t"][0])))
    e_rw, e_cmg = _mode_energies(r, mask)
    return e_rw > e_cmg, f"in the first delta ~ 0 interval {near[0]} s: RW modes {e_rw:.3g} J, CMG modes {e_cmg:.3g} J"


def _energy_comparable_away(R: Runs) -> Outcome:
    a, c, near = R.runs["acc"], R.runs["cmg"], R.near_zero("acc")
    t0 = near[-1][1] if near else 0.0
    n = _aligned(a, c)
    m = a["t"][:n] >= t0
    e_a = energy_used(a["t"][:n][m], a["work_rate_abs"][:n][m])
    e_c = energy_used(c["t"][:n][m], c["work_rate_abs"][:n][m])
    ratio = e_a / e_c if e_c > 0 else math.inf
    return 1 / COMPARABLE <= ratio <= COMPARABLE, (
        f"energy (4.96) after the last delta ~ 0 interval (from {t0:g} s): acceleration law {e_a:.3g} J, CMG {e_c:.3g} J "
        f"(ratio {ratio:.3g})"
    )


# ----------------------------------------------------------------------------- 4.3.2, null motions
def _null1_delta_11s(R: Runs) -> Outcome:
    r = R.runs["null1"]
    low = np.flatnonzero(r["delta"] / R.delta_scale < R.delta_tol)
    t = float(r["t"][low[0]]) if low.size else None
    i = int(np.argmin(r["delta"]))
    detail = (
        f"delta first ~ 0 at {t:.1f} s" if t is not None else "delta never ~ 0"
    ) + f"; min delta {r['delta'][i]:.2e} (N m s)^6 at {r['t'][i]:.1f} s"
    return _about(t, 11.0), detail


def _null1_reaches(R: Runs) -> Outcome:
    e = _err_deg(R.runs["null1"], R.gamma_f["null1"])
    return e < 1.0, f"final max |gamma - gamma_f| = {e:.3g} deg (< 1 deg asked)"


def _null1_identical(R: Runs) -> Outcome:
    a, b = R.runs["null1"], R.runs["null1_cmg"]
    n = _aligned(a, b)
    d = float(np.degrees(np.max(np.abs(a["gamma"][:n] - b["gamma"][:n]))))
    return d < 0.1, f"max |gamma_VSCMG - gamma_CMG| = {d:.2e} deg (< 0.1 deg asked)"


def _close_and_short(R: Runs, case: int, t: float | None) -> Outcome:
    v, c = (_err_deg(R.runs[k], R.gamma_f[f"null{case}"], t) for k in (f"null{case}", f"null{case}_cmg"))
    when = "final" if t is None else f"at {t:g} s"
    return v < CLOSE_DEG < c, f"max gimbal error {when}: VSCMG {v:.2f} deg, CMG {c:.2f} deg"


def _small_rates(R: Runs, case: int) -> Outcome:
    g = _max_rate(R.runs[f"null{case}"])
    lim = SMALL_RATE_SHARE * CMG_RATE_CAPABILITY
    return g < lim, f"max |gammadot| = {g:.3g} rad/s (< {lim:g} asked)"


def _null2_wheels_minimal(R: Runs) -> Outcome:
    d = _wheel_dev(R.runs["null2"], R.Omega0)
    return 0 < d < WHEEL_TOL * R.Omega0, f"max |Omega - Omega0| = {d:.3g} rad/s"


def _torque_vs_cmg(R: Runs, case: int) -> Outcome:
    u, uc = _max_u_s(R.runs[f"null{case}"]), _max_u_s(R.runs["cmg"])
    ok = uc > 0 and u <= SAME_ORDER * uc
    return ok, f"max |u_s| = {u:.3g} N m; CMG RW feedback torque of the 4.3.1 maneuver {uc:.3g} N m"


def _null3_close_not_as(R: Runs) -> Outcome:
    e3, e2 = (_err_deg(R.runs[k], R.gamma_f[k], 50.0) for k in ("null3", "null2"))
    return e2 < e3 < CLOSE_DEG, f"max gimbal error at 50 s: null-3 {e3:.2f} deg, null-2 {e2:.2f} deg"


def _null3_wheels_return(R: Runs) -> Outcome:
    r3, r2 = R.runs["null3"], R.runs["null2"]
    n = _aligned(r3, r2)
    first = r3["t"][:n] <= 15.0
    like = float(np.max(np.abs(r3["Omega"][:n][first] - r2["Omega"][:n][first])))
    exc2 = float(np.max(np.abs(r2["Omega"][:n][first] - R.Omega0)))
    fin, exc3 = float(np.max(np.abs(r3["Omega"][-1] - R.Omega0))), _wheel_dev(r3, R.Omega0)
    ok = like <= 0.2 * exc2 and fin <= 0.01 * R.Omega0 and fin <= 0.5 * exc3
    return ok, (
        f"0-15 s: max |Omega_3 - Omega_2| = {like:.3g} rad/s against null-2's excursion {exc2:.3g} rad/s; final "
        f"|Omega - Omega0| = {fin:.3g} rad/s, largest {exc3:.3g} rad/s"
    )


def _null3_torque_same_order(R: Runs) -> Outcome:
    u3, u2 = _max_u_s(R.runs["null3"]), _max_u_s(R.runs["null2"])
    return u3 <= SAME_ORDER * u2 and u2 <= SAME_ORDER * u3, f"max |u_s| null-3 {u3:.3g} N m, null-2 {u2:.3g} N m"


def _null4_wheels_more(R: Runs) -> Outcome:
    d4, d3 = (_wheel_dev(R.runs[k], R.Omega0) for k in ("null4", "null3"))
    return d4 > d3, f"max |Omega - Omega0|: null-4 {d4:.3g} rad/s, null-3 (the previous simulation) {d3:.3g} rad/s"


def _null4_wheels_effective(R: Runs) -> Outcome:
    m = float(np.min(np.abs(R.runs["null4"]["Omega"])))
    return m >= 0.5 * R.Omega0, f"min |Omega| = {m:.3g} rad/s (>= Omega0 / 2 asked)"


def _null5_stall_far(R: Runs) -> Outcome:
    r = R.runs["null5"]
    e = _err_deg(r, R.gamma_f["null5"])
    late = float(np.max(np.abs(r["gamma_dot"][r["t"] >= 0.5 * r["t"][-1]])))
    peak = _max_rate(r)
    return e > 10.0 and late <= ALMOST_ZERO * peak, (
        f"final max gimbal error {e:.2f} deg (> 10 asked); max |gammadot| in the second half {late:.2e} rad/s, peak {peak:.3g} rad/s"
    )


def _null5_wheels_close(R: Runs) -> Outcome:
    d = _wheel_dev(R.runs["null5"], R.Omega_f["null5"])
    return d < WHEEL_TOL * R.Omega0, f"max |Omega - Omega_f| = {d:.3g} rad/s"


def _null6_reversed_60s(R: Runs) -> Outcome:
    r, Of = R.runs["null6"], R.Omega_f["null6"]
    bad = np.max(np.abs(r["Omega"] - Of), axis=1) >= WHEEL_TOL * R.Omega0
    if bad[-1]:
        return False, "not all wheels reversed (within 5 % of Omega0) at the end"
    t_rev = float(r["t"][np.flatnonzero(bad)[-1] + 1]) if bad.any() else 0.0
    return _about(t_rev, 60.0), f"every wheel within {100 * WHEEL_TOL:g} % of Omega0 of -Omega0 from {t_rev:.1f} s on"


def _null6_rw_cannot(R: Runs) -> Outcome:
    Of = R.Omega_f["null6"]
    v, w = (float(np.max(np.abs(R.runs[k]["Omega"][-1] - Of))) for k in ("null6", "null6_rw"))
    return v < WHEEL_TOL * R.Omega0 < w, f"final max |Omega - Omega_f|: VSCMG {v:.3g} rad/s, pure RW {w:.3g} rad/s"


def _null6_end_angles(R: Runs) -> Outcome:
    g = np.degrees(R.runs["null6"]["gamma"][-1])
    wrapped = (g + 180.0) % 360.0 - 180.0
    n0 = int(np.sum(np.abs(wrapped) <= NEAR_ANGLE_DEG))
    n180 = int(np.sum(np.abs(wrapped) >= 180.0 - NEAR_ANGLE_DEG))
    return (
        n0 == 2 and n180 == 2,
        f"final gamma {np.round(g, 1).tolist()} deg: {n0} within {NEAR_ANGLE_DEG:g} deg of 0, {n180} of +-180",
    )


def _null6_rates_feasible(R: Runs) -> Outcome:
    g = _max_rate(R.runs["null6"])
    return g <= CMG_RATE_CAPABILITY, f"max |gammadot| = {g:.3g} rad/s (<= {CMG_RATE_CAPABILITY:g} asked)"


def _null6_torque_stronger(R: Runs) -> Outcome:
    u, uc = _max_u_s(R.runs["null6"]), _max_u_s(R.runs["cmg"])
    return u > uc, f"max |u_s| = {u:.3g} N m against the CMG RW feedback torque {uc:.3g} N m of the 4.3.1 maneuver"


def lyapunov_balance(r: dict[str, np.ndarray]) -> float:
    """``max |V(t) - V(0) - int_0^t Vdot_design dt| / V(0)`` on a run that records the Lyapunov function
    ``V`` (4.58) and its design rate ``Vdot_design = -omega^T [P] omega`` (4.49): the rate the realised
    motion implies against the design (trapezoidal integral on the recorded grid)."""
    V, Vd, t = r["V"], r["Vdot_design"], r["t"]
    Vint = np.concatenate([[0.0], np.cumsum(0.5 * (Vd[1:] + Vd[:-1]) * np.diff(t))])
    return float(np.max(np.abs(V - V[0] - Vint)) / V[0])


def _s(
    key: str,
    section: str,
    figure: str,
    quote: str,
    criterion: str,
    needs: tuple[str, ...],
    f: Callable[[Runs], Outcome],
) -> Statement:
    return Statement(key, section, figure, quote, criterion, needs, f)


_G = _V = _A = "4.3.1"
_N = "4.3.2"
STATEMENTS: tuple[Statement, ...] = (
    _s(
        "delta-zero-at-gamma0",
        _G,
        "Fig 4.4(i)",
        "Having the third and fourth VSCMG gimbal angles be initially +90 and -90 degrees each makes the "
        "dimensional determinant delta zero at the beginning of the simulation",
        "delta(gamma0) < 1e-12 (J_s Omega0)^6",
        (),
        _delta_zero_at_gamma0,
    ),
    _s(
        "momentum-zero-null-1",
        _N,
        "Fig 4.7",
        "The initial and preferred gimbal angles are (0,0,0,0) degrees and (45,45,-45,-45) degrees respectively. "
        "Note that the internal CMG cluster momentum vector is zero for both configurations",
        "|h| < 1e-9 J_s Omega0 at both",
        (),
        _momentum_zero_null1,
    ),
    _s(
        "momentum-nonzero-null-2",
        _N,
        "Fig 4.8",
        "the initial CMG cluster momentum vector is non-zero, while the preferred gimbal angles would have a zero "
        "momentum vector",
        "|h(0,0,0,2)| > 1e-3 J_s Omega0, |h(gamma_f)| < 1e-9 J_s Omega0",
        (),
        _momentum_nonzero_null2,
    ),
    _s(
        "momentum-change-null-5",
        _N,
        "Fig 4.11",
        "actually achieving the preferred gamma_f and Omega_f would drastically change the internal momentum vector",
        "|h(gamma_f, Omega_f) - h(0,0,0,20)| > 0.1 J_s Omega0",
        (),
        _momentum_change_null5,
    ),
    _s(
        "vscmg-delta-zero-until-18s",
        _V,
        "Fig 4.4(i)",
        "The determinant becomes nonzero for a few seconds and then goes back to zero for a while. About 18 seconds "
        "into the maneuver, the determinant becomes nonzero for the VSCMG steering law and then remains nonzero for "
        "the entire maneuver duration of 500 seconds.",
        "delta ~ 0 at t = 0 and again later; the last interval ends at 18 s +- 30 %",
        ("vel",),
        _vscmg_delta_until_18s,
    ),
    _s(
        "rw-mode-twice",
        _V,
        "Fig 4.5(iv)",
        "The RW mode is employed twice when the determinant delta goes to zero.",
        "exactly two delta ~ 0 intervals, holding more than half of int |Omega_dot| dt",
        ("vel",),
        _rw_mode_twice,
    ),
    _s(
        "wheels-constant-away",
        _V,
        "Fig 4.5(iv)",
        "Once the CMGs are away for a singular configuration, the spin speeds remain essentially constant.",
        "after the last delta ~ 0 interval the wheel speeds move < 5 % of Omega0",
        ("vel",),
        _wheels_constant_away,
    ),
    _s(
        "cmg-delta-zero-from-5s",
        _V,
        "Fig 4.4(i)",
        "The standard CMG steering law has a similar behavior initially, but never becomes nonzero again after "
        "dipping back to zero at 5 seconds into the maneuver.",
        "the CMG's last delta ~ 0 interval starts at 5 s +- 30 % and lasts to the end",
        ("cmg",),
        _cmg_delta_zero_from_5s,
    ),
    _s(
        "cmg-O-zero-vscmg-O-not",
        _V,
        "Fig 4.4(ii)",
        "as the delta becomes zero again O also goes to zero for the CMG steering law, while the VSCMG steering law "
        "retains a nonzero O throughout the maneuver",
        "CMG median O after its last dip < O_0 = 0.01 <= VSCMG min O",
        ("vel", "cmg"),
        _cmg_O_zero_vscmg_O_not,
    ),
    _s(
        "cmg-rates-zero-after-6s",
        _V,
        "Fig 4.5(ii)",
        'After about 6 seconds the CMG rates remain almost zero since the steering law is essentially "entrapped" '
        "in the singular configuration.",
        "CMG |gammadot| after 7.8 s <= 5 % of its peak",
        ("cmg",),
        _cmg_rates_zero_after_6s,
    ),
    _s(
        "cmg-approaches-slowly",
        _V,
        "Fig 4.4(iii)",
        "the spacecraft does approach the desired attitude as is shown in Figure 4.4(iii). However, this occurs "
        "very slowly.",
        "CMG: |sigma(0)| > |sigma(t_f)| > 1e-3",
        ("cmg",),
        _cmg_approaches_slowly,
    ),
    _s(
        "vscmg-decays-as-designed",
        _V,
        "Figs 4.4(iii)-(iv)",
        "both the attitude and body angular velocity decay as described by the feedback law for the VSCMG",
        "|sigma(t_f)| < 1e-3 and, on MuJoCo, V - V(0) = int -omega^T P omega dt to 5 % of V(0)",
        ("vel",),
        _vscmg_decays_as_designed,
    ),
    _s(
        "cmg-torque-short",
        _V,
        "Fig 4.5(iii)",
        "this Figure shows clearly that the actual torque produced at several time segments much less than the "
        "required torque",
        "CMG: segments with |L_r - L_a| > 10 % |L_r|",
        ("cmg",),
        _cmg_torque_short,
    ),
    _s(
        "vscmg-torque-equals-Lr",
        _V,
        "Fig 4.5(iii)",
        "The VSCMG actual torque is not shown in this figure since it always is equal to L_r.",
        "with the realised gimbal rates and wheel accelerations, |L_a - L_r| <= 1 % of max |L_r|",
        ("vel",),
        _vscmg_torque_equals_Lr,
    ),
    _s(
        "acc-rates-differ-initially",
        _A,
        "Fig 4.6(i)",
        "during the initial phase of the maneuver the two gimbal rates are quite different",
        "acceleration- vs velocity-law run: max |d gammadot| in 0-10 s > 20 % of the velocity law's peak",
        ("acc", "vel"),
        _acc_rates_differ_initially,
    ),
    _s(
        "acc-approaches-vel",
        _A,
        "Fig 4.6(ii)",
        "after about 10 to 20 seconds into the maneuver, the gimbal rate performance of the acceleration steering "
        "approaches that of the desired velocity based steering law.",
        "acceleration- vs velocity-law run: max |d gammadot| after 20 s <= 5 % of the velocity law's peak",
        ("acc", "vel"),
        _acc_approaches_vel,
    ),
    _s(
        "rw-energy-large-near-singular",
        _A,
        "Fig 4.6(iv)",
        "During the initial phase of the maneuver, where the determinant delta is very small, the energy consumption "
        "to drive the RW modes is relatively large compared to the CMG modes.",
        "acceleration law, first delta ~ 0 interval: int sum |Omega u_s| dt > int sum |gammadot u_g| dt",
        ("acc",),
        _rw_energy_large_near_singular,
    ),
    _s(
        "energy-comparable-to-cmg-away",
        _A,
        "Fig 4.6(iv)",
        "Away from this singularity, the energy consumption is very comparable to that of the CMG steering law.",
        "energy (4.96) after the acceleration law's last delta ~ 0 interval within a factor 2 of the CMG run's",
        ("acc", "cmg"),
        _energy_comparable_away,
    ),
    _s(
        "null-1-delta-zero-11s",
        _N,
        "Fig 4.7(ii)",
        "even though the determinant does go through zero about 11 seconds into the maneuver",
        "delta first ~ 0 at 11 s +- 30 %",
        ("null1",),
        _null1_delta_11s,
    ),
    _s(
        "null-1-reaches",
        _N,
        "Fig 4.7(i)",
        "The gimbal angles are reoriented to the desired angles",
        "final gimbal error < 1 deg",
        ("null1",),
        _null1_reaches,
    ),
    _s(
        "null-1-identical-to-cmg",
        _N,
        "Fig 4.7",
        "Even though the weights W_si on the RW mode were non-zero, the two maneuvers are identical.",
        "max |gamma_VSCMG - gamma_CMG| < 0.1 deg",
        ("null1", "null1_cmg"),
        _null1_identical,
    ),
    _s(
        "null-2-close-cmg-short",
        _N,
        "Fig 4.8(i)",
        "while the VSCMG null motion is very close to achieving the preferred gimbal angles after 50 seconds into "
        "the simulation, the CMG null motion stops short of the task",
        "at 50 s: VSCMG gimbal error < 5 deg < CMG's",
        ("null2", "null2_cmg"),
        lambda R: _close_and_short(R, 2, 50.0),
    ),
    _s(
        "null-2-rates-small",
        _N,
        "Fig 4.8(ii)",
        "The required VSCMG gimbal rates remain relatively small. State of the art CMGs can produce gimbal rates of "
        "about 2 radians per second.",
        "max |gammadot| < 0.2 rad/s",
        ("null2",),
        lambda R: _small_rates(R, 2),
    ),
    _s(
        "null-2-wheels-minimal",
        _N,
        "Fig 4.8(iii)",
        "the VSCMG null motion adjusts them slightly to maintain a constant internal momentum vector. What is very "
        "interesting is that the change in Omega_i is very minimal.",
        "0 < max |Omega - Omega0| < 5 % Omega0",
        ("null2",),
        _null2_wheels_minimal,
    ),
    _s(
        "null-2-torques-cmg-level",
        _N,
        "Fig 4.8(iv)",
        "the torques required to perform this VSCMG null motion is of the same order as what standard CMG are "
        "capable of producing already",
        "max |u_s| <= 10 x the CMG run's RW feedback torque (4.3.1 maneuver)",
        ("null2", "cmg"),
        lambda R: _torque_vs_cmg(R, 2),
    ),
    _s(
        "null-3-close-not-as-close",
        _N,
        "Fig 4.9(i)",
        "the gimbal angles are very close the to preferred gimbal angles after 50 seconds of maneuver time, but not "
        "quite as close as they came in the previous simulation",
        "at 50 s: null-2's error < null-3's < 5 deg",
        ("null3", "null2"),
        _null3_close_not_as,
    ),
    _s(
        "null-3-wheels-return",
        _N,
        "Fig 4.9(ii)",
        "The first 15 seconds look like the previous simulation. After this though the Omega_i are reduced and they "
        "approach their initial states.",
        "0-15 s within 20 % of null-2's excursion; final |Omega - Omega0| <= 1 % Omega0 and <= half the largest",
        ("null3", "null2"),
        _null3_wheels_return,
    ),
    _s(
        "null-3-torques-same-order",
        _N,
        "Fig 4.9(iii)",
        "The corresponding RW motor torques are shown in Figure 4.9(iii) and are still of the same order of magnitude.",
        "max |u_s| within a factor 10 of null-2's",
        ("null3", "null2"),
        _null3_torque_same_order,
    ),
    _s(
        "null-4-close-cmg-not",
        _N,
        "Fig 4.10(i)",
        "the CMG null motion does not to a good job reorienting the gimbal angles towards the preferred set. The "
        "VSCMG null motion once again is able to reconfigure the gimbals very close to the desired values",
        "final: VSCMG gimbal error < 5 deg < CMG's",
        ("null4", "null4_cmg"),
        lambda R: _close_and_short(R, 4, None),
    ),
    _s(
        "null-4-rates-small",
        _N,
        "Fig 4.10(ii)",
        "while maintaining small gimbal velocities",
        "max |gammadot| < 0.2 rad/s",
        ("null4",),
        lambda R: _small_rates(R, 4),
    ),
    _s(
        "null-4-wheels-more",
        _N,
        "Fig 4.10(iii)",
        "The RW spin speeds, shown in Figure 4.10(iii), are increased more than was the case in the previous simulation",
        "max |Omega - Omega0| above null-3's",
        ("null4", "null3"),
        _null4_wheels_more,
    ),
    _s(
        "null-4-wheels-effective",
        _N,
        "Fig 4.10(iii)",
        "all reaction wheels have a sufficient wheel speed to make them effective CMG devices",
        "min |Omega| >= Omega0 / 2",
        ("null4",),
        _null4_wheels_effective,
    ),
    _s(
        "null-4-torques-cmg-level",
        _N,
        "Fig 4.10(iv)",
        "The required RW motor torques, shown in Figure 4.10(iv), still remain within the same level of what the "
        "standard CMG feedback control is able to achieve.",
        "max |u_s| <= 10 x the CMG run's RW feedback torque",
        ("null4", "cmg"),
        lambda R: _torque_vs_cmg(R, 4),
    ),
    _s(
        "null-5-stall-far",
        _N,
        "Fig 4.11(i)",
        "the gimbal angles quickly become stationary far away from their preferred values",
        "final gimbal error > 10 deg; |gammadot| in the second half <= 5 % of its peak",
        ("null5",),
        _null5_stall_far,
    ),
    _s(
        "null-5-wheels-close",
        _N,
        "Fig 4.11(ii)",
        "The Omega_i, shown in Figure 4.11(ii), varies a little, but remains close to the preferred set.",
        "max |Omega - Omega_f| < 5 % Omega0",
        ("null5",),
        _null5_wheels_close,
    ),
    _s(
        "null-6-reversed-60s",
        _N,
        "Fig 4.12(iii)",
        "After about 60 seconds into the maneuver all RW momentums has been reversed.",
        "every wheel within 5 % of Omega0 of -Omega0 from 60 s +- 30 % on",
        ("null6",),
        _null6_reversed_60s,
    ),
    _s(
        "null-6-rw-cannot",
        _N,
        "Fig 4.12",
        "the pure RW null motion is not able to perform the required task and keep the gimbal angles constant at the "
        "same time. However, the VSCMG null motion is able to achieve the objective",
        "final max |Omega - Omega_f|: VSCMG < 5 % Omega0 < pure RW",
        ("null6", "null6_rw"),
        _null6_rw_cannot,
    ),
    _s(
        "null-6-end-angles",
        _N,
        "Fig 4.12(i)",
        "two gimbal angles remain relatively close to zero and two hover around the +-180 degree orientation",
        "final angles: two within 30 deg of 0, two within 30 deg of +-180",
        ("null6",),
        _null6_end_angles,
    ),
    _s(
        "null-6-rates-feasible",
        _N,
        "Fig 4.12(ii)",
        "Even for this extreme maneuver they remain within the feasible range.",
        "max |gammadot| <= 2 rad/s",
        ("null6",),
        _null6_rates_feasible,
    ),
    _s(
        "null-6-torques-stronger",
        _N,
        "Fig 4.12(iv)",
        "To perform drastic RW spin speed changes clearly stronger torque motors are required than what is "
        "available with regular CMGs.",
        "max |u_s| above the CMG run's RW feedback torque",
        ("null6", "cmg"),
        _null6_torque_stronger,
    ),
)

BY_KEY = {s.key: s for s in STATEMENTS}


def statement(key: str) -> Statement:
    """The statement called ``key`` (KeyError for an unknown key: a programming error)."""
    return BY_KEY[key]


def evaluate(st: Statement, R: Runs) -> Outcome | None:
    """``(holds, detail)`` of a statement on ``R``, or None when a run it needs is not in ``R``."""
    if any(k not in R.runs for k in st.needs):
        return None
    holds, detail = st.measure(R)
    return bool(holds), detail
