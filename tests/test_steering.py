"""Tests of controllers/vscmg.py and controllers/cmg.py.

Part 1 (pure numpy): the weighted pseudo-inverse against an independent least-squares solution, the
projector identities, the indices at the dissertation's pyramid, the CMG SRSL and bad input.
Part 2 (MuJoCo): the stability constraints (4.51)-(4.54) and (4.61)-(4.63) drive the MuJoCo
spacecraft (hub free, four gimbals, four wheels) so that the Lyapunov rates (4.46)/(4.59) equal
their design values, with MuJoCo's angular acceleration as the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import cmg, vscmg

THETA = math.radians(54.75)


def pyramid(gamma: np.ndarray, theta: float = THETA) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Independent pyramid frames of REFERENCE.md (g_t0 = g_g x g_s0, (4.1)-(4.2))."""
    c, s = math.cos(theta), math.sin(theta)
    gg = np.array([[c, 0, s], [-c, 0, s], [0, c, s], [0, -c, s]])
    gs0 = np.array([[0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, 0]], float)
    gt0 = np.cross(gg, gs0)
    cg, sg = np.cos(gamma)[:, None], np.sin(gamma)[:, None]
    return cg * gs0 + sg * gt0, -sg * gs0 + cg * gt0, gg


RNG = np.random.default_rng(7)
GAMMA0 = np.radians([0.0, 0.0, 90.0, -90.0])


# ----------------------------------------------------------------------------- pure numpy
def test_weighted_min_norm_matches_scaled_least_squares() -> None:
    # x = W^1/2 y with y the minimum-norm solution of (Q W^1/2) y = L (numpy lstsq, SVD based):
    # the same minimiser of x^T W^-1 x subject to Q x = L. Tolerance 1e-12 relative: O(1) data.
    for _ in range(200):
        Q = RNG.normal(size=(3, 8))
        w = RNG.uniform(0.1, 3.0, 8)
        L = RNG.normal(size=3)
        x = vscmg.weighted_min_norm(Q, w, L)
        y = np.linalg.lstsq(Q * np.sqrt(w), L, rcond=None)[0]
        assert np.allclose(x, np.sqrt(w) * y, rtol=0, atol=1e-12 * np.linalg.norm(x))
        assert np.linalg.norm(Q @ x - L) < 1e-12 * np.linalg.norm(L)


def test_null_projector_identities() -> None:
    for _ in range(100):
        Q = RNG.normal(size=(3, 8))
        w = RNG.uniform(0.1, 3.0, 8)
        tau = vscmg.null_projector(Q, w)
        assert np.abs(tau @ tau - tau).max() < 1e-12  # idempotent
        assert np.abs(Q @ tau).max() < 1e-12 * np.abs(Q).max()  # in the null space of [Q]
        tw = tau * w  # [tau][W] is symmetric; [tau] itself only when [W] is a multiple of the identity
        assert np.abs(tw - tw.T).max() < 1e-12
        # W = I: the Moore-Penrose projector I - pinv(Q) Q, symmetric as the text says
        assert np.allclose(vscmg.null_projector(Q, np.ones(8)), np.eye(8) - np.linalg.pinv(Q) @ Q, atol=1e-12)


def test_pyramid_starts_singular_and_indices() -> None:
    gs, gt, gg = pyramid(GAMMA0)
    Js, Om = 0.13, 14.4
    D1 = vscmg.regulator_matrices(gs, gt, gg, Js, 0.04, 0.03, np.full(4, Om), np.zeros(3)).D1
    h = Js * Om
    assert abs(vscmg.singularity_index(D1)) < 1e-12 * h**6  # (4.70): transverse axes coplanar at t0
    # away from it: delta of the all-zero set, and the non-dimensional (4.71) scales by h_bar^-2
    D1z = vscmg.regulator_matrices(*pyramid(np.zeros(4)), Js, 0.04, 0.03, np.full(4, Om), np.zeros(3)).D1
    d = vscmg.singularity_index(D1z)
    assert d > 1.0
    assert math.isclose(vscmg.singularity_index(D1z, h_bar=h), d / h**2, rel_tol=1e-14)
    # O vanishes for L_r normal to the plane of the transverse axes (gimbal lock), is h^2-ish otherwise
    normal = np.cross(gt[0], gt[2])
    assert vscmg.orthogonality_index(D1, normal) < 1e-25
    L = RNG.normal(size=3)
    assert math.isclose(vscmg.orthogonality_index(D1, L), np.sum((D1.T @ L) ** 2) / (L @ L), rel_tol=1e-14)


