"""EQV equations of motion against MuJoCo: accelerations, non-working H, energy, trajectories."""

import mujoco
import numpy as np
import pytest

from eqv import dynamics as dy
from eqv import eigenfactors as ef
from eqv import models
from eqv.sim import simulate
from eqv.system import System

TREE = """<mujoco><option gravity="0 0 -9.81"/><worldbody>
 <body name="hub"><freejoint/><inertial pos="0.1 0 0" mass="3" fullinertia="1 0.8 0.6 0.1 0.05 0.02"/>
  <body name="a" pos="0.3 0 0"><joint type="hinge" axis="0 0 1"/><inertial pos="0.2 0 0" mass="1" diaginertia=".01 .02 .03"/>
   <body name="a2" pos="0.4 0 0"><joint type="ball"/><inertial pos="0.1 0.1 0" mass=".5" diaginertia=".01 .01 .02"/></body></body>
  <body name="b" pos="-0.3 0 0"><joint type="slide" axis="0 1 0"/><inertial pos="0 0 0" mass=".7" diaginertia=".01 .01 .01"/></body>
 </body></worldbody></mujoco>"""


def ball_chain(n):
    """A 3-D ball-joint chain (models.planar_chain) with real link inertias instead of the 1e-12 floor
    (point masses on ball joints leave the spin about each link axis with inertia 1e-12, M cond ~1e12)."""
    m = models.planar_chain([0.3] * n, joint="ball").compile()
    m.body_inertia[1:] = [0.01, 0.02, 0.015]
    return m


def _models():
    return {
        "three_link": (models.load("three_link"), "theta"),
        "forked_chain": (models.load("forked_chain"), "theta"),
        "ball_chain_20": (ball_chain(20), "q"),
        "free_tree": (mujoco.MjModel.from_xml_string(TREE), "q"),
    }


def _random_state(m, rng):
    from eqv.lab.check import random_state

    return random_state(m, rng)


@pytest.mark.parametrize("name", ["three_link", "forked_chain", "ball_chain_20", "free_tree"])
def test_eqv_acceleration_energy_and_H_against_mujoco(name):
    # tolerances: acceleration 1e-8 relative, eta^T H 1e-10 relative, energy 1e-10 relative
    m, coords = _models()[name]
    mech = System(m, coords=coords)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q, v = _random_state(m, rng)
        tau = rng.normal(size=m.nv)
        dd = mech.dynamics(q, v, tau)
        F = ef.eigenfactors(mech.mass(q))
        eta = ef.eqv_velocity(F, mech.to_x(v))
        r = dy.eqv_rates(mech, q, eta, F, tau)
        vdot = mech.from_x(r.acceleration(F, eta))
        assert np.abs(vdot - dd["qacc"]).max() <= 1e-8 * np.abs(dd["qacc"]).max()
        ref = dy.eqv_rates_reference(mech, q, eta, F, tau)  # compiled kernel vs numpy functions
        np.testing.assert_allclose(r.eta_dot, ref.eta_dot, rtol=1e-11, atol=1e-11 * np.abs(ref.eta_dot).max())
        np.testing.assert_allclose(r.C_dot, ref.C_dot, atol=1e-11 * max(1.0, np.abs(ref.C_dot).max()))
        H = dy.coriolis_H(mech, q, eta, F)
        assert abs(eta @ H) <= 1e-10 * np.linalg.norm(eta) * np.linalg.norm(H)
        assert abs(0.5 * eta @ eta - mech.kinetic_energy(q, v)) <= 1e-10 * mech.kinetic_energy(q, v)
        for method in ("spectral", "lu"):
            bm = dy.BaselineModel(mech, method)
            assert np.abs(bm.acceleration(0.0, q, v) - mech.dynamics(q, v)["qacc"]).max() <= 1e-10 * max(
                1.0, np.abs(dd["qacc"]).max()
            )


def test_mass_dot_matches_the_two_link_formula():
    # (3.60) in MuJoCo's relative angles: Mdot = -l1 l2 sin(q2) q2dot [[2, 1], [1, 0]]; five-point FD ~1e-12
    mech = System("two_link")
    rng = np.random.default_rng(6)
    l1, l2 = 0.5, 1 / np.sqrt(2)
    for _ in range(20):
        q, v = rng.uniform(-3, 3, 2), rng.normal(size=2) * 3
        exact = -l1 * l2 * np.sin(q[1]) * v[1] * np.array([[2.0, 1.0], [1.0, 0.0]])
        assert np.abs(mech.mass_dot(q, v) - exact).max() < 1e-11 * max(1, np.abs(v).max())


def test_ten_second_trajectory_and_tracked_factors():
    # EQV RK4 vs MuJoCo RK4 at dt = 0.005 over 10 s: both O(dt^4); agreement 1e-6. The integrated
    # eigenfactors stay within 1e-8 of eig(M(q(t))) up to order and sign.
    mech = System("three_link", coords="theta")
    eq = dy.EQVModel(mech)
    q0, _ = mech.initial_state()
    v0 = np.array([0.5, -0.3, 0.2])
    sol = simulate(eq, q0=q0, y0=eq.initial(q0, v0), dt=0.005, t_final=10.0, record_every=100)
    ref = simulate(mech, None, q0=q0, v0=v0, dt=0.005, t_final=10.0, record_every=100)
    assert np.abs(sol["q"] - ref["q"]).max() < 1e-6
    assert np.abs(np.array([eq.velocity(y) for y in sol["y"]]) - ref["v"]).max() < 1e-6
    for q, y in zip(sol["q"], sol["y"]):
        _, F = eq.layout.unpack(y)
        al = ef.align(ef.eigenfactors(mech.mass(q)), F)
        assert np.abs(al.S - F.S).max() < 1e-8 and np.abs(al.C - F.C).max() < 1e-8


