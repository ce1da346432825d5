"""The statements of section 4.3.2 (the null motions of Figs 4.7-4.12), each quoted with the evaluator
that measures it; assembled with the others in :mod:`eqv.lab.studies.chapter4_text`."""

from __future__ import annotations

import numpy as np

from eqv.lab.studies.chapter4_common import (
    ALMOST_ZERO,
    CLOSE_DEG,
    CMG_RATE_CAPABILITY,
    NEAR_ANGLE_DEG,
    SAME_ORDER,
    SMALL_RATE_SHARE,
    WHEEL_TOL,
    Outcome,
    Runs,
    Statement,
    about,
    aligned,
    err_deg,
    max_rate,
    max_u_s,
    wheel_dev,
)

_s = Statement
_N = "4.3.2"


# ----------------------------------------------------------------------------- 4.3.2, null motions
def _null1_delta_11s(R: Runs) -> Outcome:
    r = R.runs["null1"]
    low = np.flatnonzero(r["delta"] / R.delta_scale < R.delta_tol)
    t = float(r["t"][low[0]]) if low.size else None
    i = int(np.argmin(r["delta"]))
    detail = (
        f"delta first ~ 0 at {t:.1f} s" if t is not None else "delta never ~ 0"
    ) + f"; min delta {r['delta'][i]:.2e} (N m s)^6 at {r['t'][i]:.1f} s"
    return about(t, 11.0), detail


def _null1_reaches(R: Runs) -> Outcome:
    e = err_deg(R.runs["null1"], R.gamma_f["null1"])
    return e < 1.0, f"final max |gamma - gamma_f| = {e:.3g} deg (< 1 deg asked)"


def _null1_identical(R: Runs) -> Outcome:
    a, b = R.runs["null1"], R.runs["null1_cmg"]
    n = aligned(a, b)
    d = float(np.degrees(np.max(np.abs(a["gamma"][:n] - b["gamma"][:n]))))
    return d < 0.1, f"max |gamma_VSCMG - gamma_CMG| = {d:.2e} deg (< 0.1 deg asked)"


def _close_and_short(R: Runs, case: int, t: float | None) -> Outcome:
    v, c = (err_deg(R.runs[k], R.gamma_f[f"null{case}"], t) for k in (f"null{case}", f"null{case}_cmg"))
    when = "final" if t is None else f"at {t:g} s"
    return v < CLOSE_DEG < c, f"max gimbal error {when}: VSCMG {v:.2f} deg, CMG {c:.2f} deg"


def _small_rates(R: Runs, case: int) -> Outcome:
    g = max_rate(R.runs[f"null{case}"])
    lim = SMALL_RATE_SHARE * CMG_RATE_CAPABILITY
    return g < lim, f"max |gammadot| = {g:.3g} rad/s (< {lim:g} asked)"


def _null2_wheels_minimal(R: Runs) -> Outcome:
    d = wheel_dev(R.runs["null2"], R.Omega0)
    return 0 < d < WHEEL_TOL * R.Omega0, f"max |Omega - Omega0| = {d:.3g} rad/s"


def _torque_vs_cmg(R: Runs, case: int) -> Outcome:
    u, uc = max_u_s(R.runs[f"null{case}"]), max_u_s(R.runs["cmg"])
    ok = uc > 0 and u <= SAME_ORDER * uc
    return ok, f"max |u_s| = {u:.3g} N m; CMG RW feedback torque of the 4.3.1 maneuver {uc:.3g} N m"


def _null3_close_not_as(R: Runs) -> Outcome:
    e3, e2 = (err_deg(R.runs[k], R.gamma_f[k], 50.0) for k in ("null3", "null2"))
    return e2 < e3 < CLOSE_DEG, f"max gimbal error at 50 s: null-3 {e3:.2f} deg, null-2 {e2:.2f} deg"