def test_velocity_steering_realises_required_torque_and_uses_rw_near_singularity() -> None:
    Om = np.full(4, 14.4)
    omega = np.array([0.01, 0.05, -0.01])
    L_r = regulator = vscmg.regulator_required_torque([0.414, 0.3, 0.2], omega, K=1.7, P=[13.13, 13.04, 15.08])
    assert np.allclose(regulator, 1.7 * np.array([0.414, 0.3, 0.2]) + np.array([13.13, 13.04, 15.08]) * omega)
    for gamma, rw_share_max in ((GAMMA0, None), (np.zeros(4), 0.1)):
        cmd = vscmg.velocity_steering(*pyramid(gamma), 0.13, Om, omega, L_r, Ws0=2.0, Wg=1.0, mu=1e-9)
        assert np.linalg.norm(cmd.L_a - L_r) < 1e-13 * np.linalg.norm(L_r)
        rw = np.linalg.norm(cmd.Q[:, :4] @ cmd.Omega_dot) / np.linalg.norm(L_r)
        if rw_share_max is None:
            # singular: the torque normal to the transverse plane can only come from the wheels
            normal = np.cross(pyramid(gamma)[1][0], pyramid(gamma)[1][2])
            normal /= np.linalg.norm(normal)
            assert abs(normal @ (cmd.Q[:, :4] @ cmd.Omega_dot) - normal @ L_r) < 1e-12
            assert abs(normal @ L_r) > 0.1
        else:
            assert rw < rw_share_max  # away from singularities the VSCMG behaves like a CMG


def test_acceleration_steering_is_4_83() -> None:
    gs, gt, gg = pyramid(RNG.uniform(-np.pi, np.pi, 4))
    Om, omega, gd = RNG.uniform(10, 20, 4), RNG.normal(size=3) * 0.1, RNG.normal(size=4) * 0.1
    L_r = RNG.normal(size=3)
    cmd = vscmg.acceleration_steering(
        gs, gt, gg, 0.13, 0.04, 0.03, Om, omega, gd, L_r, K_gd=1.0, Ws0=2.0, Wg=1.0, mu=1e-9
    )
    ws = gs @ omega
    D = (gt * (0.13 * (Om + ws) - 0.04 * ws)[:, None]).T  # [D1] - [D2] of (4.62)
    Q = np.hstack([(0.13 * gs).T, D])
    assert np.allclose(cmd.Q, Q, atol=1e-15)
    assert np.linalg.norm(Q @ cmd.eta_dot_d - L_r) < 1e-12 * np.linalg.norm(L_r)
    assert np.allclose(cmd.gamma_ddot, cmd.eta_dot_d[4:] - gd, atol=1e-14)
    assert np.array_equal(cmd.Omega_dot, cmd.eta_dot_d[:4])


def test_null_motion_lies_in_null_space_and_falls_back_to_cmg() -> None:
    Om = np.full(4, 14.4)
    gf = np.radians([45.0, 45.0, -45.0, -45.0])
    # along the symmetric path of null-1 the CMG null motion needs no wheel: both laws coincide
    for x in np.radians([0.0, 10.0, 30.0]):
        gamma = np.array([x, x, -x, -x])
        gs, gt, gg = pyramid(gamma)
        m = vscmg.regulator_matrices(gs, gt, gg, 0.13, 0.0, 0.0, Om, np.zeros(3))
        Q = np.hstack([m.D0, m.D1])
        eta = vscmg.null_motion(Q, np.r_[np.full(4, 2.0), np.ones(4)], Om, gamma, Om, gf, k_e=0.1, a_RW=0, a_CMG=1)
        assert np.linalg.norm(Q @ eta) < 1e-12 * np.linalg.norm(Q) * np.linalg.norm(eta)
        assert np.abs(eta[:4]).max() < 1e-14
        gd_cmg = cmg.cmg_null_motion(cmg.cmg_D1(gt, 0.13, Om), gamma, gf, k_e=0.1, alpha=0.0 if x != 0 else 1e-3)
        assert np.allclose(eta[4:], gd_cmg, atol=1e-12)
        assert np.allclose(eta[4:], 0.1 * (gf - gamma), atol=1e-12)


def test_rw_null_motion_keeps_momentum() -> None:
    gs, _, _ = pyramid(np.radians([0, 0, 0, 20.0]))
    D0 = (0.13 * gs).T
    Om = np.full(4, 14.4)
    Od = vscmg.rw_null_motion(D0, Om, -Om, k_e=0.1)
    assert np.linalg.norm(D0 @ Od) < 1e-14
    # the requested reversal is not in the null space of [D0] here: only part of it is executed
    assert np.linalg.norm(Od) < 0.99 * np.linalg.norm(0.1 * (-2 * Om))


