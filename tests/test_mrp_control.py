"""MRP feedback laws (2.70), (2.71), (2.88), the linear design (2.77)-(2.83) and the Chapter II loop."""

import numpy as np
import pytest

from controllers.mrp import (
    MRPRegulator,
    SaturatedMRP,
    linear_design,
    mrp_lyapunov,
    mrp_lyapunov_rate,
    mrp_regulator,
    mrp_saturated,
    mrp_tracking,
)
from eqv import attitude as att
from eqv import laws, metrics
from eqv.lab import mrp_feedback
from eqv.lab.studies.mrp_saturated import toward_180
from eqv.sim import State
from eqv.system import System

RNG = np.random.default_rng(11)
I = np.diag([140.0, 100.0, 80.0])
K, P = 7.11, np.array([18.67, 2.67, 10.67])


def test_linear_design_matches_eigenvalues_of_2_78():
    d = linear_design(I, K=K, P=P)
    for i in range(3):
        A = np.array([[0, 0.25], [-K / I[i, i], -P[i] / I[i, i]]])  # (2.78)
        ev = np.sort_complex(np.linalg.eigvals(A))
        assert np.allclose(np.sort_complex(d.roots[i]), ev, atol=1e-14)
        assert np.isclose(-ev.real[0], 1 / d.T[i], rtol=1e-12)  # (2.82)
        assert np.isclose(abs(ev.imag[0]), d.omega_d[i], rtol=1e-12)  # (2.83)
        assert np.isclose(abs(ev[0]), d.omega_n[i], rtol=1e-12)  # (2.80) corrected
    assert np.allclose(d.T, [14.9973, 74.9064, 14.9953], atol=1e-4)


def test_tracking_law_gives_the_linear_closed_loop_2_75():
    """With (2.70), I d_omega_dot = -P d_omega - K sigma exactly, for any reference motion."""
    for _ in range(50):
        s, w, wr, wrd = RNG.normal(size=(4, 3))
        u = mrp_tracking(s, w, K=K, P=P, inertia=I, omega_r=wr, omega_r_dot=wrd)
        w_dot = np.linalg.solve(I, -np.cross(w, I @ w) + u)  # (2.59)
        assert np.allclose(I @ (w_dot - wrd), -np.diag(P) @ (w - wr) - K * s, atol=1e-12)


def test_lyapunov_rate_is_the_derivative_of_v():
    """V-dot (2.86) against a finite difference of V (2.62) along the closed-loop motion."""
    s, w = np.array([0.3, -0.2, 0.5]), np.array([0.2, 0.4, -0.1])
    u = mrp_regulator(s, w, K=K, P=P)
    w_dot = np.linalg.solve(I, -np.cross(w, I @ w) + u)
    s_dot = att.mrp_rate(s, w)
    h = 1e-6
    fd = (
        mrp_lyapunov(s + h * s_dot, w + h * w_dot, K=K, inertia=I)
        - mrp_lyapunov(s - h * s_dot, w - h * w_dot, K=K, inertia=I)
    ) / (2 * h)
    assert np.isclose(fd, mrp_lyapunov_rate(s, w, u, K=K), rtol=1e-8)
    assert np.isclose(mrp_lyapunov_rate(s, w, u, K=K), -w @ np.diag(P) @ w, rtol=1e-12)  # (2.68)


