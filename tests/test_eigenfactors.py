"""Eigenfactors M = C^T S^2 C, the warm-started Jacobi sweep and the eigenfactor rates (3.31)-(3.36)."""

import numpy as np
import pytest
import scipy.linalg

from eqv import eigenfactors as ef


def _spd(rng, n, cond=10.0):
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = np.exp(rng.uniform(0, np.log(cond), n))
    return (Q * lam) @ Q.T


def _path(t):
    """A smooth SPD path M(t) with distinct eigenvalues and rotating eigenvectors (n = 4)."""
    a = np.array([[0, 1, 0.3, 0], [-1, 0, 0.2, 0.5], [-0.3, -0.2, 0, 0.7], [0, -0.5, -0.7, 0]])
    R = scipy.linalg.expm(a * t)
    return (R * np.array([1.0, 2.0 + 0.5 * np.sin(t), 3.5, 5.0])) @ R.T


def test_reconstruction_and_orthogonality_against_scipy():
    # 300 seeded SPD matrices, n = 1..10; tolerance 1e-12: a few ulps times n for LAPACK eigh
    rng = np.random.default_rng(0)
    for k in range(300):
        n = 1 + k % 10
        M = _spd(rng, n, cond=1e4)
        F = ef.eigenfactors(M)
        assert np.linalg.norm(F.matrix() - M) / np.linalg.norm(M) < 1e-12
        assert np.linalg.norm(F.C @ F.C.T - np.eye(n)) < 1e-12
        np.testing.assert_allclose(F.lam, scipy.linalg.eigh(M, eigvals_only=True), rtol=1e-12)
        np.testing.assert_allclose(F.S**2, F.lam, rtol=1e-15)
        assert np.all(np.diff(F.lam) >= 0)
        idx = np.argmax(np.abs(F.C), axis=1)
        assert np.all(F.C[np.arange(n), idx] > 0)
        assert F.sweeps == 0


def test_warm_start_converges_to_eigh_up_to_order_and_sign():
    rng = np.random.default_rng(1)
    for n in (2, 3, 5, 8, 16):
        M = _spd(rng, n)
        F = ef.eigenfactors(M)
        dM = rng.normal(size=(n, n)) * 1e-3
        M2 = M + dM + dM.T
        G = ef.eigenfactors(M2, F)
        ref = ef.align(ef.eigenfactors(M2), G)
        assert np.linalg.norm(G.matrix() - M2) / np.linalg.norm(M2) < 1e-13
        assert np.linalg.norm(G.C @ G.C.T - np.eye(n)) < 1e-13
        np.testing.assert_allclose(G.lam, ref.lam, rtol=1e-13)
        assert np.abs(G.C - ref.C).max() < 1e-10  # eigenvector condition ~ 1/gap
        assert 1 <= G.sweeps <= 4
        # signs and order continue those of F (small perturbation)
        assert np.all(np.einsum("ij,ij->i", G.C, F.C) > 0.99)


def test_one_sweep_is_quadratically_convergent():
    # Appendix A: one sweep from a close estimate; error ~ (perturbation)^2
    rng = np.random.default_rng(2)
    M = _spd(rng, 5)
    F = ef.eigenfactors(M)
    errs = []
    for h in (1e-2, 1e-3):
        dM = h * np.diag(np.ones(4), 1)
        M2 = M + dM + dM.T
        G = ef.eigenfactors(M2, F, sweeps=1)
        errs.append(np.linalg.norm(G.matrix() - M2))
    assert errs[1] < errs[0] * 3e-2  # at least ~quadratic in h (factor 100 ideally)
    assert errs[1] < 1e-6


def test_compiled_kernel_matches_python_loop():
    rng = np.random.default_rng(3)
    M = _spd(rng, 6)
    C0 = ef.eigenfactors(M).C
    M2 = M + 1e-2 * np.eye(6)[::-1]
    a = ef._warm_kernel(M2, C0, 1e-15, 30)
    b = ef._warm_py(M2, C0.copy(), 1e-15, 30)
    assert a[2] == b[2]
    np.testing.assert_allclose(a[0], b[0], atol=1e-15)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-15)