def test_solve_ivp_and_rk4_on_a_ball_chain():
    # Against a tight DOP853 run (rtol 1e-11) RK4 must converge at >= 3rd order (error / 8 on halving dt),
    # and agree with MuJoCo's own RK4 to 1e-8 (both 4th order; the first manifold scheme was 2nd order).
    m = ball_chain(3)
    mech = System(m)
    eq = dy.EQVModel(mech)
    rng = np.random.default_rng(7)
    q0, v0 = _random_state(m, rng)
    y0 = eq.initial(q0, v0)
    b = simulate(
        eq, q0=q0, y0=y0, t_final=0.5, dt=0.5, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=np.array([0.0, 0.5])
    )
    dq = np.zeros(m.nv)
    errs = []
    for dt in (0.004, 0.002):
        a = simulate(eq, q0=q0, y0=y0, dt=dt, t_final=0.5, record_every=10_000)
        mujoco.mj_differentiatePos(m, dq, 1.0, b["q"][-1], a["q"][-1])
        errs.append(np.abs(dq).max())
    assert errs[1] < errs[0] / 8 or errs[1] < 1e-10
    ref = simulate(mech, None, q0=q0, v0=v0, dt=0.002, t_final=0.5, record_every=10_000)
    mujoco.mj_differentiatePos(m, dq, 1.0, ref["q"][-1], a["q"][-1])
    assert np.abs(dq).max() < 1e-8


def test_bad_inputs_raise():
    mech = System("two_link")
    eq = dy.EQVModel(mech)
    with pytest.raises(ValueError, match="finite"):
        eq.initial(np.array([np.nan, 0.0]), np.zeros(2))
    with pytest.raises(ValueError, match="shape"):
        eq.initial(np.zeros(3), np.zeros(2))
    empty = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><geom size='1'/></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="degrees of freedom"):
        System(empty)
    with pytest.raises(ValueError, match="coords"):
        System("two_link", coords="polar")
    with pytest.raises(ValueError, match="method"):
        dy.BaselineModel(mech, "cholesky")


def test_rkmk_stages_follow_mujocos_rk4_on_free_and_ball_joints():
    # MuJoCo 4's RK4 corrects ball/free stage velocities by dexp^-1 (RKMK); eqv.manifold does the same, so
    # the EQV model (rkmk = True) and MuJoCo's RK4 part only by round-off, where the flat quaternion RK4
    # was 4th order too but differed by 1.3e-4 in 1 s on a 12-link capsule ball chain
    from eqv.manifold import dexp_inv, rk4_rkmk

    r, w = np.array([[0.3, -0.2, 0.5]]), np.array([[1.0, 2.0, -0.5]])
    # dexp^-1 inverts dexp: d/ds exp(r + s dexp^-1(w)) at s = 0 equals exp(r) (0, w)
    q0 = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q0, r[0] / np.linalg.norm(r[0]), np.linalg.norm(r[0]))
    u = dexp_inv(r, w)[0]
    qa, qb = np.zeros(4), np.zeros(4)
    for qq, sgn in ((qa, 1), (qb, -1)):
        rr = r[0] + sgn * 1e-6 * u
        mujoco.mju_axisAngle2Quat(qq, rr / np.linalg.norm(rr), np.linalg.norm(rr))
    rate = (qa - qb) / 2e-6
    expect = np.zeros(4)
    mujoco.mju_mulQuat(expect, q0, np.r_[0.0, w[0]])
    np.testing.assert_allclose(rate, 0.5 * expect, atol=1e-8)
    m = mujoco.MjModel.from_xml_string(TREE)
    mech = System(m)
    bm = dy.BaselineModel(mech, "lu")
    rng = np.random.default_rng(3)
    q, v = _random_state(m, rng)
    m.opt.integrator, m.opt.timestep = mujoco.mjtIntegrator.mjINT_RK4, 2e-3
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, v
    for k in range(100):
        q, v = rk4_rkmk(bm, m, mech._qdot_maps[3], k * 2e-3, q, v, 2e-3)
        mujoco.mj_step(m, d)
    dq = np.zeros(m.nv)
    mujoco.mj_differentiatePos(m, dq, 1.0, d.qpos, q)
    assert np.abs(dq).max() < 1e-12 and np.abs(v - d.qvel).max() < 1e-11


def test_guarded_steps_take_a_nearly_degenerate_chain_in_velocity_form():
    # capsule links: eigenvalue gaps ~1e-7 max(lam); the integrated (3.31)-(3.36) are ill-conditioned there
    from eqv import corpus

    m = mujoco.MjModel.from_xml_string(corpus.capsule_ball_chain(8))
    mech = System(m, constraints=False)
    rng = np.random.default_rng(4)
    q0, v0 = _random_state(m, rng)
    eq = dy.EQVModel(mech)
    sol = simulate(eq, q0=q0, v0=v0, dt=1e-3, t_final=0.1, record_every=100)
    ref = simulate(mech, None, q0=q0, v0=v0, dt=1e-3, t_final=0.1, record_every=100)
    dq = np.zeros(m.nv)
    mujoco.mj_differentiatePos(m, dq, 1.0, ref["q"][-1], sol["q"][-1])
    assert np.abs(dq).max() < 1e-9 and np.abs(eq.velocity(sol["y"][-1]) - ref["v"][-1]).max() < 1e-9
    st = eq.stats()
    assert st["velocity_steps"] > 0 and st["min_gap"] < 1e-5
    _, F = eq.layout.unpack(sol["y"][-1])
    assert ef.factor_residual(F, mech.mass(sol["q"][-1])) < 1e-8  # factors continued from M(q)
