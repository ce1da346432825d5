"""The analytic VSCMG spacecraft model (eqv.vscmg.model) and its bridge (eqv.vscmg.bridge) against MuJoCo's
multibody spacecraft.

Tolerances (and why):
* omega-dot, motor torques, mass matrix, angular momentum: 1e-9 relative (acceptance of issue 4);
  both sides are direct linear algebra; measured worst over 200 + 3 x 100 samples: omega-dot 1.2e-13,
  motor torques 1.3e-13, joint accelerations 2.2e-12, (4.36) vs M 1.8e-15, H 9.4e-15.
* kinetic energy: 1e-12 relative (acceptance); measured 3.1e-15.
* power (4.40), the signed work rate T-dot: 1e-9 relative to the sum of the |power| terms, against a Richardson-extrapolated
  central difference of MuJoCo's kinetic energy along MuJoCo's own accelerations (error O(h^4),
  h = 1e-3, measured 7e-11).
* Euler's equation H-dot = L for the analytic model alone (Table 4.1's J_t, J_g and J_t = J_g = 0,
  which MuJoCo cannot build): 1e-9 relative, Richardson central differences, measured 4e-12.
* 100 s run: MuJoCo RK4, dt = 0.01, controller evaluated at every RK4 stage (eqv.sim.simulate);
  inertial angular momentum to 1e-8 relative (measured 1.3e-13; 3.0e-13 at dt = 0.005: this drive
  keeps gimbal rates below 0.26 rad/s, far gentler than the notes' drift table), integral of (4.40)
  (composite Simpson over the recorded states) against the change of (4.39) to 1e-6 relative
  (measured 1.2e-12).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from eqv import models
from eqv import vscmg as V
from eqv.sim import simulate
from eqv.spacecraft import spacecraft_vscmg
from eqv.system import System

N_SAMPLES = 200


def _model(**kw) -> mujoco.MjModel:
    return spacecraft_vscmg(**kw).compile()


@pytest.fixture(scope="module")
def sc() -> V.SpacecraftVSCMG:
    return V.SpacecraftVSCMG(models.load("spacecraft_vscmg"))


def _random_axes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    g = rng.normal(size=(n, 3))
    g /= np.linalg.norm(g, axis=1)[:, None]
    s = np.cross(g, rng.normal(size=(n, 3)))
    s /= np.linalg.norm(s, axis=1)[:, None]
    return g, s


def _general(rng: np.random.Generator, n: int) -> V.SpacecraftVSCMG:
    """A random non-pyramid cluster with unequal, realisable inertias and a full hub inertia."""
    g, s = _random_axes(rng, n)
    A = rng.normal(size=(3, 3))
    I_s = A @ A.T + 20 * np.eye(3)
    I_Ws = rng.uniform(0.05, 0.2, n)
    I_Wt = I_Ws * rng.uniform(0.5, 0.8, n)
    I_Gs = rng.uniform(0.01, 0.03, n)
    I_Gt = rng.uniform(0.02, 0.04, n)
    I_Gg = I_Gt + rng.uniform(-0.5, 0.5, n) * I_Gs
    m = _model(
        I_s=I_s,
        gimbal_axes=g,
        spin_axes=s,
        J_s=I_Ws + I_Gs,
        I_Ws=I_Ws,
        I_Wt=I_Wt,
        J_t=I_Wt + I_Gt,
        J_g=I_Wt + I_Gg,
        gamma0=np.zeros(n),
        Omega0=10.0,
    )
    return V.SpacecraftVSCMG(m)


def _samples(sc: V.SpacecraftVSCMG, rng: np.random.Generator, k: int):
    n = sc.N
    for _ in range(k):
        sigma = rng.uniform(-1, 1, 3) * 0.6
        omega = rng.normal(size=3) * 0.5
        gamma = rng.uniform(-np.pi, np.pi, n)
        gd = rng.normal(size=n)
        Om = rng.uniform(-100, 100, n)
        q, v = sc.state_to_mujoco(
            sigma, omega, gamma, gd, Om, wheel_angles=rng.uniform(-np.pi, np.pi, n), velocity=rng.normal(size=3)
        )
        yield q, v, sc.read_state(q, v), rng.normal(size=n), rng.normal(size=n) * 3, rng.normal(size=3)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(b), 1e-300))


def _mujoco_qacc(
    model: mujoco.MjModel, q: np.ndarray, v: np.ndarray, u_g, u_s, L_B, sc: V.SpacecraftVSCMG
) -> np.ndarray:
    """Independent MuJoCo forward dynamics: motors through ctrl, L as a world-frame xfrc_applied torque."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = q, v
    n = sc.N
    d.ctrl[:n], d.ctrl[n:] = u_g, u_s  # actuator order: gimbal0..N-1 motors, then wheel motors
    mujoco.mj_kinematics(model, d)
    d.xfrc_applied[sc.hub_body, 3:] = d.xmat[sc.hub_body].reshape(3, 3) @ L_B
    mujoco.mj_forward(model, d)
    return d.qacc.copy()


