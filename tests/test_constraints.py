"""Pfaffian constraints (3.38)-(3.56) on the forked chain against the brute-force DAE and identities."""

import mujoco
import numpy as np
import pytest

from eqv import constraints as cs
from eqv import eigenfactors as ef
from eqv.sim import simulate
from eqv.system import System


@pytest.fixture(scope="module")
def forked():
    mech = System("forked_chain", coords="theta")
    return mech, cs.Pfaffian(mech)


def _consistent_state(mech, con, rng):
    q = rng.uniform(-2, 2, mech.nq)
    A, _, _ = con.evaluate(q, np.zeros(mech.nv))
    w = rng.normal(size=mech.nv)
    w -= A.T @ np.linalg.solve(A @ A.T, A @ w)  # project onto A w = 0
    return q, mech.from_x(w)


def test_rows_match_3_68_and_adot_matches_finite_differences(forked):
    # A(theta) = [(l1 + theta3) cos theta1, l2 cos theta2, sin theta1, 0] (3.68); jacDot vs central FD (1e-8)
    mech, con = forked
    rng = np.random.default_rng(0)
    for _ in range(5):
        q, v = rng.uniform(-2, 2, 4), rng.normal(size=4)
        th = mech.T @ q
        A, Ad, _ = con.evaluate(q, v)
        exact = [(0.5 + th[2]) * np.cos(th[0]), np.cos(th[1]) / np.sqrt(2), np.sin(th[0]), 0.0]
        np.testing.assert_allclose(A[0], exact, atol=1e-14)
        h = 1e-6
        qp, qm = q.copy(), q.copy()
        mujoco.mj_integratePos(mech.model, qp, v, h)
        mujoco.mj_integratePos(mech.model, qm, v, -h)
        fd = (con.evaluate(qp, v)[0] - con.evaluate(qm, v)[0]) / (2 * h)
        assert np.abs(fd - Ad).max() < 1e-8


def test_constrained_eqv_equals_dae(forked):
    # eta-dot (3.46) and lambda (3.47) vs [[M, A^T], [A, 0]] solved by LU; both Delta^-1 forms; 1e-10 relative
    mech, con = forked
    eq = cs.ConstrainedEQVModel(mech, con)
    dae = cs.DAEModel(mech, con)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, v = _consistent_state(mech, con, rng)
        tau = rng.normal(size=4)
        F = ef.eigenfactors(mech.mass(q))
        eta = ef.eqv_velocity(F, mech.to_x(v))
        r = cs.constrained_rates(mech, con, q, eta, F, tau)
        B = r.B
        D = B @ B.T
        r2 = cs.constrained_rates(mech, con, q, eta, F, tau, delta_inv=np.linalg.inv(D))
        dae.controller = lambda t, q_, v_: tau
        vdot, lam = dae.solve(0.0, q, v)
        wdot = r.C_dot.T @ (eta / F.S) + F.C.T @ ((r.eta_dot - r.S_dot * eta / F.S) / F.S)
        scale = np.abs(vdot).max()
        assert np.abs(mech.from_x(wdot) - vdot).max() < 1e-10 * scale
        np.testing.assert_allclose(r.lam, lam, rtol=1e-10)
        np.testing.assert_allclose(r2.eta_dot, r.eta_dot, rtol=1e-10, atol=1e-12)
        assert np.abs(B @ eta).max() < 1e-12  # (3.39) at a consistent state
    assert eq.con is con


