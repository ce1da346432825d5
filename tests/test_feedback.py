"""Closed-loop tests of the EQV feedback laws on MuJoCo (eqv.lab.eqv_feedback) and of the studies.

Acceptance: with scalar P^eta the kinetic energy follows T0 exp(-2 P^eta t) to within the
integration error on every chain model (two_link, three_link, forked_chain unconstrained, springs
cancelled by the V_x term of (3.87)); with per-mode gains each mode decays at its own rate.

"Within the integration error" is tested as: max |ln T - ln T0 + 2 P t| below a stated bound AND
shrinking by RK4's factor ~16 when dt is halved (so it is truncation error, not a modelling error).
Measured at dt = 0.01 over 3 s with rates ~1 rad/s: two_link 1.6e-8, three_link 7.3e-9,
forked_chain 9.1e-11 (bound 1e-6), shrinking 15.8-16.5x at dt = 0.005.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from eqv import laws, metrics
from eqv.lab import eqv_feedback as fb
from eqv.lab.studies import load_all
from eqv.lab.studies.registry import Context
from eqv.sim import StageData, State, simulate, simulate_batch
from eqv.system import System

REGISTRY = load_all()  # the 3.6.3 studies live in one module each

CHAINS = {
    "two_link": {"thetadot0": (1.0, -1.5)},
    "three_link": {"thetadot0": (1.2, -1.0, 0.8)},
    "forked_chain": {"thetadot0": (0.8, -1.0, 0.3, 1.1)},
}


def _energy_run(system: System, law: laws.ChainLaw, dt: float, t_final: float):
    return simulate(system, law, t_final=t_final, dt=dt, signals=lambda t, q, v, tau, d: {"T": float(d.energy[1])})


@pytest.mark.parametrize("name", sorted(CHAINS))
def test_scalar_eqv_energy_is_exponential_on_every_chain(name: str) -> None:
    P = 0.6
    system = System(name, **CHAINS[name])
    devs = []
    for dt in (0.01, 0.005):
        tr = _energy_run(system, laws.ChainLaw(system, "eqv", P), dt, 3.0)
        devs.append(metrics.exponential_error(tr.t, tr["T"], 2 * P))
    assert devs[0] < 1e-6, devs
    assert 12.0 < devs[0] / devs[1] < 20.0, devs  # RK4 truncation error: x16 per halving


def test_energy_not_exponential_without_potential_term() -> None:
    """Control: the same law without V_x on the sprung two-link is far from exponential."""
    system = System("two_link", **CHAINS["two_link"])
    tr = _energy_run(system, laws.ChainLaw(system, "eqv", 0.6, cancel_potential=False), 0.01, 3.0)
    assert metrics.exponential_error(tr.t, tr["T"], 1.2) > 1e-2


def _skewed_sliders() -> System:
    """Three nested slide joints on non-orthogonal axes: M is constant and fully coupled, so H = 0."""
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    parent = spec.worldbody
    for i, axis in enumerate(([1, 0, 0], [1, 1, 0], [1, 0.5, 1])):
        body = parent.add_body(name=f"b{i}")
        body.add_joint(name=f"s{i}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1, 0, 0], mass=1.0 + i, contype=0, conaffinity=0)
        parent = body
    return System(spec.compile())


def test_per_mode_gains_exact_on_constant_mass_matrix() -> None:
    system = _skewed_sliders()
    M = system.mass_matrix(np.zeros(3))
    assert np.abs(M - np.diag(np.diag(M))).max() > 0.5  # coupled
    p = np.array([0.4, 0.9, 1.5])
    law = laws.ChainLaw(system, "eqv", p)
    (tr,) = simulate_batch(
        system,
        law,
        t_final=4.0,
        dt=0.01,
        q0=np.zeros(3),
        v0=np.array([1.0, -2.0, 0.5]),
        signals=fb.chain_signals(law, 1),
    )
    eta = tr["eta"]
    expected = eta[0] * np.exp(-np.outer(tr.t, p))
    # RK4 at p dt <= 0.015: relative error ~ (p dt)^4 t / 120 < 1e-9
    np.testing.assert_allclose(eta, expected, rtol=1e-8, atol=1e-12)


def test_per_mode_gains_on_three_link_decay_at_own_rates() -> None:
    """Nonlinear chain: H couples the modes, but H = O(|eta|^2) so with p_max < 2 p_min each mode's
    log-rate approaches its own p_i in the endgame; T obeys the Rayleigh bounds (3.99)-(3.102)."""
    system = System("three_link", K=0.0, thetadot0=np.radians([30.0, -20.0, 40.0]).tolist())
    p = np.array([0.6, 0.7, 0.8])  # p_max < 2 p_min: the quadratic coupling decays faster than each mode
    law = laws.ChainLaw(system, "eqv", p)
    (tr,) = simulate_batch(system, law, t_final=14.0, dt=0.01, signals=fb.chain_signals(law, 1), n=1)
    t, eta, T = tr.t, tr["eta"], tr["T"]

    def rate_errors(a: float, b: float) -> np.ndarray:
        w = (t >= a) & (t <= b)
        return np.array([-np.polyfit(t[w], np.log(np.abs(eta[w, i])), 1)[0] / p[i] - 1 for i in range(3)])

    early, mid, late = rate_errors(2, 6), rate_errors(6, 10), rate_errors(10, 14)
    # measured: max |rate_i / p_i - 1| = 9e-2, 6e-3, 8e-4 on the three windows
    assert np.abs(late).max() < 2e-3, late
    assert np.all(np.abs(mid) < np.abs(early) / 3) and np.all(np.abs(late) < np.abs(mid) / 3), (early, mid, late)
    # Rayleigh bounds: T0 e^{-2 p_max t} <= T <= T0 e^{-2 p_min t} (to rounding)
    assert np.all(T <= T[0] * np.exp(-2 * p.min() * t) * (1 + 1e-9))
    assert np.all(T >= T[0] * np.exp(-2 * p.max() * t) * (1 - 1e-9))
    # power identity (3.86): dT/dt = -eta^T P eta, checked by the trapezoid rule (error O(dt^2))
    rhs = -(eta**2 * p).sum(axis=1)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (rhs[1:] + rhs[:-1]) * np.diff(t))])
    assert np.abs(T - T[0] - integral).max() < 1e-4 * T[0]


def test_chain_law_acts_in_absolute_angles() -> None:
    system = System("three_link", K=0.0)
    q, v = np.array([0.3, -0.5, 1.1]), np.array([0.4, -0.2, 0.9])
    law = laws.ChainLaw(system, "xdot", 1.0)
    T, M = system.T, system.mass_matrix(q)
    s = State(q[None], v[None], np.zeros(1, dtype=int), StageData({"M": M[None]}))
    np.testing.assert_allclose(law(np.zeros(1), s)[0], T.T @ (-(T @ v)), rtol=1e-14)  # (3.89) on theta-dot
    eqv = laws.ChainLaw(system, "eqv", 0.7)
    Q = eqv(np.zeros(1), s)[0]
    np.testing.assert_allclose(Q, -0.7 * system.mass_matrix(q) @ v, rtol=1e-12)  # scalar law is invariant
    assert abs(v @ Q + 0.7 * v @ system.mass_matrix(q) @ v) < 1e-12


def test_rigid_body_law_uses_mujoco_inertia() -> None:
    params = dict(REGISTRY["eqv-rigid-body"].params)
    system = fb.rigid_body_system(params)
    q0, v0 = system.initial_state()
    law = laws.RigidBodyLaw(system, "eqv", 0.33)
    np.testing.assert_allclose(law.inertia(q0), np.array(params["inertia"]), rtol=0, atol=1e-12)
    M = system.mass_matrix(q0)
    tau = law(np.zeros(1), State(q0[None], v0[None], np.zeros(1, dtype=int), StageData({"M": M[None]})))[0]
    np.testing.assert_array_equal(tau[:3], 0.0)
    np.testing.assert_allclose(tau[3:], -0.33 * np.array(params["inertia"]) @ v0[3:], rtol=1e-12)
    with pytest.raises(ValueError):
        laws.RigidBodyLaw(System("two_link"), "eqv", 0.3)
    with pytest.raises(ValueError):
        laws.ChainLaw(system, "bogus", 1.0)


def test_analysis_helpers() -> None:
    t = np.linspace(0, 5, 501)
    y = 3.0 * np.exp(-0.8 * t)
    assert abs(metrics.log_rate(t, y) - 0.8) < 1e-12
    assert metrics.exponential_error(t, y, 0.8) < 1e-13
    bent = np.where(t < 2, 3.0 * np.exp(-2.0 * t), 3.0 * np.exp(-4.0 + 2 * 0.8 - 0.8 * t))
    # the window [s, s + 0.5] has rate 0.8 + 2.4 (2 - s) for s < 2: within 10% from s = 1.9667 on
    assert metrics.onset_of_linear_decay(t, bent, 0.8, window=0.5) == pytest.approx(1.97, abs=1e-9)
    assert metrics.first_crossing(t, 2 - t, np.ones_like(t)) == pytest.approx(1.01)
    assert metrics.first_crossing(t, 2 + t, np.ones_like(t)) is None


def test_studies_registered_and_rigid_body_runs() -> None:
    for name in ("eqv-three-link-large", "eqv-three-link-isolated", "eqv-rigid-body"):
        assert name in REGISTRY
    st = REGISTRY["eqv-rigid-body"]
    res = st.run(dict(st.params, coupling_sweep=[1.0]), Context(progress=False))
    names = {c.name: c.passed for c in res.checks}
    assert names["kinetic energy is T0 exp(-2 P^eta t) to within RK4 integration error (3.98)"]
    for run, k in [(r, k) for r in ("eqv", "rate") for k in ("t", "T", "omega", "u")] + [("eqv", "eta")]:
        assert len(res.runs[run][k]) == 151
    assert res.metrics["max_rel_diff_3_87_vs_3_107"] < 1e-13
    assert math.isfinite(res.metrics["residual_T_ratio_rate_over_eqv"])


def test_isolated_study_short_run() -> None:
    st = REGISTRY["eqv-three-link-isolated"]
    res = st.run(dict(st.params, t_final=1.5, late_from=1.0), Context(progress=False))
    m = res.metrics
    assert m["eqv_decoupling"]["peak_Q1_over_Q3"] < 0.05
    assert m["eqv_exponential"]["max_ln_deviation"] < 1e-10
    assert m["eqv"]["max_T_eta_err_rel"] < 1e-10  # 1/2 eta^T eta = MuJoCo's kinetic energy
    eqv, xdot = res.runs["eqv"].signals, res.runs["xdot"].signals
    assert {"theta", "thetadot", "eta", "Q", "T"} <= set(eqv) and {"Q", "T", "thetadot"} <= set(xdot)


def _mass_3_109(theta: np.ndarray) -> np.ndarray:
    """(3.109) with unit masses and lengths: the dissertation's M(theta) of the three-link, written out."""
    c = np.cos
    t1, t2, t3 = theta
    return np.array(
        [
            [3.0, 2 * c(t2 - t1), c(t3 - t1)],
            [2 * c(t2 - t1), 2.0, c(t3 - t2)],
            [c(t3 - t1), c(t3 - t2), 1.0],
        ]
    )


