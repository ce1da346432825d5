"""The studies of issue 24's uncovered sections: mrp-tracking (2.70), mrp-saturated-stability (2.89)-(2.90),
eqv-matrix-gains ((3.87), (3.99)-(3.106)), and the library pieces they added."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.mrp import mrp_tracking, tracking_torque
from eqv import attitude as att
from eqv.errors import InputError
from eqv.lab.studies import Context, load_all
from eqv.trajectories import SlewingReference, omega_from_mrp_rates, relative_tracking_state

STUDIES = load_all()
REF = SlewingReference(amplitude=[0.6, 0.9, 0.4], frequency=[0.7, 0.3, 1.1], phase=[0.1, 1.0, 2.0], offset=[0.2, 0, 0])


def test_reference_rates_match_finite_differences():
    """omega_r of (2.48) against -C-dot C^T of the DCM (2.35), omega_r-dot against the difference of omega_r:
    central differences at h = 1e-5 (truncation ~1e-10, round-off ~1e-11); |sigma_r| passes 1 here."""
    t = np.linspace(0.0, 20.0, 401)
    h = 1e-5
    C = REF.dcm(t)
    W = -np.einsum("...ij,...kj->...ik", (REF.dcm(t + h) - REF.dcm(t - h)) / (2 * h), C)
    _, w, wd = REF.omega(t)
    assert np.abs(np.linalg.norm(REF.sigma(t), axis=1)).max() > 1.0
    np.testing.assert_allclose(w, np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1), atol=1e-8)
    np.testing.assert_allclose(wd, (REF.omega(t + h)[1] - REF.omega(t - h)[1]) / (2 * h), atol=1e-7)


def test_omega_from_mrp_rates_is_the_library_inverse_kinematics():
    rng = np.random.default_rng(3)
    s, sd, sdd = rng.normal(size=(3, 50, 3)) * 0.5
    w, _ = omega_from_mrp_rates(s, sd, sdd)
    np.testing.assert_allclose(w, att.omega_from_mrp_rate(s, sd), rtol=1e-13, atol=1e-14)  # (2.48)
    np.testing.assert_allclose(att.mrp_rate(s, w), sd, rtol=1e-12, atol=1e-13)  # (2.41) inverts it


def test_relative_state_against_the_attitude_module():
    rng = np.random.default_rng(4)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = rng.normal(size=(20, 3))
    t = rng.uniform(0, 10, 20)
    sigma, w_r, wd_r, dw = relative_tracking_state(q, w, REF, t)
    q_BR = att.quat_multiply(q, att.quat_conjugate(REF.quat(t)))
    C = att.dcm_from_quat(q_BR)
    _, wR, wdR = REF.omega(t)
    np.testing.assert_allclose(sigma, att.mrp_from_quat(q_BR), atol=1e-14)
    np.testing.assert_allclose(w_r, np.einsum("kij,kj->ki", C, wR), atol=1e-14)
    np.testing.assert_allclose(wd_r, np.einsum("kij,kj->ki", C, wdR) - np.cross(w, w_r), atol=1e-14)
    np.testing.assert_allclose(dw, w - w_r, atol=0)
    assert np.all(np.linalg.norm(sigma, axis=1) <= 1 + 1e-15)


def test_tracking_torque_is_mrp_tracking():
    rng = np.random.default_rng(5)
    s, w, wr, wdr = rng.normal(size=(4, 7, 3))
    I = np.array([[10.0, 1, 0.5], [1, 8, 0.2], [0.5, 0.2, 6]])
    P = np.diag([2.0, 3, 4])
    a = mrp_tracking(s, w, K=1.5, P=P, inertia=I, omega_r=wr, omega_r_dot=wdr)
    np.testing.assert_allclose(tracking_torque(s, w, wr, wdr, K=1.5, P=P, inertia=I), a, rtol=0, atol=0)
    gyro = np.cross(w, w @ I.T)
    np.testing.assert_allclose(a, -1.5 * s - (w - wr) @ P.T + wdr @ I.T + gyro, atol=1e-12)  # (2.70)


def test_reference_refuses_bad_parameters():
    with pytest.raises(InputError, match="amplitude"):
        SlewingReference(amplitude=[1.0, 2.0])
    with pytest.raises(InputError, match="frequency"):
        SlewingReference(frequency=[np.nan, 0, 0])


def test_tracking_study_quick_run():
    """The short run: every verification passes; the V and (2.75) claims are reproduced; the decay-time fit
    needs the full 300 s (not evaluable at 40 s)."""
    st = STUDIES["mrp-tracking"]
    res = st.run({**st.params, **st.quick}, Context(progress=False))
    by = {c.name: c for c in res.checks}
    assert all(c.passed for c in res.checks if c.kind == "verification"), [c.detail for c in res.checks]
    statuses = [c.status for c in res.checks if c.kind == "claim"]
    assert statuses == ["reproduced", "reproduced", "not evaluable"]
    assert res.metrics["shadow_switches"] == 1 and len(by) == len(res.checks)  # through 180 deg, located


def test_tracking_switch_is_located(monkeypatch):
    """Table 2.1's initial error tumbles through 180 deg relative to the reference: with the switch located
    MuJoCo's error follows the independent error dynamics to 1e-7; stepped across unlocated, to 1e-2 only."""
    import eqv.laws as laws

    st = STUDIES["mrp-tracking"]
    params = {**st.params, **st.quick}
    located = st.run(params, Context(progress=False)).metrics["max_sigma_difference_independent"]
    monkeypatch.setattr(laws.TrackingLoop, "switch", lambda self, s: np.ones((len(s.q), 1)))
    unlocated = st.run(params, Context(progress=False)).metrics["max_sigma_difference_independent"]
    assert located < 1e-6 < 1e-3 < unlocated