def test_ten_seconds_eqv_vs_dae_and_drift(forked):
    # tight tolerance (DOP853 rtol 1e-11), 10 s, no stabilisation: |dy| < 1e-8, EQV (eigen Delta) and DAE agree to 1e-6
    mech, con = forked
    q0, v0 = mech.initial_state()
    eq = cs.ConstrainedEQVModel(mech, con, delta="eigen")
    te = np.linspace(0, 10, 41)
    a = simulate(
        eq, q0=q0, y0=eq.initial(q0, v0), t_final=10.0, dt=10.0, method="DOP853", rtol=1e-11, atol=1e-13, t_eval=te
    )
    dae = cs.DAEModel(mech, con)
    b = simulate(
        dae, q0=q0, y0=dae.initial(q0, v0), t_final=10.0, dt=10.0, method="DOP853", rtol=1e-11, atol=1e-13, t_eval=te
    )
    assert max(abs(con.error(q)[0]) for q in a["q"]) < 1e-8
    assert max(abs(con.error(q)[0]) for q in b["q"]) < 1e-8
    assert np.abs(a["q"] - b["q"]).max() < 1e-6
    # Delta's integrated eigenfactors (3.51)-(3.56) track B B^T
    for q, y in zip(a["q"], a["y"]):
        base, DF = eq.split(y)
        eta, F = eq.layout.unpack(base)
        A, _, _ = con.evaluate(q, np.zeros(4))
        B = (A @ F.C.T) / F.S
        assert abs(DF.lam[0] - (B @ B.T)[0, 0]) < 1e-8


def test_baumgarte_reduces_drift(forked):
    mech, con = forked
    q0, v0 = mech.initial_state()
    errs = []
    for alpha in (0.0, 5.0):
        eq = cs.ConstrainedEQVModel(mech, con, alpha=alpha, beta=alpha)
        s = simulate(eq, q0=q0, y0=eq.initial(q0, v0), dt=0.02, t_final=4.0, record_every=10)
        errs.append(max(abs(con.error(q)[0]) for q in s["q"]))
    assert errs[1] < errs[0]


def test_bad_constraints_raise(forked):
    mech, _ = forked
    q0, v0 = mech.initial_state()
    dup = cs.Pfaffian(mech, [("hand", 1), ("hand", 1)])
    with pytest.raises(ValueError, match="linearly dependent"):
        cs.ConstrainedEQVModel(mech, dup, delta="eigen").initial(q0, v0)
    with pytest.raises(ValueError, match="unknown site"):
        cs.Pfaffian(mech, [("elbow", 1)])
    with pytest.raises(ValueError, match="no Pfaffian"):
        cs.Pfaffian(System("two_link"))
    with pytest.raises(ValueError, match="violates"):
        cs.ConstrainedEQVModel(mech, cs.Pfaffian(mech)).initial(q0, np.ones(4))


@pytest.mark.parametrize("delta", ["direct", "eigen"])
@pytest.mark.parametrize("baumgarte", [(0.0, 0.0), (2.0, 3.0)])
def test_compiled_rates_match_the_reference(forked, delta, baumgarte):
    # ConstrainedEQVModel.crates (one compiled call after MuJoCo's) against constrained_rates and the
    # numpy eigenfactor functions for Delta's factors (3.51)-(3.56): 1e-12 relative
    mech, con = forked
    alpha, beta = baumgarte
    eq = cs.ConstrainedEQVModel(mech, con, delta=delta, alpha=alpha, beta=beta)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, v = _consistent_state(mech, con, rng)
        y = eq.initial(q, v)
        q1 = q + 1e-3 * rng.normal(size=q.size)  # away from the reference: the Baumgarte error is non-zero
        r, yd = eq.crates(0.0, q1, y)
        base, DF = eq.split(y)
        eta, F = eq.layout.unpack(base)
        dinv = None if DF is None else (DF.C.T / DF.lam) @ DF.C  # (3.49)
        ref = cs.constrained_rates(mech, con, q1, eta, F, None, delta_inv=dinv, alpha=alpha, beta=beta)
        parts = [ref.eta_dot, ref.C_dot.ravel(), ref.S_dot]
        if DF is not None:
            bm = ef.mu_matrix(DF, ref.Delta_dot)  # (3.51)
            parts += [ef.cdot(DF, ef.omega_matrix(DF, bm)).ravel(), ef.sdot(DF, bm)]
        ref_yd = np.concatenate(parts)
        assert yd.shape == ref_yd.shape
        assert np.abs(yd - ref_yd).max() <= 1e-12 * np.abs(ref_yd).max()
        for a, b in ((r.lam, ref.lam), (r.B, ref.B), (r.B_dot, ref.B_dot), (r.Delta_dot, ref.Delta_dot)):
            assert np.abs(a - b).max() <= 1e-12 * max(np.abs(b).max(), 1e-300)
        assert r.near_equal == ref.near_equal


