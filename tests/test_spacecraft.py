"""The MuJoCo spacecraft builder (eqv.spacecraft): geometry, inertias, keyframe, bad input.

Geometry and frames are checked against MuJoCo's own kinematics (d.xaxis of the hinge joints,
d.ximat / d.xipos of the bodies), not against the builder's inputs.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from eqv import models
from eqv import vscmg as V
from eqv.spacecraft import GIMBAL_SPIN_INERTIA, realisable_split, spacecraft_vscmg


def _forward(m: mujoco.MjModel, q: np.ndarray, v: np.ndarray | None = None) -> mujoco.MjData:
    d = mujoco.MjData(m)
    d.qpos[:] = q
    if v is not None:
        d.qvel[:] = v
    mujoco.mj_forward(m, d)
    return d


def _axes_in_hub(m: mujoco.MjModel, d: mujoco.MjData, n: int) -> tuple[np.ndarray, np.ndarray]:
    R = d.xmat[m.body("hub").id].reshape(3, 3)  # [NB]
    g_g = np.array([R.T @ d.xaxis[m.joint(V.gimbal_name(i)).id] for i in range(n)])
    g_s = np.array([R.T @ d.xaxis[m.joint(V.wheel_name(i)).id] for i in range(n)])
    return g_g, g_s


def test_registered_and_compiles_with_table_structure():
    params = models.parameters("spacecraft_vscmg")  # registered on import of eqv.models' extras
    assert params["J_s"] == 0.13 and params["Omega0"] == 14.4 and params["theta"] == math.radians(54.75)
    m = models.load("spacecraft_vscmg")
    assert (m.nq, m.nv, m.nu) == (7 + 8, 6 + 8, 8)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert np.all(m.opt.gravity == 0)
    # hub body inertia is Table 4.1's I_s exactly, and every body's centre of mass is the hub's
    hub = m.body("hub").id
    np.testing.assert_array_equal(m.body_inertia[hub], [86.215, 85.070, 113.565])
    d = _forward(m, *models.initial_state(m))
    np.testing.assert_allclose(d.xipos[1:], np.broadcast_to(d.xipos[hub], d.xipos[1:].shape), atol=1e-15)
    # dof layout the bridge relies on
    sc = V.SpacecraftVSCMG(m)
    np.testing.assert_array_equal(sc.gimbal_dofs, [6, 8, 10, 12])
    np.testing.assert_array_equal(sc.wheel_dofs, [7, 9, 11, 13])
    for i in range(4):
        assert m.actuator(f"gimbal{i}_motor").trnid[0] == m.joint(f"gimbal{i}").id
        assert m.actuator(f"wheel{i}_motor").trnid[0] == m.joint(f"wheel{i}").id


def test_keyframe_is_table_4_1():
    m = models.load("spacecraft_vscmg")
    sc = V.SpacecraftVSCMG(m)
    st = sc.read_state(*models.initial_state(m))
    np.testing.assert_allclose(st.sigma, [0.414, 0.3, 0.2], atol=1e-15)
    np.testing.assert_allclose(st.omega, [0.01, 0.05, -0.01], atol=0)
    np.testing.assert_allclose(st.gamma, np.radians([0, 0, 90, -90]), atol=1e-15)
    np.testing.assert_array_equal(st.gamma_dot, 0.0)
    np.testing.assert_array_equal(st.Omega, 14.4)
    # the keyframe quaternion is the hub's attitude: [BN] from MuJoCo's xmat equals the MRP DCM
    d = _forward(m, *models.initial_state(m))
    from eqv.attitude import dcm_from_mrp

    np.testing.assert_allclose(d.xmat[sc.hub_body].reshape(3, 3).T, dcm_from_mrp(st.sigma), atol=1e-15)


def test_pyramid_geometry_from_mujoco_kinematics_and_delta_zero():
    """MuJoCo's hinge axes at gamma = 0 are REFERENCE.md's pyramid; gamma0 of Table 4.1 gives delta = 0."""
    m = models.load("spacecraft_vscmg")
    sc = V.SpacecraftVSCMG(m)
    c, s = math.cos(math.radians(54.75)), math.sin(math.radians(54.75))
    q0, v0 = models.initial_state(m)
    q = q0.copy()
    q[sc.gimbal_qpos] = 0.0
    g_g, g_s = _axes_in_hub(m, _forward(m, q), 4)
    np.testing.assert_allclose(g_g, [[c, 0, s], [-c, 0, s], [0, c, s], [0, -c, s]], atol=1e-15)
    np.testing.assert_allclose(g_s, [[0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, 0]], atol=1e-15)

    def delta(qpos: np.ndarray) -> float:
        gg, gs = _axes_in_hub(m, _forward(m, qpos), 4)
        D1 = (np.cross(gg, gs) * (sc.params.J_s * 14.4)[:, None]).T  # columns J_s Omega g_t (4.6x)
        return float(np.linalg.det(D1 @ D1.T))

    assert delta(q) > 1e-3
    assert abs(delta(q0)) < 1e-14 * delta(q)


def test_positive_gamma_turns_spin_axis_right_handed_about_gimbal_axis():
    """(4.1)-(4.2) against MuJoCo's wheel axes at random gimbal angles (the sign convention)."""
    m = models.load("spacecraft_vscmg")
    sc = V.SpacecraftVSCMG(m)
    rng = np.random.default_rng(5)
    for _ in range(20):
        q, _ = sc.state_to_mujoco(
            rng.uniform(-0.5, 0.5, 3),
            np.zeros(3),
            rng.uniform(-np.pi, np.pi, 4),
            np.zeros(4),
            np.zeros(4),
            wheel_angles=rng.uniform(-np.pi, np.pi, 4),
        )
        gg, gs = _axes_in_hub(m, _forward(m, q), 4)
        Gs, Gt, Gg = V.gimbal_frames(sc.params, q[sc.gimbal_qpos])
        np.testing.assert_allclose(gs, Gs, atol=1e-14)
        np.testing.assert_allclose(gg, Gg, atol=1e-14)
        np.testing.assert_allclose(np.cross(gg, gs), Gt, atol=1e-14)