def test_tracking_study_refuses_a_long_initial_error():
    st = STUDIES["mrp-tracking"]
    with pytest.raises(InputError, match="short set"):
        st.check_params({**st.params, "sigma0": [1.0, 0.5, 0.0]})


def test_tracking_checks_can_fail_on_a_wrong_reference_derivative(monkeypatch):
    """With omega_r-dot taken in the reference frame (no - omega x omega_r term) the law is not (2.70): the
    agreement with the error dynamics and the (2.75) claim fail."""
    import eqv.laws as laws

    real = laws.relative_tracking_state

    def wrong(q, w, ref, t, sign=None):
        sigma, w_r, wd_r, dw = real(q, w, ref, t, sign)
        return sigma, w_r, wd_r + np.cross(w, w_r), dw

    monkeypatch.setattr(laws, "relative_tracking_state", wrong)
    st = STUDIES["mrp-tracking"]
    res = st.run({**st.params, **st.quick, "ref_frequency": [0.3, 0.4, 0.2]}, Context(progress=False))
    by = {c.name.split(" ")[0]: c for c in res.checks}
    assert not by["MuJoCo's"].passed
    assert by["the"].status == "not reproduced"


def test_saturated_stability_quick_run():
    """The short run: verifications pass; (2.90) holds for K_below and is violated for K_above; the end-state
    claims need the run to leave saturation (not evaluable at 40 s)."""
    st = STUDIES["mrp-saturated-stability"]
    res = st.run({**st.params, **st.quick}, Context(progress=False))
    assert all(c.passed for c in res.checks if c.kind == "verification"), [c.detail for c in res.checks]
    statuses = [c.status for c in res.checks if c.kind == "claim"]
    assert statuses == ["reproduced", "reproduced", "not evaluable", "not evaluable"]
    assert list(res.runs) == ["K0", "below", "above"] and all("V" in tr.signals for tr in res.runs.values())


@pytest.mark.parametrize(
    "change, match",
    [({"K_below": 1.5}, "K_below"), ({"K_above": 1.0}, "K_above"), ({"rest_ratio": 2.0}, "rest_ratio")],
)
def test_saturated_stability_refuses_gains_on_the_wrong_side(change, match):
    st = STUDIES["mrp-saturated-stability"]
    with pytest.raises(InputError, match=match):
        st.check_params({**st.params, **change})


