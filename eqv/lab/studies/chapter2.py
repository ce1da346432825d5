"""Chapter II studies: MRP feedback of a tumbling rigid body (2.3.4.1, 2.3.4.2) on MuJoCo.

Both studies run the same loop: the free-floating ``rigid_body`` model in MuJoCo (RK4), the MRP
attitude sigma taken from MuJoCo's quaternion as the short set (|sigma| <= 1, so the shadow switch
happens at |sigma| = 1), and the law evaluated at every Runge-Kutta stage. Inside each study the
same closed loop is integrated independently (Euler's equations (2.59) with the MRP kinematics
(2.41), switching to the shadow set (2.36) at |sigma| = 1 by a terminal event, scipy ``solve_ivp``
with rtol 1e-10) and compared with MuJoCo's trajectory.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from scipy.integrate import solve_ivp

from controllers.mrp import MRPRegulator, SaturatedMRP, linear_design, mrp_lyapunov, mrp_lyapunov_rate, mrp_regulator, mrp_saturated
from eqv import attitude as att
from eqv.sim import simulate
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, register
from eqv.system import System

Law = Callable[[np.ndarray, np.ndarray], np.ndarray]

TABLE_2_1: dict[str, Any] = {
    "inertia": [140.0, 100.0, 80.0],
    "sigma0": [0.6, -0.4, 0.2],
    "omega0": [0.7, 0.2, -0.15],
    "P": [18.67, 2.67, 10.67],
    "K": 7.11,
}


def _laws(params: dict[str, Any]) -> tuple[Any, Law]:
    """The study's law for the MuJoCo loop (with located kinks if it has any) and as a plain function."""
    K, P = float(params["K"]), np.asarray(params["P"], float)
    if "u_max" in params:
        u_max = float(params["u_max"])
        return SaturatedMRP(K=K, P=P, u_max=u_max), lambda s, w: mrp_saturated(s, w, K=K, P=P, u_max=u_max)
    return MRPRegulator(K=K, P=P), lambda s, w: mrp_regulator(s, w, K=K, P=P)


