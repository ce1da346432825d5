"""Tests of the chapter-4 closed loop (eqv.vscmg.closed_loop, eqv.vscmg.velocity_level) and of the
chapter's studies (eqv/lab/studies/chapter4.py and vscmg_velocity, vscmg_acceleration, vscmg_null): the
velocity-level model, the laws on MuJoCo (short runs), the registered studies and their bad-input
handling. Long (500 s) runs are the studies themselves."""

from __future__ import annotations

import numpy as np
import pytest

from eqv.lab.studies import load_all
from eqv.lab.studies.registry import Context
from eqv.vscmg import (
    Plant,
    VSCMGParams,
    gimbal_frames,
    make_plant,
    omega_dot,
    run_mujoco,
    run_velocity_level,
    start_state,
    velocity_law,
    velocity_level_rhs,
)

CTX = Context(progress=False)
STUDIES = load_all()


@pytest.fixture(scope="module")
def plant() -> Plant:
    return make_plant()


def _params(name: str, **over) -> dict:
    return {**STUDIES[name].params, **over}


def _velocity_law(plant: Plant, p: dict):
    return velocity_law(plant.params, K=p["K"], P=p["P"], Ws0=p["Ws0"], Wg=p["Wg"], mu=p["mu"], h_bar=p["h_bar"])


def _velocity_level(plant: Plant, law, p: dict) -> dict:
    return run_velocity_level(
        plant.params,
        law,
        sigma0=p["sigma0"],
        omega0=p["omega0"],
        gamma0=np.radians(p["gamma0_deg"]),
        Omega0=np.full(4, 14.4),
        t_final=p["t_final"],
        dt=p["dt"],
        record_every=p["record_every"],
        K=p["K"],
        P=p["P"],
    )


def test_registered() -> None:
    names = {"vscmg-velocity", "vscmg-acceleration", *(f"vscmg-null-{i}" for i in range(1, 7))}
    assert names <= set(STUDIES)
    for n in names:
        s = STUDIES[n]
        assert s.ref.startswith("4.") and s.figures and isinstance(s.params, dict)


def test_velocity_level_rhs_is_4_38_without_transverse_and_gimbal_inertia(plant: Plant) -> None:
    # the eqv.vscmg model (independently written (4.38)) with J_t = J_g = 1e-13 differs from the J_t = J_g = 0
    # model by O(1e-13) relative: agreement to 1e-10 shows the velocity-level RHS is (4.38) with those terms dropped
    rng = np.random.default_rng(3)
    par = plant.params
    tiny = VSCMGParams(I_s=par.I_s, g_g=par.g_g, g_s0=par.g_s0, J_s=par.J_s, J_t=1e-13, J_g=1e-13, I_Ws=par.J_s)
    for _ in range(50):
        w, g, gd, Om, Od = (
            rng.normal(size=3) * 0.2,
            rng.uniform(-3, 3, 4),
            rng.normal(size=4),
            rng.uniform(5, 20, 4),
            rng.normal(size=4),
        )
        ref = omega_dot(tiny, w, g, gd, Om, np.zeros(4), Od)
        gs, gt, gg = gimbal_frames(par, g)
        ours = velocity_level_rhs(np.asarray(par.I_s), np.asarray(par.J_s), gs, gt, gg, w, Om, gd, Od)
        assert np.linalg.norm(ours - ref) < 1e-10 * np.linalg.norm(ref)


def test_velocity_level_run_obeys_lyapunov_design(plant: Plant) -> None:
    # with J_t = J_g = 0 the regulator constraint gives Vdot = -omega^T P omega exactly (4.58)-(4.61); the
    # RK4 run (dt 0.02, 5 s) must satisfy V(t) - V(0) = int Vdot dt to the quadrature error (trapezoid, ~1e-7)
    p = _params("vscmg-velocity", t_final=5.0, dt=0.02, record_every=1)
    law = _velocity_law(plant, p)
    r = _velocity_level(plant, law, p)
    Vd = r["Vdot_design"]
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (Vd[1:] + Vd[:-1]) * np.diff(r["t"]))])
    assert np.max(np.abs(r["V"] - r["V"][0] - integral)) < 1e-6 * r["V"][0]
    assert r["V"][-1] < 0.95 * r["V"][0]
    assert np.max(np.linalg.norm(r["L_a"] - r["L_r"], axis=1) / np.linalg.norm(r["L_r"], axis=1)) < 1e-12


def test_velocity_law_on_mujoco_short(plant: Plant) -> None:
    # 3 s on MuJoCo: the commanded torque equals L_r (weighted pseudo-inverse, 1e-12), no external torque so the
    # inertial angular momentum is conserved (RK4 at dt 0.01 through the start-up transient: 1e-8 relative; the
    # studies' dt 0.05 gives ~1e-6, reported as a metric), and MuJoCo stays close to the velocity-level model
    # (the neglected J_t, J_g and the servo lag: |d sigma| < 1e-2)
    p = _params("vscmg-velocity", t_final=3.0, dt=0.01, record_every=10)
    law = _velocity_law(plant, p)
    q0, v0 = start_state(
        plant, law, sigma0=p["sigma0"], omega0=p["omega0"], gamma0=np.radians(p["gamma0_deg"]), Omega0=np.full(4, 14.4)
    )
    r = run_mujoco(
        plant,
        law,
        q0,
        v0,
        t_final=p["t_final"],
        dt=p["dt"],
        record_every=p["record_every"],
        servo_gain=p["servo_gain"],
        label="vscmg",
    )
    for k in (
        "t",
        "sigma",
        "omega",
        "gamma",
        "gamma_dot",
        "Omega",
        "L_r",
        "L_a",
        "u_s",
        "u_g",
        "delta",
        "O",
        "work_rate_abs",
    ):
        assert k in r and np.all(np.isfinite(r[k]))
    assert np.max(np.linalg.norm(r["L_a"] - r["L_r"], axis=1) / np.linalg.norm(r["L_r"], axis=1)) < 1e-12
    H = r["H_N"]
    assert np.max(np.linalg.norm(H - H[0], axis=1)) < 1e-8 * np.linalg.norm(H[0])
    ideal = _velocity_level(plant, law, p)
    assert np.max(np.abs(ideal["sigma"] - r["sigma"])) < 1e-2