# ----------------------------------------------------------------------------- parameters, frames
def test_pyramid_frames_right_handed_and_rotate_about_gimbal_axis():
    p = V.VSCMGParams.pyramid()
    gamma = np.random.default_rng(1).uniform(-4, 4, (7, 4))
    Gs, Gt, Gg = V.gimbal_frames(p, gamma)
    assert Gs.shape == Gt.shape == Gg.shape == (7, 4, 3)  # rows: row i = unit vector of VSCMG i
    # orthonormal, g_s x g_t = g_g
    np.testing.assert_allclose(np.einsum("...ni,...ni->...n", Gs, Gt), 0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(Gs, axis=-1), 1, atol=1e-15)
    np.testing.assert_allclose(np.cross(Gs, Gt), Gg, atol=1e-15)
    # (4.21)-(4.22): d g_s / d gamma = g_t, d g_t / d gamma = -g_s (central difference, error ~h^2)
    h = 1e-6
    Sp, Tp, _ = V.gimbal_frames(p, gamma + h)
    Sm, Tm, _ = V.gimbal_frames(p, gamma - h)
    np.testing.assert_allclose((Sp - Sm) / (2 * h), Gt, atol=1e-9)
    np.testing.assert_allclose((Tp - Tm) / (2 * h), -Gs, atol=1e-9)
    # g_t0 = g_g x g_s0 of REFERENCE.md, e.g. VSCMG 1: (c,0,s) x (0,1,0) = (-s,0,c)
    c, s = np.cos(np.radians(54.75)), np.sin(np.radians(54.75))
    np.testing.assert_allclose(p.g_t0[0], [-s, 0, c], atol=1e-15)


def test_delta_zero_at_table_gamma0_and_not_at_zero():
    p = V.VSCMGParams.pyramid()

    def delta(gamma):
        _, Gt, _ = V.gimbal_frames(p, gamma)
        D1 = (Gt * (p.J_s * 14.4)[:, None]).T  # [D1] = [... J_s Omega g_t_i ...], 3 x N
        return np.linalg.det(D1 @ D1.T)

    ref = delta(np.zeros(4))
    assert ref > 1e-3
    assert abs(delta(np.radians([0, 0, 90, -90]))) < 1e-14 * ref