def test_cmg_srsl_and_variable_gain() -> None:
    gs, gt, gg = pyramid(np.zeros(4))
    D1 = cmg.cmg_D1(gt, 0.13, np.full(4, 14.4))
    L = RNG.normal(size=3)
    assert np.allclose(cmg.srsl(D1, L, 0.0), np.linalg.pinv(D1) @ L, atol=1e-12)  # alpha = 0: Moore-Penrose
    gd = cmg.srsl(D1, L, 0.5)
    assert np.allclose(gd, np.linalg.solve(D1.T @ D1 + 0.5 * np.eye(4), D1.T @ L), atol=1e-12)  # push-through
    assert cmg.srsl_alpha(0.0, alpha0=0.01) == 0.01 and cmg.srsl_alpha(2.0, alpha0=0.01) == 0.01 * math.exp(-2)
    P = cmg.variable_gain([13.13, 13.04, 15.08], 0.005, O0=0.01, dP0=0.1)
    assert np.allclose(P, [[13.13, -0.05, 0.05], [0.05, 13.04, -0.05], [-0.05, 0.05, 15.08]])
    assert np.array_equal(cmg.variable_gain([1, 2, 3], 0.02, O0=0.01, dP0=0.1), np.diag([1.0, 2, 3]))
    # at the singular start the SRSL cannot realise the torque normal to the transverse plane
    cmd = cmg.cmg_steering(
        [0.414, 0.3, 0.2],
        [0.01, 0.05, -0.01],
        pyramid(GAMMA0)[1],
        0.13,
        np.full(4, 14.4),
        K=1.7,
        P=[13.13, 13.04, 15.08],
        alpha0=0.01,
        O0=0.01,
        dP0=0.1,
    )
    assert np.linalg.norm(cmd.L_r - cmd.L_a) > 0.5 * abs(cmd.L_r[1])


def test_absolute_work_rate_and_wheel_excursion() -> None:
    Om, gd, us, ug = (RNG.normal(size=(5, 4)) for _ in range(4))
    assert np.allclose(
        vscmg.absolute_work_rate(Om, gd, us, ug), [sum(abs(Om[k] * us[k]) + abs(gd[k] * ug[k])) for k in range(5)]
    )
    t = np.arange(5.0)
    W = np.array([[1, 1], [1, 3], [1, 1], [-4, 1], [1, 1.0]])
    rep = vscmg.wheel_speed_excursion(t, W, 2.0)
    assert rep["saturated"] and rep["first_time"] == 1.0 and rep["time_over_limit"] == 2.0
    assert rep["max_abs_Omega"] == 4.0 and rep["wheels_over"] == [0, 1]
    assert not vscmg.wheel_speed_excursion(t, W, 5.0)["saturated"]


def test_bad_input() -> None:
    gs, gt, gg = pyramid(np.zeros(4))
    with pytest.raises(ValueError, match="at least 2"):
        vscmg.regulator_matrices(gs[:1], gt[:1], gg[:1], 0.13, 0.04, 0.03, [14.4], np.zeros(3))
    with pytest.raises(ValueError, match="zero wheel inertia"):
        vscmg.regulator_matrices(gs, gt, gg, [0.13, 0.0, 0.13, 0.13], 0.04, 0.03, np.full(4, 14.4), np.zeros(3))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        vscmg.tracking_matrices(gs[:, :2], gt, gg, 0.13, 0.04, 0.03, np.full(4, 14.4), np.zeros(3), np.zeros(3))
    # all gimbal axes parallel: every g_s and g_t lies in one plane, [Q] has rank 2
    z = np.array([0.0, 0.0, 1.0])
    ang = np.array([0.0, 1.0, 2.0, 3.0])
    gsp = np.stack([np.cos(ang), np.sin(ang), 0 * ang], 1)
    gtp = np.cross(np.tile(z, (4, 1)), gsp)
    with pytest.raises(ValueError, match="rank-deficient"):
        vscmg.velocity_steering(
            gsp, gtp, np.tile(z, (4, 1)), 0.13, np.full(4, 14.4), np.zeros(3), [1.0, 0, 0], Ws0=2.0, Wg=1.0, mu=1e-9
        )
    with pytest.raises(ValueError, match="a_RW"):
        vscmg.null_motion(
            np.ones((3, 8)), np.ones(8), np.ones(4), np.ones(4), np.ones(4), np.ones(4), k_e=0.1, a_RW=0.5, a_CMG=1
        )
    with pytest.raises(ValueError, match="limit"):
        vscmg.wheel_speed_excursion([0.0], [[1.0, 1.0]], 0.0)
    with pytest.raises(ValueError, match="P must"):
        vscmg.regulator_required_torque(np.zeros(3), np.zeros(3), K=1.0, P=np.ones(4))