def test_compiled_rates_refuse_dependent_constraints(forked):
    mech, _ = forked
    con = cs.Pfaffian(mech)
    con.rows = con.rows + con.rows  # the same row twice: Delta = B B^T singular
    con.m = len(con.rows)
    eq = cs.ConstrainedEQVModel(mech, cs.Pfaffian(mech))
    eq.con = con
    rng = np.random.default_rng(2)
    q, v = _consistent_state(mech, cs.Pfaffian(mech), rng)
    y = eq.initial(q, v)
    eq.con = con
    con.set_reference(q)
    with pytest.raises(ValueError, match="linearly dependent"):
        eq.crates(0.0, q, y)


def test_compiled_step_hands_a_raising_right_hand_side_back_to_python(forked):
    # The compiled steps call the right-hand side as a C function, which cannot raise: where its LU solve
    # fails (the DAE's augmented matrix singular: the same row twice), the kernel refuses the step
    # (no step taken, nothing printed) and the Python path takes it again and raises numpy's error.
    mech, _ = forked
    con = cs.Pfaffian(mech)
    con.rows = con.rows + con.rows
    con.m = len(con.rows)
    dae = cs.DAEModel(mech, con)
    q, v = mech.initial_state()
    y = dae.initial(q, v)
    fixed = cs._compiled_context(mech, None, con)
    assert fixed is not None
    _, y1, taken, _, _ = cs._compiled_rk4(cs._DAE, fixed, dae._kernel_args(), np.array([0.0]), 1e-3, q, y)
    assert taken == 0 and np.array_equal(y1, y)
    with pytest.raises(np.linalg.LinAlgError, match="Singular matrix"):
        dae.step(0.0, q, y, 1e-3)


def _python_step(model, t, q, y, h):
    """The Python path of a model's fixed step: rk4_step (stage by stage through rhs), then after_step."""
    from eqv.sim import rk4_step

    q1, y1 = rk4_step(model, t, q, y, h)
    return q1, model.after_step(t + h, q1, y1)


@pytest.mark.parametrize("coords", ["theta", "q"])
@pytest.mark.parametrize("case", ["direct", "eigen", "eigen-baumgarte", "eigen-near", "dae", "dae-baumgarte"])
def test_compiled_steps_are_the_python_steps(coords, case):
    # ConstrainedEQVModel.step and DAEModel.step (one compiled call per RK4 step, MuJoCo's evaluations
    # included) against rk4_step + after_step through the Python rhs, over 200 steps: 1e-13 relative to
    # the state's size at every step. They use numpy's products (np.dot: the same BLAS routines as @), and
    # on the development machine they are the same bits (the forked-chain metrics are bitwise unchanged);
    # numba calls scipy's OpenBLAS and numpy its own (0.3.30 and 0.3.31 there), whose kernels may round
    # differently on another CPU, so the test allows round-off. "near" makes every pair near-equal
    # (eps = 10): the (3.33) fallback extrapolates Omega from the accepted states and every step ends
    # with a re-sweep.
    mech = System("forked_chain", coords=coords)
    con = cs.Pfaffian(mech)
    q0, v0 = mech.initial_state()
    gains = {"alpha": 2.0, "beta": 3.0} if case.endswith("baumgarte") else {}
    make = (
        (lambda: cs.DAEModel(mech, con, **gains))
        if case.startswith("dae")
        else (
            lambda: cs.ConstrainedEQVModel(
                mech, con, delta=case.split("-")[0], eps=10.0 if case.endswith("near") else ef.OMEGA_EPS, **gains
            )
        )
    )
    fast, slow = make(), make()
    y0 = fast.initial(q0, v0)
    slow.initial(q0, v0)
    assert cs._compiled_context(mech, None, con) is not None  # the compiled steps apply
    qa, ya, qb, yb = q0, y0, q0, y0
    for k in range(200):
        t = k * 0.01
        qa, ya = fast.step(t, qa, ya, 0.01)
        qb, yb = _python_step(slow, t, qb, yb, 0.01)
        assert np.abs(qa - qb).max() <= 1e-13 * max(1.0, np.abs(qb).max()), f"step {k}"
        assert np.abs(ya - yb).max() <= 1e-13 * max(1.0, np.abs(yb).max()), f"step {k}"
    if case.endswith("near"):
        assert fast.branch_steps == slow.branch_steps == 200
        for (ta, Oa), (tb, Ob) in zip(fast._hist, slow._hist):
            assert ta == tb and np.abs(Oa - Ob).max() <= 1e-12 * max(1.0, np.abs(Ob).max())


