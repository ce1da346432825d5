"""The MuJoCo bridge: Mdot, bias identity, energies, coordinate maps, guards."""

import mujoco
import numpy as np
import pytest

from eqv import mjc
from eqv.system import System

RNG = np.random.default_rng(3)


def test_mdot_two_link_analytic_3_60():
    s = System("two_link")
    l1, l2 = 0.5, 1 / np.sqrt(2)
    for _ in range(20):
        q, v = RNG.uniform(-3, 3, 2), RNG.uniform(-2, 2, 2)
        th, thd = s.to_theta(q), s.to_theta(v)
        off = l1 * l2 * np.sin(th[0] - th[1]) * (thd[1] - thd[0])  # (3.60)
        Ti = np.linalg.inv(s.T)
        Md_theta = Ti.T @ s.mass_matrix_dot(q, v) @ Ti
        # five-point difference at h = 1e-3 along v/|v|: truncation ~h^4 |v| ~ 1e-12
        assert np.abs(Md_theta - np.array([[0, off], [off, 0]])).max() < 1e-11


@pytest.mark.parametrize("name", ["two_link", "forked_chain", "three_link", "rigid_body", "spacecraft_vscmg"])
def test_compiled_mdot_equals_the_numpy_path(name, monkeypatch):
    """The five-point Mdot in one compiled call (libmujoco's mj_fwdPosition / mj_fullM by address) is
    the numpy path's arithmetic: bitwise equal, on hinge chains, a tendon model and free joints."""
    import eqv.system as system_module

    s = System(name)
    rng = np.random.default_rng(7)
    q0, _ = s.initial_state()
    for _ in range(5):
        q = q0.copy()
        mujoco.mj_integratePos(s.model, q, 0.3 * rng.standard_normal(s.nv), 1.0)
        v = rng.standard_normal(s.nv)
        fast = s.mass_matrix_dot(q, v)
        with monkeypatch.context() as mp:
            mp.setattr(system_module, "_mass_dot_kernel", None)
            ref = s.mass_matrix_dot(q, v)
        assert np.array_equal(fast, ref)
    assert system_module._mass_dot_kernel is not None and mjc.table() is not None  # the compiled path ran


def test_bias_is_mdot_v_minus_half_gradient():
    """qfrc_bias = Mdot v - 1/2 d/dq (v^T M v) for hinge chains (Lagrange); FD tolerance 1e-8."""
    s = System("three_link")
    q, v = RNG.uniform(-3, 3, 3), RNG.uniform(-1, 1, 3)
    grad = np.zeros(3)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-5
        grad[k] = (v @ s.mass_matrix(q + e) @ v - v @ s.mass_matrix(q - e) @ v) / 2e-5
    assert np.abs(s.bias(q, v) - (s.mass_matrix_dot(q, v) @ v - 0.5 * grad)).max() < 1e-8


def test_energy_and_forward_identity():
    s = System("two_link")
    q, v = np.array([0.3, -0.7]), np.array([1.2, -0.4])
    pot, kin = s.energy(q, v)
    M = s.mass_matrix(q)
    assert abs(kin - 0.5 * v @ M @ v) < 1e-14
    hand = s.site_position("hand", q)
    assert abs(pot - 0.5 * (hand[0] ** 2 + (4 - hand[1]) ** 2)) < 1e-12  # (3.57), K = 1
    tau = np.array([0.2, -0.1])
    dyn = s.dynamics(q, v, tau)
    assert np.allclose(dyn["M"] @ dyn["qacc"] + dyn["bias"], dyn["passive"] + tau, atol=1e-12)


def test_force_map_preserves_power():
    s = System("three_link")
    Q_theta, v = RNG.normal(size=3), RNG.normal(size=3)
    assert abs(s.force_to_q(Q_theta) @ v - Q_theta @ s.to_theta(v)) < 1e-13
    assert np.allclose(s.force_to_theta(s.force_to_q(Q_theta)), Q_theta)
    assert np.allclose(s.from_theta(s.to_theta(v)), v)


def test_ball_and_free_joints_supported():
    s = System("rigid_body")
    q, v = s.initial_state()
    assert s.mass_matrix_dot(q, v).shape == (6, 6)
    with pytest.raises(ValueError, match="hinge/slide"):
        s.to_theta(q)


def test_bad_input():
    s = System("two_link")
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        s.mass_matrix(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        s.bias(np.array([np.nan, 0.0]), np.zeros(2))
    with pytest.raises(ValueError, match="unknown site"):
        s.site_jacobian("elbow", np.zeros(2))
    with pytest.raises(ValueError, match="no degrees of freedom"):
        System(mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><geom size='1'/></body></worldbody></mujoco>"))
    with pytest.raises(TypeError):
        System(3.0)
    assert s.autoreset_disabled
    assert s.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET


def test_kernel_context_follows_a_copied_system():
    # the context holds the addresses of the System's own MjData: a deep copy (new MjData) rebuilds it,
    # so compiled queries of the copy never touch the original's data
    import copy

    from eqv import dynamics as dy
    from eqv import eigenfactors as ef

    s = System("three_link")
    ctx = s.kernel_context()
    assert ctx is not None  # numba is a core dependency and libmujoco ships with mujoco
    c = copy.deepcopy(s)
    assert c.kernel_context()[1] == mjc.data_pointer(c.data) != ctx[1]
    q, v = s.initial_state()
    v = v + 0.3
    F = ef.eigenfactors(s.mass(q))
    eta = ef.eqv_velocity(F, s.to_x(v))
    a, b = dy.eqv_rates(s, q, eta, F), dy.eqv_rates(c, q, eta, F)
    assert np.array_equal(a.eta_dot, b.eta_dot) and np.array_equal(a.Mdot, b.Mdot)


def test_integrate_and_difference_are_inverse_and_match_the_joint_kinematics():
    """System.integrate / difference (mj_integratePos / mj_differentiatePos): hinges add v h; a free joint
    moves its quaternion by exp(omega h / 2) in the body frame (scipy); difference undoes integrate."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    chain = System("three_link")
    q, v = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(chain.integrate(q, v, 0.3), q + 0.3 * v, rtol=0, atol=1e-15)
    np.testing.assert_allclose(chain.difference(q + 0.3 * v, q), 0.3 * v, rtol=0, atol=1e-15)
    body = System("rigid_body")
    q = body.model.qpos0.copy()
    q[3:7] = Rotation.random(random_state=4).as_quat(scalar_first=True)
    v = rng.normal(size=6)
    q1 = body.integrate(q, v, 0.2)
    R0 = Rotation.from_quat(q[3:7], scalar_first=True)
    R1 = R0 * Rotation.from_rotvec(0.2 * v[3:6])  # body-frame angular velocity
    assert (
        min(
            np.abs(q1[3:7] - R1.as_quat(scalar_first=True)).max(), np.abs(q1[3:7] + R1.as_quat(scalar_first=True)).max()
        )
        < 1e-12
    )
    np.testing.assert_allclose(q1[:3], q[:3] + 0.2 * v[:3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(body.difference(q1, q), 0.2 * v, rtol=0, atol=1e-12)
    q_before = q.copy()
    body.integrate(q, v, 1.0)
    assert np.array_equal(q, q_before)


def test_body_com_positions_are_mujocos_xipos():
    import mujoco

    rng = np.random.default_rng(5)
    for name in ("two_link", "forked_chain"):
        s = System(name)
        q = rng.normal(size=s.nq)
        d = mujoco.MjData(s.model)
        d.qpos[:] = q
        mujoco.mj_forward(s.model, d)
        assert np.array_equal(s.body_com_positions(q), d.xipos)