def test_effective_inertias_and_documented_deviation():
    p = V.params_from_model(models.load("spacecraft_vscmg"))
    np.testing.assert_allclose(p.J_s, 0.13, rtol=1e-15)
    np.testing.assert_allclose(p.I_Ws, 0.13 - GIMBAL_SPIN_INERTIA, rtol=1e-15)
    np.testing.assert_allclose(p.J_t, 0.066, rtol=1e-14)
    np.testing.assert_allclose(p.J_g, 0.066, rtol=1e-14)
    # the builder's split: thin-disk wheel, light gimbal frame
    m = models.load("spacecraft_vscmg")
    np.testing.assert_allclose(
        m.body_inertia[m.body("wheel0").id], [0.13 - 1e-12, (0.13 - 1e-12) / 2, (0.13 - 1e-12) / 2]
    )
    # (I_Gs is J_s - I_Ws in floating point: 1e-12 up to the cancellation error ~ 1e-17)
    np.testing.assert_allclose(
        m.body_inertia[m.body("gimbal0").id],
        [1e-12, 0.066 - 0.065 + 5e-13, 0.066 - 0.065 + 5e-13],
        rtol=1e-12,
        atol=1e-16,
    )


def test_table_inertias_are_unrealisable_with_clear_error():
    with pytest.raises(ValueError, match="cannot be built"):
        spacecraft_vscmg(J_t=0.04, J_g=0.03)
    # no split of Table 4.1's inertias is rigid: I_Ws <= 2 I_Wt < J_t + J_g = 0.07, then the gimbal
    # frame violates I_Gt + I_Gg >= I_Gs
    for I_Ws in (0.01, 0.03, 0.05, 0.069):
        with pytest.raises(ValueError, match="triangle|unrealisable"):
            realisable_split(0.13, 0.04, 0.03, I_Ws, 0.5 * I_Ws + 1e-6)
    with pytest.raises(ValueError, match="J_t - J_g"):
        spacecraft_vscmg(J_t=0.07, J_g=0.066)  # J_s = I_Ws leaves a gimbal frame with I_Gs ~ 0
    with pytest.raises(ValueError, match="I_Wt >= I_Ws/2"):
        spacecraft_vscmg(I_Wt=0.06)
    # a realisable J_t != J_g needs gimbal-frame spin inertia: J_s - I_Ws >= |J_t - J_g|
    p = V.params_from_model(spacecraft_vscmg(J_s=0.14, I_Ws=0.13, J_t=0.075, J_g=0.07).compile())
    np.testing.assert_allclose([p.J_s[0], p.I_Ws[0], p.J_t[0], p.J_g[0]], [0.14, 0.13, 0.075, 0.07], rtol=1e-14)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="at least 2"):
        spacecraft_vscmg(gimbal_axes=[[0, 0, 1]], gamma0=[0.0])
    with pytest.raises(ValueError, match="parallel"):
        spacecraft_vscmg(gimbal_axes=[[0, 0, 1], [0, 0, -1], [0, 0, 1]], gamma0=[0, 0, 0])
    with pytest.raises(ValueError, match="J_s"):
        spacecraft_vscmg(J_s=0.0)
    with pytest.raises(ValueError, match="I_Ws"):
        spacecraft_vscmg(I_Ws=0.0)
    with pytest.raises(ValueError, match="gamma0"):
        spacecraft_vscmg(gamma0=[0, 0, 0])
    with pytest.raises(ValueError, match="unit"):
        spacecraft_vscmg(gimbal_axes=[[0, 0, 2], [1, 0, 0]], gamma0=[0, 0])
    with pytest.raises(ValueError, match="spin_axes"):
        spacecraft_vscmg(spin_axes=[[1, 0, 0]] * 4)
    with pytest.raises(ValueError, match="theta"):
        spacecraft_vscmg(theta=math.pi / 2)
    with pytest.raises(ValueError, match="no parameter"):
        models.load("spacecraft_vscmg", n_wheels=3)