def _null3_wheels_return(R: Runs) -> Outcome:
    r3, r2 = R.runs["null3"], R.runs["null2"]
    n = aligned(r3, r2)
    first = r3["t"][:n] <= 15.0
    like = float(np.max(np.abs(r3["Omega"][:n][first] - r2["Omega"][:n][first])))
    exc2 = float(np.max(np.abs(r2["Omega"][:n][first] - R.Omega0)))
    fin, exc3 = float(np.max(np.abs(r3["Omega"][-1] - R.Omega0))), wheel_dev(r3, R.Omega0)
    ok = like <= 0.2 * exc2 and fin <= 0.01 * R.Omega0 and fin <= 0.5 * exc3
    return ok, (
        f"0-15 s: max |Omega_3 - Omega_2| = {like:.3g} rad/s against null-2's excursion {exc2:.3g} rad/s; final "
        f"|Omega - Omega0| = {fin:.3g} rad/s, largest {exc3:.3g} rad/s"
    )


def _null3_torque_same_order(R: Runs) -> Outcome:
    u3, u2 = max_u_s(R.runs["null3"]), max_u_s(R.runs["null2"])
    return u3 <= SAME_ORDER * u2 and u2 <= SAME_ORDER * u3, f"max |u_s| null-3 {u3:.3g} N m, null-2 {u2:.3g} N m"


def _null4_wheels_more(R: Runs) -> Outcome:
    d4, d3 = (wheel_dev(R.runs[k], R.Omega0) for k in ("null4", "null3"))
    return d4 > d3, f"max |Omega - Omega0|: null-4 {d4:.3g} rad/s, null-3 (the previous simulation) {d3:.3g} rad/s"


def _null4_wheels_effective(R: Runs) -> Outcome:
    m = float(np.min(np.abs(R.runs["null4"]["Omega"])))
    return m >= 0.5 * R.Omega0, f"min |Omega| = {m:.3g} rad/s (>= Omega0 / 2 asked)"


def _null5_stall_far(R: Runs) -> Outcome:
    r = R.runs["null5"]
    e = err_deg(r, R.gamma_f["null5"])
    late = float(np.max(np.abs(r["gamma_dot"][r["t"] >= 0.5 * r["t"][-1]])))
    peak = max_rate(r)
    return e > 10.0 and late <= ALMOST_ZERO * peak, (
        f"final max gimbal error {e:.2f} deg (> 10 asked); max |gammadot| in the second half {late:.2e} rad/s, peak {peak:.3g} rad/s"
    )


def _null5_wheels_close(R: Runs) -> Outcome:
    d = wheel_dev(R.runs["null5"], R.Omega_f["null5"])
    return d < WHEEL_TOL * R.Omega0, f"max |Omega - Omega_f| = {d:.3g} rad/s"


def _null6_reversed_60s(R: Runs) -> Outcome:
    r, Of = R.runs["null6"], R.Omega_f["null6"]
    bad = np.max(np.abs(r["Omega"] - Of), axis=1) >= WHEEL_TOL * R.Omega0
    if bad[-1]:
        return False, "not all wheels reversed (within 5 % of Omega0) at the end"
    t_rev = float(r["t"][np.flatnonzero(bad)[-1] + 1]) if bad.any() else 0.0
    return about(t_rev, 60.0), f"every wheel within {100 * WHEEL_TOL:g} % of Omega0 of -Omega0 from {t_rev:.1f} s on"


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
    g = max_rate(R.runs["null6"])
    return g <= CMG_RATE_CAPABILITY, f"max |gammadot| = {g:.3g} rad/s (<= {CMG_RATE_CAPABILITY:g} asked)"


def _null6_torque_stronger(R: Runs) -> Outcome:
    u, uc = max_u_s(R.runs["null6"]), max_u_s(R.runs["cmg"])
    return u > uc, f"max |u_s| = {u:.3g} N m against the CMG RW feedback torque {uc:.3g} N m of the 4.3.1 maneuver"


#: The statements of 4.3.2 measured on runs, in the text's order.
STATEMENTS: tuple[Statement, ...] = (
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