def test_large_study_runs_both_sign_readings() -> None:
    """Table 3.3's x-dot(t0) "[93 - 110 - 73]" is run under both readings; the EQV law's |Q(t0)| of each is
    P^eta |M(x0) x-dot0| from (3.109) written out here (independent of MuJoCo and of the study): 6.92 N m with
    the minus signs, 3.73 N m with dashes. Tolerance 1e-9: MuJoCo's M against the closed form is exact to
    rounding, the study's |Q| is (3.87) from eigenfactors, equal to (3.88) to ~1e-12."""
    st = REGISTRY["eqv-three-link-large"]
    res = st.run(dict(st.params, t_final=1.5, late_from=1.0), Context(progress=False))
    by = res.metrics["by_reading"]
    assert list(by) == ["xdot0 = [93, -110, -73] deg/s", "xdot0 = [93, 110, 73] deg/s"]
    x0 = np.radians(st.params["theta0_deg"])
    for reading, m in zip(("thetadot0_deg", "thetadot0_alt_deg"), by.values()):
        xdot0 = np.radians(st.params[reading])
        expected = st.params["P_eta"] * np.linalg.norm(_mass_3_109(x0) @ xdot0)
        assert m["eqv"]["effort_t0"] == pytest.approx(expected, rel=1e-9)
    assert [round(m["eqv"]["effort_t0"], 2) for m in by.values()] == [6.92, 3.73]
    claims = {c.name: c for c in res.checks if c.kind == "claim"}
    assert all(c.detail.count("xdot0 = ") == 2 for c in claims.values())  # every claim reports both readings
    assert not any("6.9 N m" in c.name for c in res.checks)  # |Q(t0)| is a measured row, not a verification