class RigidBodyLoop:
    """An MRP attitude law as a MuJoCo generalised force on the free joint's rotational dofs.

    sigma is the MRP set of MuJoCo's quaternion beta chosen at the start of each step: the
    original set beta_i / (1 + beta_0) (2.31) while beta_0 >= 0, the shadow set -beta_i / (1 - beta_0)
    (2.35) otherwise, so the switch happens where |sigma| crosses 1 and the law keeps one set over
    every Runge-Kutta stage of a step (the loop splits steps at the switch; see
    :class:`eqv.sim.SwitchedLaw`). At a step's start this is ``attitude.mrp_from_quat`` (tested).
    """

    def __init__(self, system: System, law: Law) -> None:
        self.law, self.tau, self.shadow = law, np.zeros(system.nv), False
        self._own_switch = getattr(law, "switch_function", None)
        self._own_select = getattr(law, "select", None)

    def switch_function(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        # beta_0 = 0 exactly where |sigma| = 1; plus the law's own kinks (e.g. saturation)
        if self._own_switch is None:
            return q[3:4]
        return np.r_[q[3], self._own_switch(self.sigma(q), v[3:6])]

    def select(self, q: np.ndarray, v: np.ndarray) -> None:
        self.shadow = bool(q[3] < 0)
        if self._own_select is not None:
            self._own_select(self.sigma(q), v[3:6])

    def sigma(self, q: np.ndarray) -> np.ndarray:
        b0 = q[3]
        return -q[4:7] / (1.0 - b0) if self.shadow else q[4:7] / (1.0 + b0)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        self.tau[3:6] = self.law(self.sigma(q), v[3:6])  # body-frame torque = rotational generalised force
        return self.tau


def independent_loop(inertia: np.ndarray, law: Law, sigma0: np.ndarray, omega0: np.ndarray,
                     t_eval: np.ndarray, *, rtol: float = 1e-10, atol: float = 1e-12) -> dict[str, np.ndarray]:
    """The same closed loop by Euler's equations (2.59) + MRP kinematics (2.41) with shadow switching.

    Returns ``sigma``, ``omega`` at ``t_eval`` and the switch times.
    """
    I = np.asarray(inertia, float)
    I_inv = np.linalg.inv(I)

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        s, w = x[:3], x[3:]
        u = law(s, w)
        return np.r_[0.25 * att.mrp_B(s) @ w,  # (2.41)
                     I_inv @ (-np.cross(w, I @ w) + u)]  # (2.59)

    def outside(t: float, x: np.ndarray) -> float:
        return float(x[:3] @ x[:3]) - 1.0

    outside.terminal, outside.direction = True, 1.0
    x = np.r_[att.mrp_switch(np.asarray(sigma0, float)), omega0]
    t0, t_end = float(t_eval[0]), float(t_eval[-1])
    sig, om = np.zeros((len(t_eval), 3)), np.zeros((len(t_eval), 3))
    switches: list[float] = []
    while True:
        sol = solve_ivp(rhs, (t0, t_end), x, method="DOP853", rtol=rtol, atol=atol, events=outside,
                        dense_output=True)
        if not sol.success:
            raise RuntimeError(f"independent integration failed at t = {sol.t[-1]:.6g}: {sol.message}")
        t1 = float(sol.t[-1])
        mask = (t_eval >= t0) & (t_eval <= t1)
        xs = sol.sol(t_eval[mask])
        sig[mask], om[mask] = xs[:3].T, xs[3:].T
        if sol.status != 1:
            break
        x = sol.y[:, -1].copy()
        x[:3] = att.mrp_shadow(x[:3])  # (2.36): same attitude, |sigma^S| = 1 / |sigma|
        switches.append(t1)
        t0 = t1
    return {"sigma": sig, "omega": om, "switch_times": np.asarray(switches)}


def _run_loop(params: dict[str, Any], ctx: Context) -> tuple[System, dict[str, np.ndarray], dict[str, np.ndarray]]:
    I = np.diag(np.asarray(params["inertia"], float)) if np.ndim(params["inertia"]) == 1 else np.asarray(params["inertia"], float)
    system = System("rigid_body", inertia=params["inertia"], sigma0=params["sigma0"], omega0=params["omega0"],
                    timestep=params["dt"])
    law, plain = _laws(params)
    K = float(params["K"])

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, data: Any) -> dict[str, Any]:
        s, w, u = att.mrp_from_quat(q[3:7]), v[3:6], tau[3:6]
        return {"sigma": s, "omega": w, "u": u, "quat": q[3:7],
                "V": mrp_lyapunov(s, w, K=K, inertia=I), "Vdot": mrp_lyapunov_rate(s, w, u, K=K),
                "Phi": att.principal_angle(q[3:7])}

    traj = simulate(system, RigidBodyLoop(system, law), t_final=params["t_final"], dt=params["dt"],
                    record_every=params["record_every"], signals=signals, sinks=ctx.sinks_for("mujoco"),
                    progress=ctx.progress, label="mujoco")
    arrays = {k: traj[k] for k in ("sigma", "omega", "u", "V", "Vdot", "Phi", "quat")}
    arrays["t"] = traj.t
    ind = independent_loop(I, plain, np.asarray(params["sigma0"], float), np.asarray(params["omega0"], float), traj.t)
    return system, arrays, ind


def _compare(arrays: dict[str, np.ndarray], ind: dict[str, np.ndarray]) -> dict[str, float]:
    q_ind = att.quat_from_mrp(ind["sigma"])
    ang = att.attitude_error_angle(arrays["quat"], q_ind)
    return {"max_attitude_difference_rad": float(np.max(ang)),
            "max_omega_difference": float(np.max(np.linalg.norm(arrays["omega"] - ind["omega"], axis=1)))}


def _switch_count(sigma: np.ndarray) -> int:
    # a shadow switch flips sigma from |sigma| = 1 to the antipodal point: a jump of about 2
    return int(np.sum(np.linalg.norm(np.diff(sigma, axis=0), axis=1) > 1.0))


