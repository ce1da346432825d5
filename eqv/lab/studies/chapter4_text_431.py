"""The statements of section 4.3.1 (the velocity law (4.69), the CMG SRSL and the acceleration law
(4.83), Figs 4.4-4.6), each quoted with the evaluator that measures it; assembled with the others in
:mod:`eqv.lab.studies.chapter4_text`."""

from __future__ import annotations

import math

import numpy as np

from eqv.lab.studies.chapter4_common import (
    ABOUT,
    ALMOST_ZERO,
    COMPARABLE,
    EQUAL_TORQUE,
    WHEEL_TOL,
    Outcome,
    Runs,
    Statement,
    about,
    aligned,
    lyapunov_balance,
    max_rate,
    rounded_intervals,
)
from eqv.metrics import energy_used

_s = Statement
_V = _A = "4.3.1"


# ----------------------------------------------------------------------------- 4.3.1, velocity law and CMG
def _vscmg_delta_until_18s(R: Runs) -> Outcome:
    near = R.near_zero("vel")
    ok = len(near) >= 2 and near[0][0] == 0.0 and about(near[-1][1], 18.0)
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
    ok = last is not None and last[1] >= r["t"][-1] and about(last[0], 5.0)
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
    peak = max_rate(r)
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
    n = aligned(a, v)
    return a["t"][:n], np.max(np.abs(a["gamma_dot"][:n] - v["gamma_dot"][:n]), axis=1), max_rate(v)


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
    n = aligned(a, c)
    m = a["t"][:n] >= t0
    e_a = energy_used(a["t"][:n][m], a["work_rate_abs"][:n][m])
    e_c = energy_used(c["t"][:n][m], c["work_rate_abs"][:n][m])
    ratio = e_a / e_c if e_c > 0 else math.inf
    return 1 / COMPARABLE <= ratio <= COMPARABLE, (
        f"energy (4.96) after the last delta ~ 0 interval (from {t0:g} s): acceleration law {e_a:.3g} J, CMG {e_c:.3g} J "
        f"(ratio {ratio:.3g})"
    )


#: The statements of 4.3.1 measured on runs, in the text's order.
STATEMENTS: tuple[Statement, ...] = (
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
)