def test_saturated_law_2_88_and_its_branches():
    law = SaturatedMRP(K=K, P=P, u_max=1.0)
    for _ in range(200):
        s, w = RNG.normal(size=3) * 0.5, RNG.normal(size=3) * 0.5
        u = mrp_saturated(s, w, K=K, P=P, u_max=1.0)
        u_us = mrp_regulator(s, w, K=K, P=P)
        assert np.all(np.abs(u) <= 1.0)
        assert np.allclose(np.where(np.abs(u_us) <= 1, u_us, np.sign(u_us)), u)
        assert np.array_equal(law(s, w), u)
        modes = law.branches(s, w)  # frozen branches give the law where they are the true ones
        assert np.array_equal(law.on_branches(s, w, modes), u)
        assert np.array_equal(modes != 0, law.kinks(s, w) > 0)
    with pytest.raises(ValueError, match="u_max"):
        mrp_saturated(s, w, K=K, P=P, u_max=0.0)
    with pytest.raises(ValueError, match="positive"):
        mrp_regulator(s, w, K=K, P=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        mrp_regulator(np.zeros(4), w, K=K, P=P)


def test_loop_sigma_is_the_short_mrp_set():
    sys_ = System("rigid_body")
    loop = laws.RigidBodyLoop(sys_, lambda s, w: np.zeros(3))
    q = att.quat_from_mrp(RNG.normal(size=(500, 3)) * 1.5)
    q[::2] *= -1  # both hemispheres of the quaternion
    full = np.column_stack([np.zeros((len(q), 3)), q])
    ids = np.arange(len(q))
    loop.start(len(q))
    loop.select(State(full, np.zeros((len(q), 6)), ids))
    assert np.allclose(loop.sigma(full, ids), att.mrp_from_quat(q), rtol=0, atol=1e-13)


def test_decay_measurement_recovers_a_damped_sinusoid():
    t = np.arange(0, 300, 0.1)
    T_true, wd_true = np.array([15.0, 75.0, 20.0]), np.array([0.09, 0.13, 0.2])
    sig = np.exp(-t[:, None] / T_true) * np.cos(wd_true * t[:, None] + 0.3)
    m = metrics.measure_decay(t, sig, np.zeros_like(sig), start=0.0)
    # parabolic refinement of sampled extrema at 0.1 s: 1e-4 relative
    assert np.allclose(m["T"], T_true, rtol=1e-4)
    assert np.allclose(m["omega_d"], wd_true, rtol=1e-4)


@pytest.mark.parametrize("name", ["mrp-tumble", "mrp-saturated"])
def test_mujoco_loop_matches_independent_integration(name):
    """40 s of each study's loop, including shadow switches: MuJoCo RK4 (dt 0.01, steps split at the
    switch and, for (2.88), at the saturation kinks) vs solve_ivp (rtol 1e-10): 1e-7 (RK4 error ~1e-8)."""
    from eqv.lab.studies import get
    from eqv.lab.studies.registry import Context

    params = dict(get(name).params, t_final=40.0)
    (loop,) = mrp_feedback.run_loops([params], Context(progress=False))
    assert not isinstance(loop, Exception)
    arrays, ind = loop
    cmp = mrp_feedback.compare_independent(arrays, ind)
    assert len(ind["switch_times"]) >= 1
    assert cmp["max_attitude_difference_rad"] < 1e-7 and cmp["max_omega_difference"] < 1e-7
    assert metrics.shadow_switch_count(arrays["sigma"]) == len(ind["switch_times"])


def test_regulator_object_equals_function():
    law = MRPRegulator(K=K, P=P)
    for _ in range(20):
        s, w = RNG.normal(size=(2, 3))
        assert np.allclose(law(s, w), mrp_regulator(s, w, K=K, P=P), rtol=0, atol=1e-15)


def test_third_derivative_of_v_2_74_erratum():
    """(2.74)/(4.57) erratum: at delta-omega = 0, V''' = -2 K^2 sigma^T [I]^-T [P] [I]^-1 sigma (the print lacks
    the 2 and, in (2.74), puts [I] for [I]^-1). A central 4-point difference of V (2.62) along a motion of
    the closed loop (2.59) + (2.71), integrated by solve_ivp from omega = 0 both ways in time, against it."""
    from scipy.integrate import solve_ivp

    In = np.array([[140.0, 10.0, -5.0], [10.0, 100.0, 8.0], [-5.0, 8.0, 80.0]])
    Pm = np.array([[18.0, 2.0, -1.0], [2.0, 6.0, 1.5], [-1.0, 1.5, 10.0]])
    s0 = np.array([0.3, -0.2, 0.5])

    def f(_t, z):
        s, w = z[:3], z[3:]
        u = mrp_regulator(s, w, K=K, P=Pm)
        return np.concatenate([att.mrp_rate(s, w), np.linalg.solve(In, -np.cross(w, In @ w) + u)])

    h = 0.02
    z0 = np.concatenate([s0, np.zeros(3)])
    ts = {+1: [h, 2 * h], -1: [-h, -2 * h]}
    V = {0.0: float(mrp_lyapunov(s0, np.zeros(3), K=K, inertia=In))}
    for sign, times in ts.items():
        sol = solve_ivp(f, (0.0, times[-1]), z0, t_eval=times, method="DOP853", rtol=1e-13, atol=1e-15)
        for t, z in zip(sol.t, sol.y.T, strict=True):
            V[float(t)] = float(mrp_lyapunov(z[:3], z[3:], K=K, inertia=In))
    fd = (V[2 * h] - 2 * V[h] + 2 * V[-h] - V[-2 * h]) / (2 * h**3)  # V''' + O(h^2)
    Ii = np.linalg.inv(In)
    corrected = -2 * K**2 * s0 @ Ii.T @ Pm @ Ii @ s0
    assert np.isclose(fd, corrected, rtol=1e-5)
    for printed in (-(K**2) * s0 @ Ii @ Pm @ In @ s0, -(K**2) * s0 @ Ii.T @ Pm @ Ii @ s0):  # (2.74), (4.57)
        assert not np.isclose(fd, printed, rtol=0.1)


def test_toward_180_reads_the_growth_of_the_mrp_norm():
    """mrp-saturated's 'Vdot > 0 while rotating toward 180 deg': |sigma| growing (Phi -> 180 deg) is True,
    shrinking is False, and the samples next to a shadow switch (sigma -> -sigma/|sigma|^2) are False."""
    t = np.linspace(0.0, 2.0, 21)
    e = np.array([0.6, 0.0, 0.8])
    phi = np.where(t <= 1.0, np.radians(100 + 70 * t), np.radians(170 + 70 * (t - 1.0)))  # passes 180 deg
    short = np.where(phi <= np.pi, phi, phi - 2 * np.pi)  # the short set switches at 180 deg
    sigma = np.tan(short / 4)[:, None] * e
    out = toward_180(t, sigma)
    k = int(np.argmax(short < 0))  # first sample after the switch
    assert out[1 : k - 1].all() and not out[k - 1 : k + 1].any() and not out[k + 1 : -1].any()
    assert not out[0] and not out[-1]