# ----------------------------------------------------------------------------- against MuJoCo
mujoco = pytest.importorskip("mujoco")


class _MuJoCoTruth:
    """MuJoCo's spacecraft with an independent mixed forward/inverse solve (hub free, joints prescribed)."""

    def __init__(self) -> None:
        from eqv import models
        from eqv.vscmg import SpacecraftVSCMG

        self.m = models.load("spacecraft_vscmg")
        self.d = mujoco.MjData(self.m)
        sc = SpacecraftVSCMG(self.m)  # used for names/addresses and the effective inertias only
        self.p, self.sc = sc.params, sc
        self.h = np.arange(3, 6)  # hub angular dofs (free joint at dof 0)
        self.j = np.r_[sc.gimbal_dofs, sc.wheel_dofs]
        self.lin = np.arange(0, 3)

    def M(self, q: np.ndarray) -> np.ndarray:
        self.d.qpos[:] = q
        mujoco.mj_fwdPosition(self.m, self.d)
        M = np.zeros((self.m.nv, self.m.nv))
        mujoco.mj_fullM(self.m, self.d, M)
        return M

    def omega_dot(self, q: np.ndarray, v: np.ndarray, gamma_ddot: np.ndarray, Omega_dot: np.ndarray) -> np.ndarray:
        """Hub angular acceleration when the joints follow the commanded accelerations (zero hub load)."""
        self.d.qpos[:], self.d.qvel[:] = q, v
        mujoco.mj_forward(self.m, self.d)
        M = np.zeros((self.m.nv, self.m.nv))
        mujoco.mj_fullM(self.m, self.d, M)
        free = np.r_[self.lin, self.h]
        a_j = np.r_[gamma_ddot, Omega_dot]
        a_free = np.linalg.solve(M[np.ix_(free, free)], -self.d.qfrc_bias[free] - M[np.ix_(free, self.j)] @ a_j)
        return a_free[3:]

    def inertia_dot(self, q: np.ndarray, gamma_dot: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        """d/dt_B [I] by central differences of MuJoCo's angular block of M along the gimbal rates.

        eps = 1e-4: truncation ~eps^2/6 |d3I| ~ 2e-10 and round-off ~1e-16 |I| / eps ~ 1e-10 (|I| ~ 100).
        """
        qp, qm = q.copy(), q.copy()
        qp[self.sc.gimbal_qpos] += eps * gamma_dot
        qm[self.sc.gimbal_qpos] -= eps * gamma_dot
        return (self.M(qp)[np.ix_(self.h, self.h)] - self.M(qm)[np.ix_(self.h, self.h)]) / (2 * eps)


@pytest.fixture(scope="module")
def truth() -> _MuJoCoTruth:
    return _MuJoCoTruth()


def _random_state(tr: _MuJoCoTruth, rng: np.random.Generator):
    from eqv.attitude import quat_from_mrp

    n = tr.p.N
    sigma = rng.uniform(-0.5, 0.5, 3)
    omega = rng.normal(size=3) * 0.2
    gamma = rng.uniform(-np.pi, np.pi, n)
    gd = rng.normal(size=n) * 0.5
    Om = rng.uniform(5, 25, n)
    q, v = np.zeros(tr.m.nq), np.zeros(tr.m.nv)
    q[3:7] = quat_from_mrp(sigma)
    q[tr.sc.gimbal_qpos] = gamma
    v[3:6] = omega
    v[tr.sc.gimbal_dofs], v[tr.sc.wheel_dofs] = gd, Om
    return sigma, omega, gamma, gd, Om, q, v


def _frames(p, gamma):
    from eqv.vscmg import gimbal_frames

    return gimbal_frames(p, gamma)  # rows (N, 3), the layout of controllers.vscmg


def test_regulator_constraint_gives_designed_lyapunov_rate_on_mujoco(truth: _MuJoCoTruth) -> None:
    # (4.61)-(4.63): any (Omega_dot, gamma_ddot) with [D0] Omega_dot + [B] gamma_ddot + [D] gamma_dot = L_r,
    # [D] = D1 - D2, makes MuJoCo's Vdot = omega^T([I] omega_dot + 1/2 Idot omega + K sigma) equal -omega^T P omega.
    # [I] and Idot are MuJoCo's (angular block of M and its central difference, error ~1e-10 relative).
    rng = np.random.default_rng(11)
    p, K, P = truth.p, 1.7, np.diag([13.13, 13.04, 15.08])
    worst_ok, worst_plus = 0.0, np.inf
    for _ in range(100):
        sigma, omega, gamma, gd, Om, q, v = _random_state(truth, rng)
        gs, gt, gg = _frames(p, gamma)
        mats = vscmg.regulator_matrices(gs, gt, gg, p.J_s, p.J_t, p.J_g, Om, omega)
        L_r = vscmg.regulator_required_torque(sigma, omega, K=K, P=P)
        x = np.linalg.lstsq(np.hstack([mats.D0, mats.B]), L_r - mats.D @ gd, rcond=None)[0]
        Od, gdd = x[:4], x[4:]
        wd = truth.omega_dot(q, v, gdd, Od)
        I_tot = truth.M(q)[np.ix_(truth.h, truth.h)]
        Id = truth.inertia_dot(q, gd)
        Vdot = omega @ (I_tot @ wd + 0.5 * Id @ omega + K * sigma)
        design = -omega @ P @ omega
        scale = abs(omega) @ (abs(P) @ abs(omega)) + abs(omega) @ (abs(I_tot) @ abs(wd))
        worst_ok = max(worst_ok, abs(Vdot - design) / scale)
        # the printed (4.75) sign, [D] = D1 + D2, violates the constraint by O(J_t omega_s gamma_dot)
        x2 = np.linalg.lstsq(np.hstack([mats.D0, mats.B]), L_r - (mats.D1 + mats.D2) @ gd, rcond=None)[0]
        wd2 = truth.omega_dot(q, v, x2[4:], x2[:4])
        worst_plus = min(worst_plus, abs(omega @ (I_tot @ wd2 + 0.5 * Id @ omega + K * sigma) - design) / scale)
    assert worst_ok < 1e-9
    assert worst_plus > 1e-6


def test_tracking_constraint_gives_4_50_on_mujoco(truth: _MuJoCoTruth) -> None:
    # (4.51)-(4.54): the constraint makes MuJoCo's [I] d_omega_dot = -K sigma - P d_omega - 1/2 Idot d_omega (4.50),
    # with d_omega_dot = omega_dot - omega_r_dot (4.42). Relative residual < 1e-9 (Idot by central differences).
    rng = np.random.default_rng(12)
    p, K, P = truth.p, 1.7, np.diag([13.13, 13.04, 15.08])
    worst = 0.0
    for _ in range(100):
        sigma, omega, gamma, gd, Om, q, v = _random_state(truth, rng)
        wr, wrd = rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.05
        gs, gt, gg = _frames(p, gamma)
        mats = vscmg.tracking_matrices(gs, gt, gg, p.J_s, p.J_t, p.J_g, Om, omega, wr)
        I_tot = truth.M(q)[np.ix_(truth.h, truth.h)]
        L_r = vscmg.tracking_required_torque(sigma, omega, wr, wrd, I_tot, gs, gt, gg, p.J_s, Om, K=K, P=P)
        x = np.linalg.lstsq(np.hstack([mats.D0, mats.B]), L_r - mats.D @ gd, rcond=None)[0]
        wd = truth.omega_dot(q, v, x[4:], x[:4])
        Id = truth.inertia_dot(q, gd)
        dw = omega - wr
        lhs = I_tot @ (wd - wrd)
        rhs = -K * sigma - P @ dw - 0.5 * Id @ dw
        worst = max(worst, np.linalg.norm(lhs - rhs) / (np.linalg.norm(lhs) + np.linalg.norm(P @ dw)))
    assert worst < 1e-9


def test_inertia_rate_4_48_erratum(truth: _MuJoCoTruth) -> None:
    # (4.48) corrected: d/dt_B [I] = sum gd_i (J_s - J_t)(g_s g_t^T + g_t g_s^T), against MuJoCo's M
    # (central differences, error ~3e-10 absolute, see inertia_dot); the printed g_t^T g_s^T is not even a matrix
    rng = np.random.default_rng(13)
    p = truth.p
    for _ in range(20):
        _, _, gamma, gd, _, q, _ = _random_state(truth, rng)
        gs, gt, _ = _frames(p, gamma)
        Id = sum(gd[i] * (p.J_s[i] - p.J_t[i]) * (np.outer(gs[i], gt[i]) + np.outer(gt[i], gs[i])) for i in range(4))
        assert np.abs(Id - truth.inertia_dot(q, gd)).max() < 2e-9