def test_null_motion_1_equals_cmg_and_stays_in_null_space() -> None:
    res = STUDIES["vscmg-null-1"].run(_params("vscmg-null-1", t_final=8.0), CTX)
    checks = {c.name: c for c in res.checks}
    assert checks["commanded motion lies in the null space of [Q]"].passed
    assert res.metrics["vscmg"]["max_null_residual"] < 1e-9
    assert np.max(np.abs(res.runs["vscmg"]["gamma"] - res.runs["cmg"]["gamma"])) < 1e-9
    assert np.max(np.abs(res.runs["vscmg"]["Omega"] - 14.4)) < 1e-9  # the RW mode is not used
    assert res.metrics["vscmg"]["max_hub_omega_rad_s"] <= res.metrics["vscmg"]["omega_bound_rad_s"]


def test_wheel_speed_limit_is_reported_not_clipped() -> None:
    res = STUDIES["vscmg-velocity"].run(_params("vscmg-velocity", t_final=1.0, wheel_speed_limit=15.0), CTX)
    sat = res.metrics["vscmg"]["wheel_saturation"]
    assert sat["saturated"] and sat["max_abs_Omega"] > 15.0 and sat["first_time"] < 1.0
    assert np.max(np.abs(res.runs["vscmg"]["Omega"])) > 15.0  # the law ran on unclipped
    exceeded = [c for c in res.checks if c.kind == "limit" and c.status == "exceeded"]
    assert exceeded and all("SATURATION" in c.detail and c.ok for c in exceeded)  # reported, not a failure


@pytest.mark.parametrize(
    "name,over,match",
    [
        ("vscmg-velocity", {"dt": -0.1}, "dt"),
        ("vscmg-velocity", {"wheel_speed_limit": 0.0}, "wheel_speed_limit"),
        ("vscmg-null-2", {"a_RW": 0.5}, "a_RW"),
    ],
)
def test_bad_parameters(name: str, over: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        STUDIES[name].run(_params(name, **over), CTX)


def test_velocity_level_model_shadow_switch_and_velocity_type_laws(plant: Plant) -> None:
    from eqv.attitude import mrp_shadow
    from eqv.vscmg import VelocityLevelModel, acceleration_law

    p = _params("vscmg-velocity")
    model = VelocityLevelModel(plant.params, _velocity_law(plant, p))
    y = model.state([0.9, 0.5, 0.0], [0.01, 0.0, 0.0], np.zeros(4), np.full(4, 14.4))
    y2 = model.after_step(0.0, np.zeros(0), y)
    assert np.array_equal(y2[:3], mrp_shadow(y[:3])) and np.linalg.norm(y2[:3]) < 1.0  # (2.36) when |sigma| > 1
    assert np.array_equal(y2[3:], y[3:]) and np.array_equal(y[:3], [0.9, 0.5, 0.0])  # y itself is not changed
    inside = model.state([0.1, 0.2, 0.3], np.zeros(3), np.zeros(4), np.full(4, 14.4))
    assert model.after_step(0.0, np.zeros(0), inside) is inside
    acc = VelocityLevelModel(
        plant.params, acceleration_law(plant.params, K=1.7, P=[13.13, 13.04, 15.08], K_gd=1.0, Ws0=2.0, Wg=1.0, mu=1e-9)
    )
    with pytest.raises(ValueError, match="velocity-type"):
        acc.rhs(0.0, np.zeros(0), inside)


def test_velocity_study_without_the_velocity_level_model_keeps_the_mujoco_runs() -> None:
    """ideal = false (Monte Carlo sweeps) drops the velocity-level model and its checks; the MuJoCo runs'
    metrics are the same numbers, and the pseudo-inverse identity is still checked on MuJoCo's commands."""
    study = STUDIES["vscmg-velocity"]
    both = study.run(_params("vscmg-velocity", t_final=6.0), CTX)
    mujoco = study.run(_params("vscmg-velocity", t_final=6.0, ideal=False), CTX)
    assert mujoco.metrics["vscmg"] == both.metrics["vscmg"] and mujoco.metrics["cmg"] == both.metrics["cmg"]
    assert "ideal" not in mujoco.metrics and "ideal_vs_mujoco" not in mujoco.metrics
    assert list(mujoco.runs) == ["vscmg", "cmg"] and list(both.runs) == ["vscmg", "ideal", "cmg"]
    names = [c.name for c in mujoco.checks]
    assert names[0].startswith("weighted pseudo-inverse") and "(velocity-level model)" not in mujoco.checks[0].detail
    assert [c.name for c in both.checks if c.name not in names] == [
        "velocity-level model: V - V(0) = int -omega^T P omega dt (4.49)"
    ]