def test_eqv_matrix_gains_quick_run():
    """The short run: the identity (3.86) and the per-mode forcing (3.85) hold; the bounds (3.99)-(3.101) and
    (3.106) are measured; the endgame claims need T below 1e-3 T(0) at late_from (not evaluable at 3 s)."""
    st = STUDIES["eqv-matrix-gains"]
    res = st.run({**st.params, **st.quick}, Context(progress=False))
    assert all(c.passed for c in res.checks if c.kind == "verification"), [c.detail for c in res.checks]
    statuses = [c.status for c in res.checks if c.kind == "claim"]
    assert statuses == ["reproduced", "not evaluable", "not evaluable", "reproduced", "not evaluable"]
    assert list(res.runs) == ["modes", "matrix", "xdot", "xdot_large"] and "eta" in res.runs["modes"].signals
    assert all("T" in tr.signals for tr in res.runs.values())


def test_step_rates_of_an_exponential():
    from eqv.lab.studies.eqv_gains import step_rates

    t = np.linspace(0.0, 2.0, 41)
    np.testing.assert_allclose(step_rates(t, 3.0 * np.exp(-2 * 0.7 * t)), 0.7, rtol=1e-13)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"P_eta_matrix": [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "P_eta_matrix"),
        ({"P_eta_modes": [0.4, -0.1, 1.0]}, "P_eta_modes"),
        ({"P_xdot_large": 0.0}, "P_xdot_large"),
    ],
)
def test_eqv_matrix_gains_refuses_bad_gains(change, match):
    st = STUDIES["eqv-matrix-gains"]
    with pytest.raises(InputError, match=match):
        st.check_params({**st.params, **change})


def test_error_dynamics_without_gyroscopic_term_is_linear_in_the_rates():
    """rigid_body_mrp(gyroscopic=False) with K = 0: [I] omega-dot = -[P] omega, so omega(t) = expm(-I^-1 P t) omega0."""
    from scipy.linalg import expm

    from eqv.reference import rigid_body_mrp

    I = np.array([[10.0, 1.0, 0.5], [1.0, 8.0, 0.2], [0.5, 0.2, 6.0]])
    P = np.diag([2.0, 3.0, 1.0])
    w0 = np.array([0.3, -0.2, 0.4])
    t = np.linspace(0.0, 10.0, 11)
    out = rigid_body_mrp(I, lambda s, w: -P @ w, np.zeros(3), w0, t, gyroscopic=False)
    A = -np.linalg.solve(I, P)
    np.testing.assert_allclose(out["omega"], np.array([expm(A * tk) @ w0 for tk in t]), atol=1e-10)


def test_rate_identity_errors_and_verdict():
    from eqv.metrics import identity_holds, rate_identity_errors

    t = np.linspace(0.0, 4.0, 81)
    F, Fd = np.exp(-t) * np.cos(3 * t), -np.exp(-t) * (np.cos(3 * t) + 3 * np.sin(3 * t))
    fine, coarse = rate_identity_errors(t, F, Fd)
    assert fine < 1e-4 and coarse > 8 * fine  # Simpson's rule: ~16x per halving of the spacing
    assert identity_holds((fine, coarse), 1e-3)
    assert not identity_holds(rate_identity_errors(t, F, 1.01 * Fd), 1e-3)  # a wrong rate does not converge
    assert identity_holds((1e-12, 1e-12), 1e-6)  # at the rounding floor


def test_tracking_batch_equals_single_runs():
    from eqv.lab.studies.tracking import _run_batch

    st = STUDIES["mrp-tracking"]
    a = {**st.params, **st.quick}
    b = {**a, "sigma0": [0.1, 0.3, -0.2], "delta_omega0": [0.0, 0.05, 0.0]}
    both = _run_batch([a, b], Context(progress=False))
    for p, res in zip((a, b), both):
        (alone,) = _run_batch([p], Context(progress=False))
        np.testing.assert_allclose(res.runs["mujoco"]["sigma"], alone.runs["mujoco"]["sigma"], rtol=0, atol=1e-12)