def test_claim_over_readings() -> None:
    from eqv.errors import InputError
    from eqv.lab.studies.registry import claim_over

    both = {"a": (True, "1"), "b": (True, "2")}
    assert claim_over("x", both, ref="r").status == "reproduced"
    assert claim_over("x", {"a": (False, "1"), "b": (False, "2")}, ref="r", expected="not reproduced", why="w").ok
    mixed = claim_over("x", {"a": (True, "1"), "b": (False, "2")}, ref="r", expected="not evaluable", why="w")
    assert mixed.status == "not evaluable" and mixed.ok and mixed.detail == "a: yes, 1; b: no, 2"
    assert claim_over("x", {"a": (True, "1"), "b": (None, "2")}, ref="r").status == "not evaluable"
    with pytest.raises(InputError, match="no readings"):
        claim_over("x", {}, ref="r")


def test_rigid_body_search_finds_inertias_with_both_stated_features() -> None:
    """eqv-rigid-body's physical search: every inertia it reports as found is physical and, run again here
    through the one loop (Euler's equations (3.73) as an ODE model, RK4 at the table's 0.1 s), has the residual-T
    ratio > 100 and the |omega| crossing within 4.2-7.8 s; the claims that hang on the inertia are not evaluable."""
    from controllers.velocity import momentum_feedback, rate_feedback
    from eqv.dynamics import EulerEquations

    st = REGISTRY["eqv-rigid-body"]
    p = dict(st.params, coupling_sweep=[1.0])
    res = st.run(p, Context(progress=False))
    found = res.metrics["search"]["found"]
    assert found and res.metrics["search"]["samples"] == p["search_samples"]
    w0 = np.radians(p["omega0_deg"])
    for f in found[:3]:
        I = np.array(f["inertia"])
        J = np.linalg.eigvalsh(I)
        assert J[0] > 0 and J[0] + J[1] >= J[2] and 0.5 <= J[0] and J[2] <= 20.0
        runs = {}
        for kind, law in (
            ("eqv", lambda w: momentum_feedback(I, w, gain=p["P_eta"])),
            ("rate", lambda w: rate_feedback(w, gain=p["P_x"])),
        ):
            model = EulerEquations(I, law)
            runs[kind] = simulate(
                model,
                q0=np.zeros(0),
                y0=w0,
                dt=p["dt"],
                t_final=p["t_final"],
                signals=lambda t, q, v, tau, y, model=model: {"T": model.kinetic(y), "w": float(np.linalg.norm(y))},
            )
        ratio = runs["rate"]["T"][-1] / runs["eqv"]["T"][-1]
        above = np.nonzero(runs["eqv"]["w"] >= runs["rate"]["w"])[0]
        cross = runs["eqv"].t[above[-1] + 1]
        assert ratio > 100 and ratio == pytest.approx(f["residual_T_ratio"], rel=1e-9)
        assert 4.2 <= cross <= 7.8 and cross == pytest.approx(f["omega_crossing_s"], abs=1e-9)
    statuses = {c.name: c.status for c in res.checks if c.kind == "claim"}
    # the five claims that hang on the lost inertia, and the near-diagonal one (no near-diagonal entry here)
    assert sum(s == "not evaluable" for s in statuses.values()) == 6