def test_compiled_step_failure_is_the_python_error(forked):
    # a step the kernel cannot finish (here S_Delta <= 0) is taken again by the Python path: its error
    mech, con = forked
    q0, v0 = mech.initial_state()
    eq = cs.ConstrainedEQVModel(mech, con, delta="eigen")
    y = eq.initial(q0, v0)
    y[-1] = -y[-1]
    with pytest.raises(cs.SimulationError, match="S_Delta lost positivity"):
        eq.step(0.0, q0, y, 0.01)
    y = eq.initial(q0, v0)
    y[mech.nv * (mech.nv + 1)] = np.nan  # S_1
    with pytest.raises(cs.SimulationError, match="non-finite or lost positive S"):
        eq.step(0.0, q0, y, 0.01)


def test_compiled_steps_do_not_apply_with_a_controller(forked):
    # a controller is a Python call per stage: the models take the Python path (and its result)
    mech, con = forked
    q0, v0 = mech.initial_state()
    law = lambda t, q, v: -0.5 * v  # noqa: E731
    assert cs._compiled_context(mech, law, con) is None
    eq, ref = cs.ConstrainedEQVModel(mech, con, law), cs.ConstrainedEQVModel(mech, con, law)
    y0 = eq.initial(q0, v0)
    ref.initial(q0, v0)
    qa, ya = eq.step(0.0, q0, y0, 0.01)
    qb, yb = _python_step(ref, 0.0, q0, y0, 0.01)
    assert np.array_equal(qa, qb) and np.array_equal(ya, yb)


@pytest.mark.parametrize("delta", ["direct", "eigen"])
def test_adaptive_evaluations_are_the_python_path(forked, delta):
    # an adaptive integration's evaluation (stage -1) takes one compiled call (_crates, _dae_rhs); it is the
    # Python path (crates / solve) to round-off: 1e-13 relative, at states off the constraint
    mech, con = forked
    rng = np.random.default_rng(9)
    eq = cs.ConstrainedEQVModel(mech, con, delta=delta, alpha=1.0, beta=2.0)
    dae = cs.DAEModel(mech, con, alpha=1.0, beta=2.0)
    for _ in range(4):
        q, v = _consistent_state(mech, con, rng)
        y = eq.initial(q, v)
        dae.initial(q, v)
        q1 = q + 1e-3 * rng.normal(size=q.size)
        v_c, yd_c = eq.rhs(0.3, q1, y, -1)
        r, yd_py = eq.crates(0.3, q1, y)
        assert np.abs(v_c - r.v).max() <= 1e-13 * np.abs(r.v).max()
        assert np.abs(yd_c - yd_py).max() <= 1e-13 * np.abs(yd_py).max()
        _, a_c = dae.rhs(0.3, q1, v, -1)
        a_py = dae.solve(0.3, q1, v)[0]
        assert np.abs(a_c - a_py).max() <= 1e-13 * np.abs(a_py).max()