def test_general_cluster_and_full_hub_inertia_round_trip():
    """Any N >= 2 and any axes; a full 3x3 I_s survives MuJoCo's principal-axis storage."""
    I_s = np.array([[90.0, 3.0, -2.0], [3.0, 80.0, 1.5], [-2.0, 1.5, 110.0]])
    axes = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    m = spacecraft_vscmg(I_s=I_s, gimbal_axes=axes, gamma0=[0.1, 0.2, 0.3], Omega0=[10, 20, 30]).compile()
    sc = V.SpacecraftVSCMG(m)
    assert sc.N == 3
    np.testing.assert_allclose(sc.params.I_s, I_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sc.params.g_g, axes, atol=1e-15)
    np.testing.assert_allclose(np.einsum("ij,ij->i", sc.params.g_s0, axes), 0, atol=1e-15)
    st = sc.read_state(*models.initial_state(m))
    np.testing.assert_array_equal(st.Omega, [10, 20, 30])
    # hub block of M is (4.36) with the full I_s
    q = models.initial_state(m)[0]
    M = sc.mass_matrix(q)
    np.testing.assert_allclose(M[3:6, 3:6], V.total_inertia(sc.params, st.gamma), rtol=1e-13)


def test_params_from_model_rejects_offset_centre_of_mass():
    spec = spacecraft_vscmg()
    spec.body("wheel2").ipos = [0.0, 0.0, 0.1]
    with pytest.raises(ValueError, match="centre of mass"):
        V.params_from_model(spec.compile())
