"""Issue 24's remaining sections: the asymmetric stereographic parameters eta of 2.4 ((2.137)-(2.141),
``asp-spinning-body``) and the library pieces they added."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eqv import attitude as att
from eqv.errors import InputError
from eqv.lab.studies import Context, load_all
from eqv.reference import rigid_body_eta

STUDIES = load_all()


@pytest.fixture(scope="module")
def quats() -> np.ndarray:
    q = np.random.default_rng(11).normal(size=(3000, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_dcm_from_eta_is_scipys_rotation(quats):
    eta = att.asp_from_quat(quats, 1, -1.0)  # (2.137)
    C = Rotation.from_quat(quats[:, [1, 2, 3, 0]]).as_matrix().transpose(0, 2, 1)
    np.testing.assert_allclose(att.dcm_from_eta(eta), C, rtol=0, atol=1e-13)  # (2.141)
    np.testing.assert_allclose(att.dcm_from_eta(att.asp_shadow(eta, 1, -1.0)), C, rtol=0, atol=1e-13)  # (2.139)


def test_dcm_from_eta_errata_and_huge_input():
    # eta = 0 is a 180 deg rotation about b1: C = diag(1, -1, -1); the printed "+ Sigma^2" gives +1 on (2, 2)
    np.testing.assert_allclose(att.dcm_from_eta([0.0, 0.0, 0.0]), np.diag([1.0, -1.0, -1.0]), atol=0)
    # printed (1, 2) entry "8 eta_1 eta_3 + 4 eta_1 Sigma" against beta of (2.137) inverted
    eta = np.array([0.3, -0.2, 0.5])
    C = att.dcm_from_quat(att.quat_from_asp(eta, 1, -1.0))
    S = 1 - eta @ eta
    assert C[0, 1] == pytest.approx((8 * eta[0] * eta[2] + 4 * eta[1] * S) / (1 + eta @ eta) ** 2, abs=1e-15)
    assert abs(C[0, 1] - (8 * eta[0] * eta[2] + 4 * eta[0] * S) / (1 + eta @ eta) ** 2) > 1e-2
    # |eta| -> inf is beta = (0, -1, 0, 0), a 360 deg rotation: finite and exact from the scaled vector
    np.testing.assert_allclose(att.dcm_from_eta([1e200, 3e199, 0.0]), np.diag([1.0, -1.0, -1.0]), atol=1e-15)


def test_eta_kinematics_2_140(quats):
    rng = np.random.default_rng(12)
    w = rng.normal(size=(len(quats), 3))
    eta = att.asp_from_quat(quats, 1, -1.0)
    rate = att.eta_rate(eta, w)
    scale = (1 + np.sum(eta**2, axis=1))[:, None]
    np.testing.assert_allclose(rate / scale, att.asp_rate(eta, w, 1, -1.0) / scale, rtol=0, atol=1e-13)
    # against a central difference of (2.137) along the Euler parameter kinematics (2.11)
    h = 1e-6
    qd = att.quat_rate(quats, w)

    def at(s: float) -> np.ndarray:
        q = quats + s * qd
        return att.asp_from_quat(q / np.linalg.norm(q, axis=1, keepdims=True), 1, -1.0)

    ok = np.linalg.norm(eta, axis=1) < 3
    np.testing.assert_allclose(((at(h) - at(-h)) / (2 * h))[ok], rate[ok], rtol=0, atol=1e-7)
    # the printed first row of (2.140) (not garbled): (-1 - e1^2 + e2^2 + e3^2), 2(e1 e3 - e2), -2(e1 e2 + e3)
    e1, e2, e3 = eta.T
    np.testing.assert_allclose(
        att.eta_B(eta)[:, 0], np.stack([-1 - e1**2 + e2**2 + e3**2, 2 * (e1 * e3 - e2), -2 * (e1 * e2 + e3)], -1)
    )


@pytest.mark.parametrize("axis", [0, 1, 2, 3])
@pytest.mark.parametrize("a", [-1.0, -0.4, 0.0, 0.6])
def test_asp_rate_matches_finite_differences(quats, axis, a):
    q = quats[np.abs(quats[:, axis] - a) > 0.2][:200]
    w = np.random.default_rng(13).normal(size=(len(q), 3))
    xi = att.asp_from_quat(q, axis, a)
    low = q[:, axis] < a
    rate = np.empty_like(xi)
    for lower in (False, True):
        m = low == lower
        if m.any():
            rate[m] = att.asp_rate(xi[m], w[m], axis, a, lower=lower)
    h = 1e-6
    qd = att.quat_rate(q, w)
    fd = (att.asp_from_quat(q + h * qd, axis, a) - att.asp_from_quat(q - h * qd, axis, a)) / (2 * h)
    np.testing.assert_allclose(rate, fd, rtol=1e-6, atol=1e-6)
    if axis == 0 and a == -1.0:
        np.testing.assert_allclose(rate, att.mrp_rate(xi, w), atol=1e-12)  # (2.41)


def test_rigid_body_eta_against_mrp_reference():
    """The independent eta integration and the MRP one describe the same torque-free motion."""
    from eqv.reference import rigid_body_mrp

    I = np.diag([140.0, 100.0, 80.0])
    w0 = np.array([0.3, -0.2, 1.0])
    t = np.linspace(0.0, 20.0, 201)
    ind = rigid_body_eta(I, np.array([1.0, 0.0, 0.0]), w0, t)  # eta of the identity
    ref = rigid_body_mrp(I, lambda s, w: np.zeros(3), np.zeros(3), w0, t)
    C_eta = att.dcm_from_eta(ind["eta"])
    np.testing.assert_allclose(C_eta, att.dcm_from_mrp(ref["sigma"]), atol=1e-8)
    np.testing.assert_allclose(ind["omega"], ref["omega"], atol=1e-9)
    with pytest.raises(InputError, match="switch_norm"):
        rigid_body_eta(I, np.ones(3), w0, t, switch_norm=1.0)


def _run(**over):
    st = STUDIES["asp-spinning-body"]
    return st.run({**st.params, **st.quick, **over}, Context(progress=False))


def test_asp_study_quick_run():
    res = _run()
    for c in res.checks:
        if c.kind == "verification":
            assert c.passed, (c.name, c.detail)
        if c.kind == "claim":
            assert c.passed is True and c.expected == "reproduced", (c.name, c.detail)
    m = res.metrics
    assert abs(m["b1_plus"]["phi_at_peak_deg"] - 540) < 0.6 and abs(m["b1_minus"]["phi_at_peak_deg"] + 180) < 0.6
    assert m["spin"]["mrp_shadow_switches"] >= 2 and m["spin"]["max_eta_norm"] < 1.2
    for run, name in [("spin", "eta"), ("spin", "sigma"), ("b1_plus", "eta_norm"), ("b1_minus", "eta_norm")]:
        assert name in res.runs[run].signals


def test_fig_2_7_signals_along_the_b1_spin():
    """Fig 2.7 is drawn from the +b1 spin: g (2.91) and G (2.94) exist and follow sin^2(Phi/2), tan^2(Phi/4)
    at Phi = omega_b1 t (the spin rate is constant about a principal axis), written out here."""
    st = STUDIES["asp-spinning-body"]
    (fig,) = [f for f in st.figures if f.number == "2.7"]
    res = _run()
    for panel in fig.panels:
        assert panel.signals == (("b1_plus", panel.signals[0][1]),)
    tr = res.runs["b1_plus"]
    phi = st.params["omega_b1"] * tr.t
    np.testing.assert_allclose(tr["g"], np.sin(phi / 2) ** 2, atol=1e-12)
    np.testing.assert_allclose(tr["G"], np.tan(np.angle(np.exp(1j * phi)) / 4) ** 2, atol=1e-12)
    assert 0.99 < tr["G"].max() <= 1.0 and tr["g"].max() <= 1.0


def test_asp_study_claim_fails_for_a_spin_near_b1():
    """A spin close to b1 approaches (2.138): |eta| passes the switching norm and the claim is not reproduced."""
    res = _run(omega_spin=[1.0, 0.02, 0.01])
    (c,) = [c for c in res.checks if c.name.startswith("eta describes a body spinning")]
    assert c.passed is False
    assert res.metrics["spin"]["max_eta_norm"] > 2.0


def test_asp_study_refuses_bad_parameters():
    st = STUDIES["asp-spinning-body"]
    assert st.requires is not None
    with pytest.raises(InputError, match="t_final"):
        st.requires({**st.params, "t_final": 5.0})
    with pytest.raises(InputError, match="omega_spin"):
        st.requires({**st.params, "omega_spin": [1.0, 0.0, 0.0]})


# ----------------------------------------------------------------------------------------
# the end of 3.6.3.2: near-diagonal inertia, both laws "almost identical" (eqv-rigid-body)
def test_near_diagonal_factor_is_one_only_for_equal_moments():
    """For [I] = J 1 the matched rate gain is P_eta J and the laws coincide (factor 1 to the matching's
    tolerance); for diag(4, 7, 7) they differ per axis although nothing is coupled."""
    from eqv.lab import inertia_search as F

    p = {**STUDIES["eqv-rigid-body"].params, "near_diagonal_samples": 3}
    iso = F.near_diagonal_search(p, 5.0 * np.eye(3))
    assert iso["factor"][0] == pytest.approx(1.0, abs=1e-8)
    assert iso["P_x_matched"][0] == pytest.approx(p["P_eta"] * 5.0, rel=1e-9)
    spread = F.near_diagonal_search(p, np.diag([4.0, 7.0, 7.0]))
    assert spread["factor"][0] > 2.0 and np.all(np.isfinite(spread["factor"]))


def test_rigid_body_near_diagonal_claim():
    st = STUDIES["eqv-rigid-body"]
    res = st.run({**st.params, **st.quick}, Context(progress=False))
    by = {c.name: c for c in res.checks}
    v = by["the near-diagonal search's batched Euler RK4 and matching give the MuJoCo sweep's T factor (to 1e-6)"]
    assert v.passed, v.detail
    c = by["near-diagonal [I]: the eta (momentum) and x-dot (rate) laws perform almost identically"]
    assert c.kind == "claim" and c.expected == "not evaluable" and c.passed is None
    nd = res.metrics["near_diagonal"]
    assert nd["max_T_factor_range"][0] < 2.0 < nd["max_T_factor_range"][1]
    sweep = {d["coupling"]: d["max_T_factor_between_laws"] for d in res.metrics["coupling_sweep"]}
    assert sweep[0.0] < sweep[1.0]  # the coupling is part of the gap, not all of it


# ----------------------------------------------------------------------------------------
# 4.2.1: VSCMG tracking (4.41)-(4.57), vscmg-tracking
def test_inertia_rate_4_48_is_the_derivative_of_4_36():
    from eqv.lab.studies.chapter4 import NUMERICS, pyramid_model_params
    from eqv.vscmg.closed_loop import make_plant
    from eqv.vscmg.model import inertia_rate, total_inertia

    par = make_plant(pyramid_model_params(NUMERICS["pyramid"])).params
    rng = np.random.default_rng(21)
    g, gd = rng.uniform(-3, 3, size=(2, 10, 4))
    h = 1e-6
    fd = (total_inertia(par, g + h * gd) - total_inertia(par, g - h * gd)) / (2 * h)
    np.testing.assert_allclose(inertia_rate(par, g, gd), fd, rtol=0, atol=1e-8)


def test_tracking_error_dynamics_with_constant_inertia_is_2_75():
    """With [I] constant, (4.50) is (2.75) with (2.61): the MRP reference integration with gyroscopic=False."""
    from eqv.reference import rigid_body_mrp, tracking_error_dynamics

    I = np.array([[10.0, 1.0, 0.5], [1.0, 8.0, 0.2], [0.5, 0.2, 6.0]])
    K, P = 1.5, np.diag([2.0, 3.0, 4.0])
    t = np.linspace(0.0, 30.0, 301)
    s0, w0 = np.array([0.6, -0.4, 0.2]), np.array([0.3, 0.2, -0.5])
    a = tracking_error_dynamics(lambda _: I, lambda _: np.zeros((3, 3)), K, P, s0, w0, t)
    b = rigid_body_mrp(I, lambda s, w: -K * s - P @ w, s0, w0, t, gyroscopic=False)
    np.testing.assert_allclose(a["sigma"], b["sigma"], atol=1e-9)
    np.testing.assert_allclose(a["delta_omega"], b["omega"], atol=1e-9)


def test_vscmg_tracking_quick_run():
    st = STUDIES["vscmg-tracking"]
    res = st.run({**st.params, **st.quick}, Context(progress=False))
    for c in res.checks:
        if c.kind == "verification":
            assert c.passed, (c.name, c.detail)
    by = {c.name: c for c in res.checks}
    assert by["V-dot = -delta omega^T [P] delta omega <= 0 along the tracking motion (4.49): V never increases"].passed
    m = res.metrics
    assert m["constraint_4_53_max_residual"] < 1e-10 * m["max_abs_L_r"]
    assert min(m["convergence"]["ratio"]) >= 4.0
    decay = [c for c in res.checks if c.name.startswith("(4.53) gives global asymptotic stability")]
    assert len(decay) == 1 and decay[0].passed is None and decay[0].expected == "not evaluable"
    assert {"sigma_BR", "delta_omega", "V", "Omega"} <= set(res.runs["vscmg"].signals)


def test_tracking_law_refuses_bad_gains():
    from eqv.lab.studies.chapter4 import NUMERICS, pyramid_model_params
    from eqv.trajectories import SlewingReference
    from eqv.vscmg.closed_loop import TrackingLaw, make_plant

    par = make_plant(pyramid_model_params(NUMERICS["pyramid"])).params
    with pytest.raises(InputError, match="K_gd"):
        TrackingLaw(par, SlewingReference(), K=1.0, P=[1.0, 1.0, 1.0], K_gd=0.0, Ws0=1.0, Wg=1.0, mu=0.0)
