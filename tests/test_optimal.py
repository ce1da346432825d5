"""MRP optimal control with the costate switching condition (2.3.5): equations, solver, study."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eqv import attitude as att
from eqv import optimal as opt
from eqv.errors import EqvError

RNG = np.random.default_rng(20240607)
FULL_I = np.array([[0.5, 0.1, 0.05], [0.1, 1.0, 0.02], [0.05, 0.02, 0.7]])


def _problem(**kw):
    base = dict(inertia=FULL_I, K2=np.diag([1.0, 2.0, 3.0]), K4=np.diag([3.0, 4.0, 5.0]), R=np.diag([1.0, 5.0, 2.0]))
    base.update(kw)
    return opt.OptimalProblem.table_2_3(**base)


# ---------------------------------------------------------------------------------------------
# equations
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("penalty", ["g", "G"])
def test_state_costate_equations_are_hamiltons(penalty):
    """(2.99)-(2.103) with (2.104), (2.107): z_dot = (dH/dLambda, -dH/dx) of (2.101), derivatives by complex step."""
    P = _problem(penalty=penalty)
    for _ in range(5):
        z = RNG.normal(size=12) * np.r_[np.full(3, 0.8), np.ones(9)]
        gH = opt.kernels._cs_jacobian(lambda zz: opt.hamiltonian(P, zz), z)[0]
        f = opt.state_costate_rhs(P, z)
        np.testing.assert_allclose(f[:6], gH[6:], atol=1e-13)
        np.testing.assert_allclose(f[6:], -gH[:6], atol=1e-13)
        # dH/du = R u + I^-1 Lambda_omega = 0 at the control (2.104)
        u = opt.optimal_control(P, z[9:12])
        np.testing.assert_allclose(P.R @ u + np.linalg.solve(P.inertia, z[9:12]), 0.0, atol=1e-13)


def test_kernels_match_attitude_module():
    s = RNG.normal(size=(6, 3))
    w = RNG.normal(size=(6, 3))
    np.testing.assert_allclose(opt.kernels._shadow(s), att.mrp_shadow(s), rtol=1e-14)
    np.testing.assert_allclose(0.25 * opt.kernels._B_times(s, w), att.mrp_rate(s, w), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(opt.kernels._BT_times(s, w), np.einsum("...ji,...j->...i", att.mrp_B(s), w), atol=1e-13)
    np.testing.assert_allclose(opt.kernels._penalty(s, "g"), att.penalty_g(s, "mrp"), rtol=1e-14)
    np.testing.assert_allclose(opt.kernels._penalty(s, "G"), att.penalty_G(s), rtol=1e-14)
    np.testing.assert_allclose(opt.kernels._quat_from_mrp(s), att.quat_from_mrp(s), rtol=1e-14, atol=1e-16)
    # g = sin^2(Phi/2) (2.93) = 1 - beta0^2 used by the Euler-parameter stage
    q = att.quat_from_mrp(s)
    np.testing.assert_allclose(opt.quaternion._quat_penalty(q, "g", "switching"), att.penalty_g(q, "quat"), atol=1e-15)


@pytest.mark.parametrize("kind", ["g", "G"])
def test_penalty_gradient(kind):
    for _ in range(4):
        s = RNG.normal(size=3)
        g = opt.kernels._cs_jacobian(lambda x: opt.kernels._penalty(x, kind), s)[0]
        np.testing.assert_allclose(opt.kernels._penalty_gradient(s, kind), g, atol=1e-14)


def test_costate_switch_is_the_adjoint_coordinate_change():
    """(2.121) = inverse transpose of the Jacobian of (2.36); (2.122) on one axis; the map is an involution."""
    for _ in range(5):
        s, lam = RNG.normal(size=3), RNG.normal(size=3)
        D = opt.kernels._cs_jacobian(opt.kernels._shadow, s)  # d sigma^S / d sigma
        np.testing.assert_allclose(opt.costate_switch_matrix(s), np.linalg.inv(D).T, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(opt.switch_costate(s, lam), np.linalg.inv(D).T @ lam, rtol=1e-12, atol=1e-12)
        z = RNG.normal(size=12)
        np.testing.assert_allclose(opt.switch_map(opt.switch_map(z)), z, rtol=1e-12, atol=1e-13)
    e = np.array([0.6, -0.0, 0.8])
    for mag in (0.3, 1.0, 2.5):
        np.testing.assert_allclose(opt.switch_costate(mag * e, 1.7 * e), mag**2 * 1.7 * e, atol=1e-14)  # (2.122)


def test_hamiltonian_continuous_under_any_switch():
    """(2.123)-(2.125): H(z) = H(switch(z)) for any sigma, and |Lambda_sigma| kept on |sigma| = 1 (Corollary 2.1)."""
    P = _problem()
    for _ in range(10):
        z = RNG.normal(size=12)
        z[0:3] *= RNG.uniform(0.2, 3.0)
        assert abs(opt.hamiltonian(P, opt.switch_map(z)) - opt.hamiltonian(P, z)) < 1e-12
        # the costate equation's f^T Lambda_sigma term is continuous too, so Lambda_omega_dot is
        zp = opt.switch_map(z)
        np.testing.assert_allclose(opt.state_costate_rhs(P, zp)[9:], opt.state_costate_rhs(P, z)[9:], atol=1e-12)
        z[0:3] /= np.linalg.norm(z[0:3])
        assert abs(np.linalg.norm(opt.switch_map(z)[6:9]) - np.linalg.norm(z[6:9])) < 1e-14


def test_quaternion_costate_chain_rule_reproduces_2121():
    """Lambda_sigma from an Euler-parameter costate by the chain rule, in either set, obeys (2.121)."""
    for _ in range(5):
        s, lb = RNG.normal(size=3), RNG.normal(size=4)
        q = opt.kernels._quat_from_mrp(s)
        ls = opt.quaternion._dq_dsigma_T_times(s, lb)
        ss = att.mrp_shadow(s)
        np.testing.assert_allclose(opt.kernels._quat_from_mrp(ss), -q, atol=1e-14)  # beta = -q(sigma^S)
        np.testing.assert_allclose(
            -opt.quaternion._dq_dsigma_T_times(ss, lb), opt.switch_costate(s, ls), rtol=1e-11, atol=1e-12
        )


def test_single_axis_is_the_3d_problem_on_one_axis():
    """The 1D equations (2.127)-(2.132) are (2.99)-(2.103) with I = R = 1, K3 = K4 = 0 along an axis."""
    P = opt.OptimalProblem(np.eye(3), 1.0, 1.0, 1e-300, 1e-300, 1.0, [0.1, 0, 0], [0, 0, 0], 1.0)
    e = np.array([0.0, 0.6, 0.8])
    for _ in range(5):
        s, w, ls, lw = RNG.normal(size=4)
        f3 = opt.state_costate_rhs(P, np.concatenate((s * e, w * e, ls * e, lw * e)))
        f1 = opt.single_axis_rhs(np.array([s, w, ls, lw]))
        np.testing.assert_allclose(f3.reshape(4, 3), np.outer(f1, e), atol=1e-14)


# ---------------------------------------------------------------------------------------------
# single-axis analytic problem (2.126)-(2.136), any switching surface
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "phi0_deg, phif_deg, c",
    [
        (100, 300, 1.0),
        (100, 300, 0.5),
        (100, 300, 0.8),
        (100, 300, 1.5),
        (100, 300, 3.0),
        (100, 300, 5.0),
        (-60, -250, 1.0),
        (-60, -250, 0.7),
    ],
)
def test_single_axis_matches_analytic(phi0_deg, phif_deg, c):
    p = opt.SingleAxisProblem(np.deg2rad(phi0_deg), np.deg2rad(phif_deg), c)
    for form in opt.FORMULATIONS:
        if form == "shadow" and not phi0_deg * phif_deg > 0:
            continue
        s = opt.solve_single_axis(p, form)
        a = opt.single_axis_analytic(p, s.t, form)
        for key in ("sigma", "omega", "u", "lam_sigma", "lam_omega"):  # (2.130), (2.131), (2.133), (2.134)
            np.testing.assert_allclose(getattr(s, key), a[key], rtol=0, atol=1e-8, err_msg=f"{form} {key} c={c}")
        assert abs(s.J - p.k**2 * p.tf / 6.0) < 1e-8
        if form == "switching":
            assert len(s.switches) == len(p.switch_times())
            for ev, t1 in zip(s.switches, p.switch_times()):
                assert abs(ev.t - t1) < 1e-10
                sm = np.tan(opt.single_axis._single_axis_phi(p, t1) / 4.0)
                assert abs(abs(ev.z_minus[0]) - c) < 1e-10
                lam_minus = -8.0 * p.k / (1.0 + sm**2)  # (2.133)
                assert abs(ev.z_plus[2] - sm**2 * lam_minus) < 1e-8  # (2.136)
                assert ev.costate_jump_error < 1e-9 and ev.H_jump < 1e-8
        else:
            assert not s.switches


def test_single_axis_switch_only_on_upward_crossing():
    """With c < 1 the shadow set starts at |sigma^S| = 1/c > c: no chattering, exactly one switch."""
    p = opt.SingleAxisProblem(np.deg2rad(100), np.deg2rad(300), 0.5)
    s = opt.solve_single_axis(p, "switching")
    assert len(s.switches) == 1
    k = s.t >= s.switches[0].t
    assert np.all(np.abs(s.sigma[k]) <= 1.0 / 0.5 + 1e-12) and np.min(np.abs(s.sigma[k])) < 0.5


# ---------------------------------------------------------------------------------------------
# solver on a short (cheap) version of the Table 2.3 problem
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short():
    P = opt.OptimalProblem.table_2_3(tf=3.0)
    direct = opt.solve_direct(P, intervals=10)
    sols = {f: opt.solve(P, f, guess=direct, nodes=10, n_out=301) for f in opt.FORMULATIONS}
    return P, direct, sols


def test_short_problem_three_formulations(short):
    P, direct, sols = short
    sw, pure, shadow = sols["switching"], sols["sigma"], sols["shadow"]
    assert all(s.converged and s.residual < 1e-10 and s.defect < 1e-9 for s in sols.values())
    J = [s.J for s in sols.values()]
    assert np.ptp(J) / J[0] < 1e-9
    assert abs(direct.J - J[0]) / J[0] < 1e-2  # the first stage is close but only approximately optimal
    assert len(sw.switches) == 1
    for s in sols.values():
        assert np.ptp(s.H) < 1e-8  # autonomous: H constant along the optimum
    # pure sigma^S is the pure sigma solution mapped by (2.36), (2.121) at every time
    np.testing.assert_allclose(shadow.state_at(sw.t[::10]), opt.switch_map(pure.state_at(sw.t[::10])), atol=1e-8)
    # state_at in a requested set, and the control at a time
    ev = sw.switches[0]
    np.testing.assert_allclose(sw.state_at(ev.t - 1e-9, shadow=True), sw.state_at(ev.t), atol=1e-7)
    np.testing.assert_allclose(sw.control_at(1.0), pure.control_at(1.0), atol=1e-9)
    assert abs(np.sum(ev.z_minus[:3] ** 2) - P.c**2) < 1e-10  # on the surface


def test_guess_is_consistent_in_both_sets(short):
    _, direct, _ = short
    for t in (0.0, 0.7, 2.9):
        np.testing.assert_allclose(
            direct.guess(t, True), opt.switch_map(direct.guess(t, False)), rtol=1e-10, atol=1e-10
        )


def test_gradient_check_has_teeth(short):
    """dJ/du ~ 0 at the solution; a perturbed control (u* scaled by 1.05) fails the check clearly."""
    P, _, sols = short
    s = sols["switching"]
    assert opt.gradient_check(s, n_directions=1).max_relative < 1e-6
    bad = opt.control_gradient_check(P, lambda t: 1.05 * s.control_at(t), s.t, n_directions=2)
    assert bad.max_relative > 1e-3


def test_cost_of_control_is_the_optimal_cost(short):
    _, _, sols = short
    s = sols["sigma"]
    assert abs(opt.cost_of_control(s.problem, s.control_at) - s.J) < 1e-9 * s.J


def test_non_convergence_raises(short):
    P, direct, _ = short
    with pytest.raises(opt.ConvergenceError, match="did not converge in 1 iterations"):
        opt.solve(P, "switching", guess=direct, nodes=10, max_iter=1)
    assert issubclass(opt.ConvergenceError, EqvError) and not issubclass(
        opt.ConvergenceError, ValueError
    )  # exit 1, not 2
    # from a useless guess (u = 0 throughout) Newton fails and says so; it never returns a result
    zero = opt.DirectSolution(P, direct.t_nodes, np.zeros_like(direct.u_nodes), np.nan, np.nan, 0)
    with pytest.raises(opt.ConvergenceError):
        opt.solve(opt.OptimalProblem.table_2_3(tf=3.0), "sigma", guess=zero, nodes=10, max_iter=2)
    with pytest.raises(opt.ConvergenceError, match="did not converge"):
        opt.solve_single_axis(opt.SingleAxisProblem(1.0, 5.0), max_iter=1)


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(K1=0.0), "K1"),
        (dict(K3=-1.0), "K3"),
        (dict(K1=np.nan), "K1"),
        (dict(R=0.0), "R"),
        (dict(K2=np.diag([1.0, -1.0, 1.0])), "K2"),
        (dict(K4=[[1, 2, 0], [0, 1, 0], [0, 0, 1]]), "K4"),
        (dict(inertia=[0.5, -1.0, 0.7]), "inertia"),
        (dict(inertia=np.ones((2, 2))), "inertia"),
        (dict(tf=0.0), "tf"),
        (dict(tf=-1.0), "tf"),
        (dict(tf=np.inf), "tf"),
        (dict(sigma0=[np.nan, 0, 0]), "sigma0"),
        (dict(sigma0=[0.1, 0.2]), "sigma0"),
        (dict(omega0=[0, np.inf, 0]), "omega0"),
        (dict(omega0="fast"), "omega0"),
        (dict(penalty="h"), "penalty"),
        (dict(c=0.0), "c"),
        (dict(penalty="G", c=1.5), "c must be 1"),
    ],
)
def test_bad_problem_data(kw, match):
    with pytest.raises(ValueError, match=match):
        opt.OptimalProblem.table_2_3(**kw)


def test_bad_solver_arguments(short):
    P, direct, _ = short
    with pytest.raises(ValueError, match="formulation"):
        opt.solve(P, "euler", guess=direct)
    with pytest.raises(ValueError, match="nodes"):
        opt.solve(P, guess=direct, nodes=1)
    with pytest.raises(ValueError, match="tol"):
        opt.solve(P, guess=direct, tol=-1.0)
    with pytest.raises(ValueError, match="max_iter"):
        opt.solve(P, guess=direct, max_iter=0)
    with pytest.raises(ValueError, match="different problem"):
        opt.solve(opt.OptimalProblem.table_2_3(), guess=direct)
    with pytest.raises(ValueError, match="shadow set"):
        opt.solve(opt.OptimalProblem.table_2_3(sigma0=[0, 0, 0]), "shadow")
    with pytest.raises(ValueError, match="intervals"):
        opt.solve_direct(P, intervals=0)
    with pytest.raises(ValueError, match="phi0"):
        opt.SingleAxisProblem(7.0, 1.0)
    with pytest.raises(ValueError, match="tf"):
        opt.SingleAxisProblem(1.0, 2.0, tf=0.0)
    with pytest.raises(ValueError, match="c"):
        opt.SingleAxisProblem(1.0, 2.0, c=-1.0)
    with pytest.raises(ValueError, match="shadow"):
        opt.solve_single_axis(opt.SingleAxisProblem(-1.0, 2.0), "shadow")


# ---------------------------------------------------------------------------------------------
# the study (Table 2.3, Figs 2.9-2.10)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def study_result():
    from eqv.lab.studies import get
    from eqv.lab.studies.registry import Context

    study = get("mrp-optimal")
    return study, study.run(dict(study.params), Context(progress=False))


def test_study_registered(study_result):
    study, _ = study_result
    assert study.ref == "2.3.5, Table 2.3, Figs 2.9-2.10" and tuple(f.number for f in study.figures) == ("2.9", "2.10")
    json.dumps(study.params)


def test_study_acceptance(study_result):
    _, res = study_result
    failed = [f"{c.name}: {c.detail}" for c in res.checks if not c.ok]
    assert not failed, failed
    m = res.metrics
    J = list(m["J"].values())
    assert np.ptp(J) / J[0] < 1e-6
    assert m["attitude_max_diff_rad"] < 1e-5
    assert m["H_jump_2125"] < 1e-8
    assert m["costate_jump_error_2121"] < 1e-8 and m["costate_jump_independent"]["pure_pair_vs_2121"] < 1e-8
    assert m["lam_sigma_norm_jump"] < 1e-8
    assert m["single_axis_max_error"] < 1e-8
    assert m["gradient_check"]["max_relative"] < 1e-5
    assert m["Phi_deg"]["initial"] < 180.0 < m["Phi_deg"]["max"]  # rotates through Phi = 180 deg
    assert len(m["u"]["t"]) == len(m["u"]["u"]) and len(m["u"]["u"][0]) == 3
    json.dumps(m)
    json.dumps(res.reference)
    assert m["runtime_s"]["total"] < 60.0


def test_study_trajectory(study_result):
    _, res = study_result
    runs = res.runs
    n = runs["optimal"].t.size
    keys = [("optimal", k) for k in ("Phi", "omega", "u")]
    keys += [(f, k) for f in ("switching", "sigma", "shadow") for k in ("sigma", "costate")]
    for run, key in keys:
        assert runs[run][key].shape[0] == n == runs[run].t.size, (run, key)
    assert np.all(
        np.linalg.norm(runs["switching"]["sigma"], axis=1) <= 1.0 + 1e-9
    )  # combined set stays in the unit sphere
    assert np.max(np.linalg.norm(runs["sigma"]["sigma"], axis=1)) > 1.0