def test_analytic_identities_random():
    """Independent identities: T = 1/2 x^T M x, H = M_w-rows x, forward/inverse round trip."""
    rng = np.random.default_rng(2)
    p = V.VSCMGParams.pyramid(J_t=0.04, J_g=0.03)  # Table 4.1's inertias (analytic model only)
    k = 50
    w, g, gd, Om = (
        rng.normal(size=(k, 3)),
        rng.normal(size=(k, 4)),
        rng.normal(size=(k, 4)),
        rng.normal(size=(k, 4)) * 50,
    )
    x = np.concatenate([w, gd, Om], axis=1)
    M = V.mass_matrix(p, g)
    np.testing.assert_allclose(V.kinetic_energy(p, w, g, gd, Om), 0.5 * np.einsum("ki,kij,kj->k", x, M, x), rtol=1e-13)
    np.testing.assert_allclose(V.angular_momentum(p, w, g, gd, Om), np.einsum("kij,kj->ki", M[:, :3], x), rtol=1e-13)
    gdd, Omd, L = rng.normal(size=(k, 4)), rng.normal(size=(k, 4)), rng.normal(size=(k, 3))
    wd = V.omega_dot(p, w, g, gd, Om, gdd, Omd, L)
    ug, us = V.motor_torques(p, w, wd, g, gd, Om, gdd, Omd)
    wd2, gdd2, Omd2 = V.forward_dynamics(p, w, g, gd, Om, ug, us, L)
    np.testing.assert_allclose(wd2, wd, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gdd2, gdd, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Omd2, Omd, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("J_t, J_g", [(0.04, 0.03), (0.0, 0.0)])
def test_omega_dot_satisfies_euler_equation_for_any_inertias(J_t, J_g):
    """(4.38) is H-dot = L: d/dt_B H + omega x H = L along the motion, H of (4.10)-(4.17).

    Holds for Table 4.1's (not rigidly realisable) J_t, J_g and for the velocity-level model of
    4.3.1 (J_t = J_g = 0), where MuJoCo cannot serve as the reference. The body-frame derivative of
    H is a Richardson-extrapolated central difference along (omega-dot, gamma-dot, gamma-ddot,
    Omega-dot), error O(h^4) ~ 1e-12 relative.
    """
    rng = np.random.default_rng(6)
    p = V.VSCMGParams.pyramid(J_t=J_t, J_g=J_g)
    k = 100
    w, g, gd, Om = (
        rng.normal(size=(k, 3)),
        rng.normal(size=(k, 4)),
        rng.normal(size=(k, 4)),
        rng.uniform(-50, 50, (k, 4)),
    )
    gdd, Omd, L = rng.normal(size=(k, 4)), rng.normal(size=(k, 4)), rng.normal(size=(k, 3))
    wd = V.omega_dot(p, w, g, gd, Om, gdd, Omd, L)

    def H(h: float) -> np.ndarray:
        return V.angular_momentum(p, w + h * wd, g + h * gd, gd + h * gdd, Om + h * Omd)

    h = 1e-3
    dH = (4 * (H(h / 2) - H(-h / 2)) / h - (H(h) - H(-h)) / (2 * h)) / 3
    H0 = H(0.0)
    resid = dH + np.cross(w, H0) - L
    scale = np.linalg.norm(dH, axis=1) + np.linalg.norm(np.cross(w, H0), axis=1) + np.linalg.norm(L, axis=1)
    assert (np.linalg.norm(resid, axis=1) / scale).max() < 1e-9
    # and it is the (4.40) power of the (4.26)/(4.29) torques: dT/dt along the same motion
    ug, us = V.motor_torques(p, w, wd, g, gd, Om, gdd, Omd)

    def T(h: float) -> np.ndarray:
        return V.kinetic_energy(p, w + h * wd, g + h * gd, gd + h * gdd, Om + h * Omd)

    dT = (4 * (T(h / 2) - T(-h / 2)) / h - (T(h) - T(-h)) / (2 * h)) / 3
    P = V.power(w, gd, Om, ug, us, L)
    Pscale = np.abs(gd * ug).sum(-1) + np.abs(Om * us).sum(-1) + np.abs((w * L).sum(-1))
    assert (np.abs(dT - P) / Pscale).max() < 1e-9


# ----------------------------------------------------------------------------- vs MuJoCo
@pytest.mark.parametrize("which", ["pyramid", "general3", "general6", "general2"])
def test_equations_of_motion_and_motor_torques_match_mujoco(sc, which):
    """(4.38) omega-dot and (4.26)/(4.29) torques vs MuJoCo at random states and commands (1e-9 rel)."""
    rng = np.random.default_rng({"pyramid": 10, "general3": 11, "general6": 12, "general2": 13}[which])
    s = sc if which == "pyramid" else _general(rng, int(which[-1]))
    p = s.params
    worst = {"omega_dot": 0.0, "u": 0.0, "joint_acc": 0.0, "inverse": 0.0, "forward": 0.0}
    for q, v, st, gdd, Omd, L in _samples(s, rng, N_SAMPLES if which == "pyramid" else 100):
        wd = V.omega_dot(p, st.omega, st.gamma, st.gamma_dot, st.Omega, gdd, Omd, L)  # (4.38)
        ug, us = V.motor_torques(p, st.omega, wd, st.gamma, st.gamma_dot, st.Omega, gdd, Omd)  # (4.26), (4.29)
        # MuJoCo forward dynamics under the analytic motor torques: the commanded accelerations and (4.38)'s omega-dot
        qacc = _mujoco_qacc(s.model, q, v, ug, us, L, s)
        worst["omega_dot"] = max(worst["omega_dot"], _rel(qacc[s.hub_dofs[3:]], wd))
        worst["joint_acc"] = max(
            worst["joint_acc"], _rel(np.r_[qacc[s.gimbal_dofs], qacc[s.wheel_dofs]], np.r_[gdd, Omd])
        )
        # the analytic forward dynamics from motor torques, and the bridge's forward, give MuJoCo's qacc
        wd_f, gdd_f, Omd_f = V.forward_dynamics(p, st.omega, st.gamma, st.gamma_dot, st.Omega, ug, us, L)
        worst["forward"] = max(
            worst["forward"],
            _rel(np.r_[wd_f, gdd_f, Omd_f], np.r_[qacc[3:6], qacc[s.gimbal_dofs], qacc[s.wheel_dofs]]),
            _rel(s.forward(q, v, s.joint_force(ug, us, L=L)), qacc),
        )
        # mixed forward/inverse dynamics (MuJoCo's M and bias, hub free) gives the same torques
        mx = s.mixed_dynamics(q, v, gdd, Omd, L=L)
        worst["u"] = max(worst["u"], _rel(np.r_[mx.u_g, mx.u_s], np.r_[ug, us]), _rel(mx.omega_dot, wd))
        # and mj_inverse at the mixed solution's qacc returns exactly the applied generalised force
        d = mujoco.MjData(s.model)
        d.qpos[:], d.qvel[:], d.qacc[:] = q, v, mx.qacc
        mujoco.mj_inverse(s.model, d)
        worst["inverse"] = max(worst["inverse"], _rel(d.qfrc_inverse, mx.qfrc))
        assert np.all(mx.qacc[s.hub_dofs[:3]] ** 2 < 1e-24)  # all centres of mass coincide: no translation
    assert max(worst.values()) < 1e-9, worst


def test_energy_momentum_mass_matrix_match_mujoco(sc):
    """(4.39) vs mj_energyVel (1e-12), H vs mj_subtreeVel (1e-9), (4.36) and the full M vs mj_fullM (1e-9)."""
    rng = np.random.default_rng(3)
    for s in (sc, _general(rng, 3)):
        p = s.params
        idx = np.r_[s.hub_dofs[3:], s.gimbal_dofs, s.wheel_dofs]
        for q, v, st, *_ in _samples(s, rng, N_SAMPLES // 2):
            v0 = v.copy()
            v0[s.hub_dofs[:3]] = 0.0  # (4.39) is the rotational energy; the hub's translation decouples
            T = V.kinetic_energy(p, st.omega, st.gamma, st.gamma_dot, st.Omega)
            assert abs(s.kinetic_energy(q, v0) - T) <= 1e-12 * T
            H_N = s.hub_dcm_NB(q) @ V.angular_momentum(p, st.omega, st.gamma, st.gamma_dot, st.Omega)
            assert _rel(s.angular_momentum(q, v), H_N) < 1e-9
            M = s.mass_matrix(q)
            I_tot = V.total_inertia(p, st.gamma)  # (4.36)
            assert _rel(M[np.ix_(s.hub_dofs[3:], s.hub_dofs[3:])], I_tot) < 1e-9
            assert _rel(M[np.ix_(idx, idx)], V.mass_matrix(p, st.gamma)) < 1e-9
            # M does not depend on the wheel angles
            q2 = q.copy()
            q2[s.wheel_qpos] = rng.uniform(-np.pi, np.pi, s.N)
            assert np.abs(s.mass_matrix(q2) - M).max() <= 1e-13 * np.abs(M).max()


def test_power_4_40_matches_energy_derivative(sc):
    """(4.40) against d/dt of MuJoCo's kinetic energy along MuJoCo's own accelerations (1e-9)."""
    rng = np.random.default_rng(4)
    m = sc.model
    worst = 0.0
    for q, v, st, gdd, Omd, L in _samples(sc, rng, N_SAMPLES // 2):
        v[sc.hub_dofs[:3]] = 0.0
        ug, us = rng.normal(size=4) * 0.5, rng.normal(size=4) * 0.5
        qacc = _mujoco_qacc(m, q, v, ug, us, L, sc)

        def T(h: float) -> float:  # MuJoCo's kinetic energy at the state advanced by h along (v, qacc)
            q2 = q.copy()
            mujoco.mj_integratePos(m, q2, v, h)
            return sc.kinetic_energy(q2, v + h * qacc)

        h = 1e-3
        d1 = (T(h) - T(-h)) / (2 * h)
        d2 = (T(h / 2) - T(-h / 2)) / h
        Tdot_fd = (4 * d2 - d1) / 3  # Richardson: O(h^4)
        Tdot = V.power(st.omega, st.gamma_dot, st.Omega, ug, us, L)  # (4.40)
        scale = np.abs(st.gamma_dot * ug).sum() + np.abs(st.Omega * us).sum() + abs(st.omega @ L)
        worst = max(worst, abs(Tdot - Tdot_fd) / scale)
    assert worst < 1e-9, worst


def test_long_run_conserves_momentum_and_energy_balance(sc):
    """Wheels and gimbals driven through the mixed dynamics, no external torque, 100 s, RK4 dt = 0.01.

    The commanded gimbal and wheel accelerations are smooth functions of time; the realised gimbal
    rates must follow their integral, the inertial angular momentum (mj_subtreeVel) must stay constant
    to 1e-8 relative and the integral of (4.40) must equal the change of (4.39) to 1e-6 relative.
    """
    p, n = sc.params, sc.N
    a = np.array([0.02, -0.015, 0.01, 0.025])  # rad/s^2, gimbal acceleration amplitudes
    b = np.array([0.5, -0.4, 0.3, 0.6])  # rad/s^2, wheel acceleration amplitudes
    wg, ww, ph = 0.11, 0.07, np.arange(n)

    def gdd(t: float) -> np.ndarray:
        return a * np.cos(wg * t + ph)

    def gd_exact(t: float) -> np.ndarray:
        return a / wg * (np.sin(wg * t + ph) - np.sin(ph))

    def Omd(t: float) -> np.ndarray:
        return b * np.sin(ww * t + ph)

    def controller(t, q, v):
        return sc.mixed_dynamics(q, v, gdd(t), Omd(t)).qfrc

    def signals(t, q, v, tau, data):
        st = sc.read_state(q, v)
        T = V.kinetic_energy(p, st.omega, st.gamma, st.gamma_dot, st.Omega)
        P = V.power(st.omega, st.gamma_dot, st.Omega, tau[sc.gimbal_dofs], tau[sc.wheel_dofs])
        return {"H": sc.angular_momentum(q, v), "T": T, "P": P, "gd": st.gamma_dot}

    dt, tf, every = 0.01, 100.0, 5
    traj = simulate(sc.system, controller, t_final=tf, dt=dt, record_every=every, signals=signals)
    H, T, P = traj["H"], traj["T"], traj["P"]
    assert traj.t[-1] == pytest.approx(tf)
    dH = np.abs(np.linalg.norm(H - H[0], axis=1)).max() / np.linalg.norm(H[0])
    assert dH < 1e-8, dH
    # composite Simpson over the recorded states (h = 0.05 s, 2000 intervals; quadrature error ~1e-13)
    assert (len(P) - 1) % 2 == 0
    h = dt * every
    W = h / 3 * (P[0] + P[-1] + 4 * P[1:-1:2].sum() + 2 * P[2:-1:2].sum())
    dT = T[-1] - T[0]
    assert abs(W - dT) < 1e-6 * abs(dT), (W, dT)
    assert T.max() - T.min() > 10.0  # the drive really moved the energy (51.8 J to 65.9 J)
    gd_err = max(np.abs(traj["gd"][k] - gd_exact(t)).max() for k, t in enumerate(traj.t))
    assert gd_err < 1e-9, gd_err


# ----------------------------------------------------------------------------- bad input
def test_bad_parameters_raise():
    g, s = V.pyramid_geometry()
    ok = dict(I_s=(86.215, 85.070, 113.565), g_g=g, g_s0=s, J_s=0.13, J_t=0.04, J_g=0.03)
    V.VSCMGParams(**ok)
    with pytest.raises(ValueError, match="at least 2"):
        V.VSCMGParams(**{**ok, "g_g": g[:1], "g_s0": s[:1]})
    with pytest.raises(ValueError, match="parallel"):
        V.VSCMGParams(**{**ok, "g_g": np.tile([0, 0, 1.0], (4, 1)), "g_s0": np.tile([1.0, 0, 0], (4, 1))})
    with pytest.raises(ValueError, match="I_Ws"):
        V.VSCMGParams(**ok, I_Ws=0.0)
    with pytest.raises(ValueError, match="J_s"):
        V.VSCMGParams(**{**ok, "J_s": 0.0})
    with pytest.raises(ValueError, match="J_t must be non-negative"):
        V.VSCMGParams(**{**ok, "J_t": -0.01})
    p0 = V.VSCMGParams(**{**ok, "J_t": 0.0, "J_g": 0.0})
    with pytest.raises(ValueError, match="J_g > 0"):
        V.forward_dynamics(p0, np.zeros(3), np.zeros(4), np.zeros(4), np.ones(4), np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="exceed"):
        V.VSCMGParams(**ok, I_Ws=0.2)
    with pytest.raises(ValueError, match="unit"):
        V.VSCMGParams(**{**ok, "g_g": 2 * g})
    with pytest.raises(ValueError, match="perpendicular"):
        V.VSCMGParams(**{**ok, "g_s0": g})
    with pytest.raises(ValueError, match="positive definite"):
        V.VSCMGParams(**{**ok, "I_s": (1.0, -1.0, 1.0)})
    with pytest.raises(ValueError, match="one entry per VSCMG"):
        V.omega_dot(V.VSCMGParams(**ok), np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4))


def test_bridge_rejects_foreign_models():
    with pytest.raises(ValueError, match="free joint"):
        V.SpacecraftVSCMG(models.load("rigid_body"))
    with pytest.raises(TypeError):
        V.SpacecraftVSCMG("spacecraft_vscmg")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- the bridge is built on a System
def test_bridge_is_built_on_a_system():
    system = System("spacecraft_vscmg")
    sc = V.SpacecraftVSCMG(system)
    assert sc.system is system and sc.model is system.model
    assert not any(isinstance(x, mujoco.MjData) for x in vars(sc).values())  # no MjData of its own
    wrapped = V.SpacecraftVSCMG(models.load("spacecraft_vscmg"))  # an MjModel gets its own System
    assert isinstance(wrapped.system, System)
    with pytest.raises(ValueError, match="coords"):
        V.SpacecraftVSCMG(System("spacecraft_vscmg", coords=2.0 * np.eye(system.nv)))


def test_bridge_queries_run_no_control_callback(sc):
    """The bridge is called inside simulate's control callback and its signal functions: none of its
    queries may run mj_forward (which calls the process-global mjcb_control)."""
    calls = []
    q, v = sc.state_to_mujoco([0.1, 0.2, 0.3], [0.01, 0.02, 0.03], [0.1, 0.2, 0.3, 0.4], np.ones(4), np.full(4, 14.4))
    previous = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(lambda m, d: calls.append(1))
    try:
        sc.mixed_dynamics(q, v, np.ones(4), np.ones(4))
        sc.forward(q, v, np.zeros(sc.model.nv))
        sc.mass_matrix(q)
        sc.angular_momentum(q, v)
        sc.kinetic_energy(q, v)
    finally:
        mujoco.set_mjcb_control(previous)
    assert calls == []