def test_crossing_eigenvalues_keep_their_labels():
    # M(t) = R diag(1 + t, 2 - t) R^T crosses at t = 0.5 with fixed eigenvectors: tracked labels keep 1+t
    R = np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
    F = ef.eigenfactors(R @ np.diag([1.0, 2.0]) @ R.T)
    for t in np.linspace(0.0, 1.0, 41)[1:]:
        F = ef.eigenfactors(R @ np.diag([1 + t, 2 - t]) @ R.T, F)
        np.testing.assert_allclose(F.lam, [1 + t, 2 - t], atol=1e-14)
    np.testing.assert_allclose(np.abs(F.C @ R), np.eye(2), atol=1e-14)


def test_rates_against_finite_differences_of_eigh():
    # (3.32)-(3.36): lamdot = mu_ii, sdot, Cdot = -Omega C vs central differences (h = 1e-5, error ~1e-9)
    t, h = 0.7, 1e-5
    F = ef.eigenfactors(_path(t))
    Fp, Fm = ef.align(ef.eigenfactors(_path(t + h)), F), ef.align(ef.eigenfactors(_path(t - h)), F)
    Mdot = (_path(t + h) - _path(t - h)) / (2 * h)
    mu = ef.mu_matrix(F, Mdot)
    np.testing.assert_allclose(ef.lam_dot(mu), (Fp.lam - Fm.lam) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(ef.sdot(F, mu), (Fp.S - Fm.S) / (2 * h), atol=1e-8)
    Om = ef.omega_matrix(F, mu)
    np.testing.assert_allclose(Om, -Om.T, atol=0)
    np.testing.assert_allclose(ef.cdot(F, Om), (Fp.C - Fm.C) / (2 * h), atol=1e-8)


def test_omega_near_equal_branch_uses_fallback():
    F = ef.eigenfactors(np.diag([1.0, 1.0 + 1e-12, 3.0]))
    mu = np.array([[0.1, 0.2, 0.3], [0.2, 0.0, 0.1], [0.3, 0.1, 0.0]])
    assert ef.near_equal(F)[0, 1] and not ef.near_equal(F)[0, 2]
    Om = ef.omega_matrix(F, mu)
    assert Om[0, 1] == 0.0 and np.isfinite(Om).all()
    fb = np.zeros((3, 3))
    fb[0, 1], fb[1, 0] = 0.25, -0.25
    Om2 = ef.omega_matrix(F, mu, fallback=fb)
    assert Om2[0, 1] == 0.25 and Om2[1, 0] == -0.25
    np.testing.assert_allclose(Om2[0, 2], mu[0, 2] / (F.lam[2] - F.lam[0]), rtol=1e-15)


def test_eqv_velocity_round_trip_and_energy():
    rng = np.random.default_rng(4)
    M = _spd(rng, 4)
    F = ef.eigenfactors(M)
    v = rng.normal(size=(7, 4))
    eta = ef.eqv_velocity(F, v)
    np.testing.assert_allclose(ef.velocity_from_eqv(F, eta), v, atol=1e-13)
    np.testing.assert_allclose(0.5 * (eta**2).sum(-1), 0.5 * np.einsum("ki,ij,kj->k", v, M, v), rtol=1e-13)


@pytest.mark.parametrize(
    "M, msg",
    [
        (np.array([[1.0, 0.1], [0.0, 1.0]]), "symmetric"),
        (np.array([[1.0, 2.0], [2.0, 1.0]]), "positive definite"),
        (np.array([[1.0, np.nan], [np.nan, 1.0]]), "finite"),
        (np.ones(3), "square"),
        (np.ones((2, 3)), "square"),
    ],
)
def test_bad_matrices_raise(M, msg):
    with pytest.raises(ValueError, match=msg):
        ef.eigenfactors(M)


def test_bad_warm_starts_raise():
    F = ef.eigenfactors(np.diag([1.0, 2.0]))
    with pytest.raises(ValueError, match="2x2"):
        ef.eigenfactors(np.eye(3), F)
    R = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    with pytest.raises(ValueError, match="cannot be continued"):  # turned 17 deg, limit 5.7 deg
        ef.eigenfactors(R @ np.diag([1.0, 2.0]) @ R.T, F, max_rotation=0.1)
    with pytest.raises(ValueError, match="cannot be continued"):  # sweeps do not converge
        ef.jacobi_sweeps(R @ np.diag([1.0, 2.0]) @ R.T, F.C, max_sweeps=0)
    with pytest.raises(TypeError):
        ef.eigenfactors(np.eye(2), previous=np.eye(2))
    with pytest.raises(ValueError, match="positive definite"):
        ef.eigenfactors(np.diag([1.0, -2.0]), F)


def test_large_warm_start_by_eigh_keeps_labels_and_signs():
    """n > EIGH_ABOVE_N: eigh re-labelled to the previous factors equals the Jacobi continuation."""
    rng = np.random.default_rng(5)
    n = ef.EIGH_ABOVE_N + 8
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    M = Q @ np.diag(np.linspace(1.0, 5.0, n)) @ Q.T
    F = ef.eigenfactors(M)
    dM = 1e-3 * rng.normal(size=(n, n))
    M2 = M + 0.5 * (dM + dM.T)
    G = ef.eigenfactors(M2, F)
    C_j, lam_j, _ = ef.jacobi_sweeps(M2, F.C)
    assert G.sweeps == 0
    assert np.abs(G.C - C_j).max() < 1e-10 and np.abs(G.lam - lam_j).max() < 1e-12
    assert np.abs(G.C.T @ np.diag(G.lam) @ G.C - M2).max() < 1e-12 * np.abs(M2).max() * n


def test_near_equal_branch_of_3_33_uses_the_extrapolated_rate():
    """M(t) = R(t) diag(1, 1 + 1e-12) R(t)^T, R turning at w = 0.7 rad/s: C = R^T, Omega_21 = w exactly.

    The first branch of (3.33), mu_12 / (lam_2 - lam_1), divides the rounding error of a
    finite-difference Mdot (~5e-13) by the 1e-12 gap and misses Omega by O(0.1); below eps the second
    branch takes the caller's extrapolated Omega (3.33), here exact, and without one it returns 0.
    """
    w, gap = 0.7, 1e-12

    def R(t):
        c, s = np.cos(w * t), np.sin(w * t)
        return np.array([[c, -s], [s, c]])

    lam = np.array([1.0, 1.0 + gap])
    t, h = 0.3, 1e-4
    M_of = lambda t: R(t) @ np.diag(lam) @ R(t).T  # noqa: E731
    F = ef.from_arrays(R(t).T, np.sqrt(lam))
    Md = (M_of(t + h) - M_of(t - h)) / (2 * h)
    mu = ef.mu_matrix(F, Md)
    Cdot = ((R(t + h) - R(t - h)) / (2 * h)).T
    exact = -Cdot @ F.C.T  # Cdot = -Omega C (3.31)
    assert np.allclose(exact, [[0, -w], [w, 0]], atol=1e-7)
    assert ef.near_equal(F)[0, 1] and ef.near_equal(F)[1, 0] and not ef.near_equal(F)[0, 0]
    direct = mu[0, 1] / (lam[1] - lam[0])
    assert abs(direct - exact[0, 1]) > 1e-2  # the first branch is useless this close
    assert np.allclose(ef.omega_matrix(F, mu, fallback=exact), exact, atol=1e-12)
    assert np.allclose(ef.omega_matrix(F, mu), 0.0)
    # away from the near-equal set the first branch is exact: the same rotation with a gap of 0.5
    lam2 = np.array([1.0, 1.5])
    F2 = ef.from_arrays(R(t).T, np.sqrt(lam2))
    Md2 = (R(t + h) @ np.diag(lam2) @ R(t + h).T - R(t - h) @ np.diag(lam2) @ R(t - h).T) / (2 * h)
    assert np.allclose(ef.omega_matrix(F2, ef.mu_matrix(F2, Md2)), exact, atol=1e-7)


def test_rotation_sweeps_continue_labels_and_signs_like_jacobi():
    # simultaneous rotations (the BLAS warm start above EIGH_ABOVE_N) reach the Jacobi continuation
    rng = np.random.default_rng(11)
    for n in (20, 40):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        M = Q @ np.diag(np.linspace(1.0, 5.0, n)) @ Q.T
        F = ef.eigenfactors(M)
        dM = 1e-3 * rng.normal(size=(n, n))
        M2 = M + 0.5 * (dM + dM.T)
        C, lam, k = ef.rotation_sweeps(M2, F.C)
        C_j, lam_j, _ = ef.jacobi_sweeps(M2, F.C)
        assert k <= 6 and np.abs(C - C_j).max() < 1e-9 and np.abs(lam - lam_j).max() < 1e-11
        G = ef.eigenfactors(M2, F)  # the n > EIGH_ABOVE_N warm start uses them
        assert np.abs(G.C - C_j).max() < 1e-9


def test_refactor_keeps_a_repeated_eigenspace_continuous_and_residual_measures_drift():
    # a triple eigenvalue (a free sphere's inertia) at every configuration: any basis of the eigenspace
    # factors M; refactor keeps the one nearest to the previous factors (Procrustes), not a 45-deg turn
    rng = np.random.default_rng(12)
    Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    lam = np.array([1.0, 2.0, 2.0, 2.0, 3.0, 4.0])
    M = Q @ np.diag(lam) @ Q.T
    F = ef.eigenfactors(M)
    G = ef.refactor(M, F)
    assert np.abs(G.C - F.C).max() < 1e-12
    assert ef.factor_residual(G, M) < 1e-14
    drift = ef.Eigenfactors(C=F.C, S=F.S * (1 + 1e-7), lam=F.lam * (1 + 2e-7))
    assert 1e-7 < ef.factor_residual(drift, M) < 3e-7
    assert ef.min_gap(F) < 1e-14 and ef.min_gap(ef.eigenfactors(np.diag([1.0, 3.0]))) == 2.0 / 3.0


def test_near_equal_is_relative_to_the_pair():
    # eigenvalues 1e-5 and 1.001e-5 under a largest one of 1e5: far apart for the pair (a 1e-3 gap),
    # not a (3.33) branch pair; a max(lam)-relative threshold had put them on the branch
    F = ef.eigenfactors(np.diag([1e-5, 1.001e-5, 1e5]))
    assert not ef.near_equal(F).any()
    assert ef.near_equal(ef.eigenfactors(np.diag([1.0, 1.0 + 1e-12, 3.0])))[0, 1]


def test_rotation_sweeps_refuse_turns_too_large_to_orthogonalise():
    # from an unrelated basis the angles reach pi/4 and R = I - X + X^2/2 is far from orthogonal: the
    # iteration says so (InputError) instead of letting Newton-Schulz diverge to NaN, and the warm start
    # of eigenfactors falls back to eigh re-labelled to the previous factors
    rng = np.random.default_rng(5)
    n = 24
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    M = Q @ np.diag(np.linspace(1.0, 9.0, n)) @ Q.T
    far, _ = np.linalg.qr(rng.normal(size=(n, n)))
    with pytest.raises(ValueError, match="cannot be continued"):
        ef.rotation_sweeps(M, far)
    G = ef.eigenfactors(M, ef.Eigenfactors(C=far, S=np.ones(n), lam=np.ones(n)), max_rotation=None)
    assert np.all(np.isfinite(G.C)) and ef.factor_residual(G, M) < 1e-12
    assert np.abs(G.C @ G.C.T - np.eye(n)).max() < 1e-12