@pytest.mark.parametrize(
    ("kind", "delta", "baumgarte"), [("eqv", "eigen", False), ("eqv", "direct", True), ("dae", "", True)]
)
def test_compiled_rk23_takes_scipys_steps(forked, kind, delta, baumgarte, monkeypatch):
    # the compiled RK23 (eqv.rk23 around _crates / _dae_rhs) against scipy.integrate.RK23 stepping the same
    # right-hand sides: the same accepted steps and evaluations, the rows at t_eval to 1e-12 relative (the
    # same bits on the development machine, where numba's BLAS rounds as numpy's)
    mech, con = forked
    q0, v0 = mech.initial_state()
    gains = {"alpha": 1.0, "beta": 2.0} if baumgarte else {}

    def run(compiled: bool):
        model = (
            cs.ConstrainedEQVModel(mech, con, delta=delta, **gains)
            if kind == "eqv"
            else cs.DAEModel(mech, con, **gains)
        )
        if not compiled:
            monkeypatch.setattr(model, "solve_rk23", lambda *a, **k: None)
        t_eval = np.linspace(0.0, 3.0, 112)
        return simulate(model, q0=q0, v0=v0, dt=3.0, t_final=3.0, method="RK23", rtol=1e-8, atol=1e-8, t_eval=t_eval)

    a, b = run(True), run(False)
    assert a.steps == b.steps > 100 and a.evaluations == b.evaluations == 2 + 3 * (a.steps + _rejected(a))
    assert np.array_equal(a.t, b.t)
    for name in ("q", "y"):
        assert np.abs(a[name] - b[name]).max() <= 1e-12 * np.abs(b[name]).max()


def _rejected(tr) -> int:
    """Rejected RK23 attempts of a run: (evaluations - 2) / 3 - accepted steps."""
    return (tr.evaluations - 2) // 3 - tr.steps


def test_compiled_rk23_stops_on_request_and_hands_odd_tolerances_to_scipy(forked, monkeypatch):
    from eqv.errors import RunInterrupted
    from eqv.sim.stops import StopRequest

    mech, con = forked
    q0, v0 = mech.initial_state()
    req = StopRequest()
    req.set(15)
    with pytest.raises(RunInterrupted) as exc:
        simulate(cs.DAEModel(mech, con), q0=q0, v0=v0, dt=1.0, t_final=1.0, method="RK23", stop_request=req)
    assert exc.value.signum == 15
    # below 100 eps scipy raises rtol itself (with a warning): the compiled path declines, scipy integrates
    model = cs.DAEModel(mech, con)
    assert model.solve_rk23(np.concatenate([q0, v0]), 1.0, np.array([0.0, 1.0]), rtol=1e-17, atol=0.0) is None


@pytest.mark.parametrize("kind", ["eqv", "dae"])
def test_fixed_steps_in_one_call_are_the_single_steps(forked, kind, monkeypatch):
    # the loop takes the steps between two records in one compiled call (steps); they are the steps one
    # call each takes (step), the (3.33) history carried: the same bits, the same evaluations
    mech, con = forked
    q0, v0 = mech.initial_state()

    def run(many: bool):
        model = cs.ConstrainedEQVModel(mech, con, delta="eigen") if kind == "eqv" else cs.DAEModel(mech, con)
        if not many:
            monkeypatch.setattr(model, "steps", None)
        tr = simulate(model, q0=q0, v0=v0, dt=0.0027, t_final=0.5, record_every=7)
        return tr, getattr(model, "_hist", None)

    (a, ha), (b, hb) = run(True), run(False)
    assert a.steps == b.steps == 185 and a.evaluations == b.evaluations
    assert np.array_equal(a.t, b.t) and np.array_equal(a["q"], b["q"]) and np.array_equal(a["y"], b["y"])
    if kind == "eqv":
        assert [t for t, _ in ha] == [t for t, _ in hb] and all(np.array_equal(x, y) for (_, x), (_, y) in zip(ha, hb))