def _extrema(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local extrema of a sampled signal, refined by a parabola through the three samples."""
    i = np.where((np.abs(x[1:-1]) >= np.abs(x[:-2])) & (np.abs(x[1:-1]) > np.abs(x[2:]))
                 & (np.sign(x[1:-1]) == np.sign(x[:-2])) & (np.sign(x[1:-1]) == np.sign(x[2:])))[0] + 1
    y0, y1, y2 = x[i - 1], x[i], x[i + 1]
    h = t[1] - t[0]
    den = y0 - 2 * y1 + y2
    off = np.where(den != 0, 0.5 * (y0 - y2) / np.where(den != 0, den, 1), 0.0)
    return t[i] + off * h, y1 - 0.25 * (y0 - y2) * off


def _zero_crossings(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    i = np.where(np.sign(x[:-1]) * np.sign(x[1:]) < 0)[0]
    return t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])


def measure_decay(t: np.ndarray, sigma: np.ndarray, omega: np.ndarray, *, start: float,
                  floor: float = 1e-9) -> dict[str, list[float]]:
    """Measured decay times T_i and damped frequencies w_d,i of the closed loop, per axis.

    Method: in the near-linear regime (t >= ``start``, after the last time |sigma| > 0.2), each
    sigma_i is a damped sinusoid A exp(-t/T) cos(w_d t + phi). T_i is minus the inverse slope of a
    least-squares line through ln|sigma_i| at its extrema; w_d,i = pi / (mean spacing of the zero
    crossings of sigma_i). Extrema below ``floor`` (integration noise) are ignored. For comparison
    with the dissertation's Fig 2.5(iv), ``T_eps`` is the same fit on ln eps_i, eps_i = sqrt(sigma_i^2 +
    omega_i^2) (2.84), through its local maxima.
    """
    out: dict[str, list[float]] = {"T": [], "omega_d": [], "T_eps": [], "n_extrema": []}
    keep = t >= start
    tt = t[keep]
    for i in range(3):
        x = sigma[keep, i]
        te, ye = _extrema(tt, x)
        ok = np.abs(ye) > floor
        te, ye = te[ok], ye[ok]
        slope = np.polyfit(te, np.log(np.abs(ye)), 1)[0] if len(te) >= 2 else np.nan
        zc = _zero_crossings(tt, x)
        zc = zc[zc <= (te[-1] if len(te) else tt[-1])]
        wd = math.pi / np.mean(np.diff(zc)) if len(zc) >= 2 else np.nan
        eps = np.sqrt(sigma[keep, i] ** 2 + omega[keep, i] ** 2)  # (2.84)
        pk = np.where((eps[1:-1] > eps[:-2]) & (eps[1:-1] >= eps[2:]) & (eps[1:-1] > floor))[0] + 1
        slope_eps = np.polyfit(tt[pk], np.log(eps[pk]), 1)[0] if len(pk) >= 2 else np.nan
        out["T"].append(float(-1 / slope))
        out["omega_d"].append(float(wd))
        out["T_eps"].append(float(-1 / slope_eps))
        out["n_extrema"].append(int(len(te)))
    return out


def _pct(a: float, b: float) -> float:
    return 100.0 * (a - b) / b


def run_tumble(params: dict[str, Any], ctx: Context) -> StudyResult:
    """mrp-tumble: decay times and damped frequencies of (2.71) vs the linear design (Table 2.2)."""
    system, arrays, ind = _run_loop(params, ctx)
    t, sigma, omega = arrays["t"], arrays["sigma"], arrays["omega"]
    lin = linear_design(np.asarray(params["inertia"], float), K=float(params["K"]), P=np.asarray(params["P"], float))
    big = np.where(np.linalg.norm(sigma, axis=1) > 0.2)[0]
    start = float(t[big[-1]]) if len(big) else 0.0
    meas = measure_decay(t, sigma, omega, start=start)
    cmp = _compare(arrays, ind)
    n_sw = _switch_count(sigma)
    ref = {"T_measured": [14.71, 76.92, 14.71], "T_predicted": [15.00, 75.00, 15.00],
           "omega_d_measured": [0.0938, 0.1326, 0.1343], "omega_d_predicted": [0.0909, 0.1326, 0.1333],
           "tumbles_through_180deg": True}
    dev_T = [_pct(a, b) for a, b in zip(meas["T"], lin.T)]
    dev_w = [_pct(a, b) for a, b in zip(meas["omega_d"], lin.omega_d)]
    metrics = {
        "T_measured": meas["T"], "T_predicted": lin.T.tolist(), "T_percent_difference": dev_T,
        "T_eps_fit": meas["T_eps"],
        "omega_d_measured": meas["omega_d"], "omega_d_predicted": lin.omega_d.tolist(),
        "omega_d_percent_difference": dev_w, "omega_n_predicted": lin.omega_n.tolist(),
        "zeta_predicted": lin.zeta.tolist(), "fit_window_start_s": start, "extrema_used": meas["n_extrema"],
        "shadow_switches": n_sw, "independent_switch_times_s": ind["switch_times"].tolist(),
        "max_principal_angle_deg": float(np.degrees(arrays["Phi"].max())),
        "max_abs_u": float(np.abs(arrays["u"]).max()),
        **cmp,
    }
    checks = [
        Check("decay times within 4 % of the linear prediction", bool(np.all(np.abs(dev_T) <= 4.0)),
              f"percent differences {np.round(dev_T, 2).tolist()}"),
        Check("damped frequencies within 4 % of the linear prediction", bool(np.all(np.abs(dev_w) <= 4.0)),
              f"percent differences {np.round(dev_w, 2).tolist()}"),
        Check("tumbles through 180 deg and switches to the shadow set", n_sw >= 1,
              f"{n_sw} switch(es); max principal angle {metrics['max_principal_angle_deg']:.2f} deg"),
        Check("MuJoCo agrees with the independent integration to 1e-6",
              cmp["max_attitude_difference_rad"] <= 1e-6 and cmp["max_omega_difference"] <= 1e-6,
              f"attitude {cmp['max_attitude_difference_rad']:.2e} rad, omega {cmp['max_omega_difference']:.2e} rad/s"),
    ]
    rows = []
    for i in range(3):
        rows.append(Row(f"T_{i + 1} measured (s)", meas["T"][i], ref["T_measured"][i], f"prediction {lin.T[i]:.3f}"))
    for i in range(3):
        rows.append(Row(f"w_d{i + 1} measured (rad/s)", meas["omega_d"][i], ref["omega_d_measured"][i],
                        f"prediction {lin.omega_d[i]:.4f}"))
    rows += [Row("shadow switches", n_sw, ">= 1 (tumble through 180 deg)"),
             Row("max |MuJoCo - independent| attitude (rad)", cmp["max_attitude_difference_rad"], None),
             Row("max |MuJoCo - independent| omega (rad/s)", cmp["max_omega_difference"], None)]
    traj = {k: v for k, v in arrays.items()}
    traj["eps"] = np.sqrt(sigma**2 + omega**2)
    traj["ind_sigma"], traj["ind_omega"] = ind["sigma"], ind["omega"]
    return StudyResult(metrics, ref, checks, traj, rows)


def run_saturated(params: dict[str, Any], ctx: Context) -> StudyResult:
    """mrp-saturated: the saturated law (2.88) with u_max = 1 N m per axis (Fig 2.6)."""
    system, arrays, ind = _run_loop(params, ctx)
    t, sigma, omega, u, Vdot = (arrays[k] for k in ("t", "sigma", "omega", "u", "Vdot"))
    u_max = float(params["u_max"])
    dt_rec = float(t[1] - t[0])
    sat = np.any(np.abs(u) >= u_max * (1 - 1e-12), axis=1)
    t_sat_end = float(t[np.where(sat)[0][-1]]) if sat.any() else 0.0
    err = np.linalg.norm(sigma, axis=1) + np.linalg.norm(omega, axis=1)
    above = np.where(err >= 1e-3)[0]
    t_rest = float(t[above[-1] + 1]) if len(above) and above[-1] + 1 < len(t) else float("nan")
    pos = Vdot > 0
    t_vdot_pos = float(np.sum(pos[:-1]) * dt_rec)
    n_tumbles = _switch_count(sigma)  # each tumble passes 180 deg once
    sat_fraction_100 = float(np.mean(sat[t <= 100.0]))
    cmp = _compare(arrays, ind)
    metrics = {
        "tumbles": n_tumbles, "time_control_leaves_saturation_s": t_sat_end,
        "fraction_saturated_first_100s": sat_fraction_100, "time_with_Vdot_positive_s": t_vdot_pos,
        "time_error_below_1e-3_s": t_rest, "final_sigma_norm": float(np.linalg.norm(sigma[-1])),
        "final_omega_norm": float(np.linalg.norm(omega[-1])), "max_abs_u": float(np.abs(u).max()),
        "independent_switch_times_s": ind["switch_times"].tolist(), **cmp,
    }
    ref = {"tumbles": "about five", "saturated": "controls mostly saturated for the first ~100 s",
           "Vdot_positive": "intervals with Vdot > 0 while rotating toward 180 deg", "comes_to_rest": True}
    tol_ind = float(params["independent_tolerance"])
    checks = [
        Check("|u_i| <= u_max throughout", bool(np.abs(u).max() <= u_max * (1 + 1e-12)),
              f"max |u_i| = {np.abs(u).max():.12g} N m"),
        Check("comes to rest: |sigma| + |omega| < 1e-3 within the run", bool(np.isfinite(t_rest)),
              f"below 1e-3 from t = {t_rest:.1f} s; final {err[-1]:.2e}"),
        Check("tumbles several times before rest (dissertation: about five)", 3 <= n_tumbles <= 7,
              f"{n_tumbles} tumbles through 180 deg (shadow switches)"),
        Check("intervals with Vdot > 0 exist", t_vdot_pos > 0, f"total {t_vdot_pos:.1f} s with Vdot > 0"),
        Check(f"MuJoCo agrees with the independent integration to {tol_ind:g}",
              cmp["max_attitude_difference_rad"] <= tol_ind and cmp["max_omega_difference"] <= tol_ind,
              f"attitude {cmp['max_attitude_difference_rad']:.2e} rad, omega {cmp['max_omega_difference']:.2e} rad/s"),
    ]
    rows = [Row("tumbles before rest", n_tumbles, "about five"),
            Row("control leaves saturation (s)", t_sat_end, "~100"),
            Row("fraction of first 100 s saturated", sat_fraction_100, "mostly"),
            Row("time with Vdot > 0 (s)", t_vdot_pos, "> 0 (intervals)"),
            Row("|sigma| + |omega| < 1e-3 from (s)", t_rest, None),
            Row("max |MuJoCo - independent| attitude (rad)", cmp["max_attitude_difference_rad"], None)]
    traj = dict(arrays)
    traj["ind_sigma"], traj["ind_omega"] = ind["sigma"], ind["omega"]
    return StudyResult(metrics, ref, checks, traj, rows)


register(Study(
    name="mrp-tumble", ref="2.3.4.1, Table 2.1, Fig 2.5, Table 2.2",
    summary="MRP regulator (2.71) stops a tumbling body; decay times/frequencies vs the linear design",
    params={**TABLE_2_1, "dt": 0.01, "t_final": 300.0, "record_every": 10},
    run=run_tumble, figures=("2.5",)))

register(Study(
    name="mrp-saturated", ref="2.3.4.2, Fig 2.6",
    summary="saturated MRP law (2.88), u_max = 1 N m: tumbles, saturation, Vdot > 0 intervals",
    params={**TABLE_2_1, "u_max": 1.0, "dt": 0.01, "t_final": 800.0, "record_every": 10,
            "independent_tolerance": 1e-6},
    run=run_saturated, figures=("2.6",)))
