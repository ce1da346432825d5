"""The compiled faces of the VSCMG laws (:mod:`eqv.vscmg.kernels`) against the validated numpy
reference functions of :mod:`controllers.vscmg`, :mod:`controllers.cmg` and :mod:`eqv.vscmg`, at
random states: 1e-12 relative (the kernels sum in another order than BLAS)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import cmg as cmg_laws
from controllers import vscmg as laws
from eqv import attitude as att
from eqv.vscmg import kernels
from eqv.vscmg.closed_loop import acceleration_law, cmg_law, make_plant, rows_of, velocity_law
from eqv.vscmg.model import VSCMGState, gimbal_frames
from eqv.vscmg.velocity_level import velocity_level_rhs

TOL = 1e-12


def _close(a: object, b: object, tol: float = TOL) -> None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    assert float(np.max(np.abs(a - b), initial=0.0)) <= tol * scale, (a, b)


@pytest.fixture(scope="module")
def plant():  # type: ignore[no-untyped-def]
    return make_plant()


def _states(n: int, count: int = 25, seed: int = 3):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (
            rng.normal(size=3) * 0.4,
            rng.normal(size=3) * 0.2,
            rng.uniform(-np.pi, np.pi, n),
            rng.normal(size=n) * 0.3,
            14.4 + rng.normal(size=n),
        )


def test_velocity_command_matches_reference(plant) -> None:  # type: ignore[no-untyped-def]
    par = plant.params
    P, K = np.array([13.13, 13.04, 15.08]), 1.7
    law = velocity_law(par, K=K, P=P, Ws0=2.0, Wg=1.0, mu=1e-3, h_bar=2.0)
    for s, w, g, _, Om in _states(par.N):
        gs, gt, gg = gimbal_frames(par, g)
        L_r = laws.regulator_required_torque(s, w, K=K, P=P)
        ref = laws.velocity_steering(gs, gt, gg, par.J_s, Om, w, L_r, Ws0=2.0, Wg=1.0, mu=1e-3, h_bar=2.0)
        cmd = law(np.zeros(1), rows_of(VSCMGState(s, w, g, np.zeros(par.N), Om))).row(0)
        for a, b in ((cmd.Omega_dot, ref.Omega_dot), (cmd.gamma_dot, ref.gamma_dot), (cmd.L_r, L_r)):
            _close(a, b)
        _close(cmd.L_a, ref.L_a)
        _close(cmd.delta, ref.delta)
        _close(cmd.O, ref.O)
        _close(cmd.extra["W_s"], ref.w[: par.N])


def test_acceleration_command_matches_reference(plant) -> None:  # type: ignore[no-untyped-def]
    par = plant.params
    P, K = np.array([13.13, 13.04, 15.08]), 1.7
    law = acceleration_law(par, K=K, P=P, K_gd=1.3, Ws0=2.0, Wg=1.0, mu=1e-3)
    for s, w, g, gd, Om in _states(par.N):
        gs, gt, gg = gimbal_frames(par, g)
        L_r = laws.regulator_required_torque(s, w, K=K, P=P)
        ref = laws.acceleration_steering(
            gs, gt, gg, par.J_s, par.J_t, par.J_g, Om, w, gd, L_r, K_gd=1.3, Ws0=2.0, Wg=1.0, mu=1e-3
        )
        n = par.N
        L_a = ref.Q[:, :n] @ ref.Omega_dot + ref.Q[:, n:] @ gd + (gg * par.J_g[:, None]).T @ ref.gamma_ddot  # (4.75)
        cmd = law(np.zeros(1), rows_of(VSCMGState(s, w, g, gd, Om))).row(0)
        _close(cmd.Omega_dot, ref.Omega_dot)
        _close(cmd.gamma_ddot, ref.gamma_ddot)
        _close(cmd.extra["gamma_dot_d"], ref.eta_dot_d[n:])
        _close(cmd.L_r, L_r)
        _close(cmd.L_a, L_a)
        _close(cmd.delta, ref.delta)
        _close(cmd.O, ref.O)


@pytest.mark.parametrize("O0", [0.5, 1e6])  # the variable gain (4.95) off and on
def test_cmg_command_matches_reference(plant, O0: float) -> None:  # type: ignore[no-untyped-def]
    par = plant.params
    P = np.array([13.13, 13.04, 15.08])
    law = cmg_law(par, K=1.7, P=P, alpha0=0.01, O0=O0, dP0=3.0, h_bar=1.5)
    for s, w, g, _, Om in _states(par.N):
        _, gt, _ = gimbal_frames(par, g)
        ref = cmg_laws.cmg_steering(s, w, gt, par.J_s, Om, K=1.7, P=P, alpha0=0.01, O0=O0, dP0=3.0, h_bar=1.5)
        cmd = law(np.zeros(1), rows_of(VSCMGState(s, w, g, np.zeros(par.N), Om))).row(0)
        _close(cmd.gamma_dot, ref.gamma_dot)
        _close(cmd.L_r, ref.L_r)
        _close(cmd.L_a, ref.L_a)
        _close(cmd.delta, ref.delta)
        _close(cmd.O, ref.O)
        _close(cmd.extra["alpha"], ref.alpha)
        _close(cmd.extra["dP"], ref.P[1, 0])
        assert np.all(cmd.Omega_dot == 0.0)


def test_singular_weighted_Q_raises(plant) -> None:  # type: ignore[no-untyped-def]
    par = plant.params
    law = velocity_law(par, K=1.0, P=1.0, Ws0=0.0, Wg=0.0, mu=0.0)  # every column weighted 0
    with pytest.raises(ValueError, match="singular"):
        law(
            np.zeros(1),
            rows_of(
                VSCMGState(np.full(3, 0.1), np.full(3, 0.1), np.zeros(par.N), np.zeros(par.N), np.full(par.N, 14.4))
            ),
        )
    with pytest.raises(ValueError, match="k runs"):  # a steering law takes states with a leading run axis
        law(np.zeros(1), VSCMGState(np.full(3, 0.1), np.full(3, 0.1), np.zeros(par.N), np.zeros(par.N), np.ones(par.N)))


def test_law_parameters_are_checked_once(plant) -> None:  # type: ignore[no-untyped-def]
    par = plant.params
    with pytest.raises(ValueError, match="mu"):
        velocity_law(par, K=1.0, P=1.0, Ws0=1.0, Wg=1.0, mu=-1.0)
    with pytest.raises(ValueError, match="Ws0"):
        velocity_law(par, K=1.0, P=1.0, Ws0=-1.0, Wg=1.0, mu=0.0)
    with pytest.raises(ValueError, match="K_gd"):
        acceleration_law(par, K=1.0, P=1.0, K_gd=0.0, Ws0=1.0, Wg=1.0, mu=0.0)
    with pytest.raises(ValueError, match="diagonal"):
        cmg_law(par, K=1.0, P=np.eye(3), alpha0=0.0, O0=1.0, dP0=0.0)


def test_mixed_qfrc_matches_dense_solve() -> None:
    rng = np.random.default_rng(5)
    nv, n = 14, 4
    A = rng.normal(size=(nv, nv))
    M = A @ A.T + nv * np.eye(nv)
    net = rng.normal(size=nv)
    gd, wd = np.arange(6, 10), np.arange(10, 14)
    gdd, Omd = rng.normal(size=n), rng.normal(size=n)
    f, a = kernels.mixed_qfrc(M, net, gd, wd, gdd, Omd)
    a_ref = np.zeros(nv)
    a_ref[gd], a_ref[wd] = gdd, Omd
    a_ref[:6] = np.linalg.solve(M[:6, :6], net[:6] - M[:6, 6:] @ a_ref[6:])
    _close(a, a_ref)
    _close(f[6:], M[6:] @ a_ref - net[6:])
    assert np.all(f[:6] == 0.0)
    _close(M @ a, net + f)  # the hub is free (no generalised force), the joints get f


def test_hub_state_is_the_short_mrp_set() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = np.zeros(14)
        q[3:7] = rng.normal(size=4) * rng.uniform(0.5, 2.0)
        v = rng.normal(size=13)
        sigma, omega = kernels.hub_state(q, v)
        _close(sigma, att.mrp_from_quat(q[3:7] / np.linalg.norm(q[3:7])))
        assert float(sigma @ sigma) <= 1.0 + 1e-15
        assert np.all(omega == v[3:6])


def test_velocity_level_rates_match_reference(plant) -> None:  # type: ignore[no-untyped-def]
    par = plant.params
    rng = np.random.default_rng(11)
    for s, w, g, gd, Om in _states(par.N):
        Od, L = rng.normal(size=par.N), rng.normal(size=3)
        gs, gt, gg = gimbal_frames(par, g)
        ref = velocity_level_rhs(np.asarray(par.I_s), par.J_s, gs, gt, gg, w, Om, gd, Od, L)
        sd, wd = kernels.velocity_level_rates(
            np.asarray(par.I_s, float),
            par.g_s0,
            par.g_t0,
            np.ascontiguousarray(par.g_g),
            par.J_s,
            s,
            w,
            g,
            Om,
            gd,
            Od,
            L,
        )
        _close(wd, ref)
        _close(sd, 0.25 * att.mrp_B(s) @ w)  # (2.41)


@pytest.mark.parametrize("kind", ["vscmg", "cmg", "rw"])
def test_null_command_matches_reference(plant, kind: str) -> None:  # type: ignore[no-untyped-def]
    from eqv.vscmg.closed_loop import null_law

    par = plant.params
    n = par.N
    Om_f, g_f = np.full(n, 12.0), np.radians([40.0, -30.0, 20.0, 10.0])
    kw = dict(Ws=2.0, Wg=1.0, k_e=0.7, a_RW=1, a_CMG=1, alpha0=0.02, h_bar=1.5)
    law = null_law(par, kind=kind, Omega_f=Om_f, gamma_f=g_f, **kw)  # type: ignore[arg-type]
    w = np.r_[np.full(n, 2.0), np.full(n, 1.0)]
    for s, om, g, _, Om in _states(n):
        gs, gt, gg = gimbal_frames(par, g)
        m = laws.regulator_matrices(gs, gt, gg, par.J_s, 0.0, 0.0, Om, om)
        if kind == "vscmg":
            Q = np.hstack([m.D0, m.D1])
            eta = laws.null_motion(Q, w, Om, g, Om_f, g_f, k_e=0.7, a_RW=1, a_CMG=1)
        elif kind == "cmg":
            D1 = cmg_laws.cmg_D1(gt, par.J_s, Om)
            Q = np.hstack([m.D0, D1])
            alpha = cmg_laws.srsl_alpha(laws.singularity_index(D1), alpha0=0.02)
            eta = np.r_[np.zeros(n), cmg_laws.cmg_null_motion(D1, g, g_f, k_e=0.7, alpha=alpha)]
        else:
            Q = np.hstack([m.D0, m.D1])
            eta = np.r_[laws.rw_null_motion(m.D0, Om, Om_f, k_e=0.7), np.zeros(n)]
        cmd = law(np.zeros(1), rows_of(VSCMGState(s, om, g, np.zeros(n), Om))).row(0)
        _close(np.r_[cmd.Omega_dot, cmd.gamma_dot], eta)
        _close(
            cmd.L_a, Q @ eta, tol=1e-12 * np.linalg.norm(Q) * np.linalg.norm(eta) / max(np.abs(Q @ eta).max(), 1e-300)
        )
        _close(cmd.delta, laws.singularity_index(m.D1, h_bar=1.5))
        ref_res = np.linalg.norm(Q @ eta) / (np.linalg.norm(Q) * np.linalg.norm(eta))
        assert abs(cmd.extra["null_residual"] - ref_res) <= 1e-12


def test_recorded_terms_match_reference(plant) -> None:  # type: ignore[no-untyped-def]
    from eqv.vscmg.model import total_inertia

    par = plant.params
    rng = np.random.default_rng(13)
    for _, w, g, gd, Om in _states(par.N):
        Od, wd = rng.normal(size=par.N), rng.normal(size=3)
        gs, gt, gg = gimbal_frames(par, g)
        m = laws.regulator_matrices(gs, gt, gg, par.J_s, 0.0, 0.0, Om, w)
        I_tot = total_inertia(par, g)
        L_act, h_s, h_g, tq = kernels.recorded_terms(
            np.asarray(par.I_s, float), par.g_s0, par.g_t0, np.ascontiguousarray(par.g_g), par.J_s, par.J_t,
            par.J_g, par.I_Ws, w, g, gd, Om, Od, wd,
        )  # fmt: skip
        _close(L_act, m.D0 @ Od + m.D1 @ gd)
        _close(h_s, gs.T @ (par.I_Ws * Om))
        _close(h_g, gg.T @ (par.J_g * gd))
        _close(tq, I_tot @ wd + np.cross(w, I_tot @ w))


def _loop_laws(plant):  # type: ignore[no-untyped-def]
    from eqv.lab.studies.chapter4 import TABLE_4_1 as p
    from eqv.vscmg.closed_loop import null_law

    par = plant.params
    gains = {k: p[k] for k in ("K", "P", "Ws0", "Wg", "mu")}
    return {
        "velocity": velocity_law(par, **gains),
        "acceleration": acceleration_law(par, K_gd=1.0, **gains),
        "cmg": cmg_law(par, K=p["K"], P=p["P"], alpha0=0.01, O0=0.2, dP0=1.0),
        "null": null_law(
            par,
            kind="cmg",
            Omega_f=np.full(par.N, 14.4),
            gamma_f=np.zeros(par.N),
            Ws=1.0,
            Wg=1.0,
            k_e=0.5,
            a_RW=1,
            a_CMG=1,
            alpha0=0.01,
        ),  # fmt: skip
    }


@pytest.mark.parametrize("kind", kernels.FACE_KINDS)
def test_steering_face_is_the_scalar_law_bit_for_bit(plant, kind) -> None:  # type: ignore[no-untyped-def]
    # SteeringLoop's compiled batch face (law, servo and mixed dynamics in one C function, M, qfrc_bias and
    # qfrc_passive from the kernel) against the same loop called from numpy at every stage (a lambda has
    # no face): the same bits over 300 steps, single run and in a batch of two
    from eqv.lab.studies.chapter4 import NUMERICS
    from eqv.lab.studies.chapter4 import TABLE_4_1 as p
    from eqv.sim import simulate, simulate_batch
    from eqv.vscmg.closed_loop import SteeringLoop, start_state

    law = _loop_laws(plant)[kind]
    q0, v0 = start_state(
        plant, law, sigma0=p["sigma0"], omega0=p["omega0"], gamma0=np.radians(p["gamma0_deg"]),
        Omega0=np.full(plant.params.N, p["Omega0"]),
    )  # fmt: skip
    loop = SteeringLoop(plant, law, NUMERICS["servo_gain"])
    assert loop.compiled_batch() is not None
    kw = dict(t_final=3.0, dt=0.01, record_every=5)
    fast = simulate(plant.system, loop, q0=q0, v0=v0, **kw)
    slow = simulate(plant.system, lambda t, s: loop(t, s), q0=q0, v0=v0, **kw)
    for key in ("q", "v", "tau"):
        assert np.array_equal(fast[key], slow[key]), key
    V = np.stack([v0, v0 + 1e-3])
    pair = simulate_batch(plant.system, loop, q0=np.stack([q0, q0]), v0=V, **kw)
    assert np.array_equal(pair[0]["q"], fast["q"])
    alone = simulate(plant.system, lambda t, s: loop(t, s), q0=q0, v0=V[1], **kw)
    assert np.array_equal(pair[1]["v"], alone["v"])
    plain = SteeringLoop(plant, law, NUMERICS["servo_gain"])  # without its face: the numpy law, run by run
    plain.compiled_batch = lambda: None  # type: ignore[method-assign]
    by_runs = simulate_batch(plant.system, plain, q0=np.stack([q0, q0]), v0=V, **kw)
    for key in ("q", "v", "tau"):
        assert np.abs(by_runs[1][key] - alone[key]).max() <= 1e-12 * max(1.0, np.abs(alone[key]).max()), key


def test_steering_face_failure_names_the_singular_matrix(plant) -> None:  # type: ignore[no-untyped-def]
    # every column weighted 0: [Q][W][Q]^T = 0 at the first stage; the face cannot raise, so it flags its
    # row and returns NaN, and the run fails with the reason
    from eqv.sim import simulate
    from eqv.vscmg.closed_loop import SteeringLoop

    law = velocity_law(plant.params, K=1.0, P=1.0, Ws0=0.0, Wg=0.0, mu=0.0)
    q0, v0 = plant.sc.state_to_mujoco(np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(4), np.full(4, 10.0))
    with pytest.raises(Exception, match="singular"):
        simulate(plant.system, SteeringLoop(plant, law, 10.0), q0=q0, v0=v0, t_final=0.1, dt=0.01)


def test_steering_face_refuses_a_row_built_for_fewer_dofs(plant) -> None:  # type: ignore[no-untyped-def]
    """The face's workspace is the tail of the run's row (the face allocates nothing): a row sized for a
    model with fewer dofs is flagged (NaN force, its own reason) instead of written past its end; the row
    built for the model gives the scalar law's force."""
    law = velocity_law(plant.params, K=1.0, P=3.0, Ws0=2.0, Wg=1.0, mu=1e-9)
    sc, system = plant.sc, plant.system
    nq, nv = system.model.nq, system.model.nv
    q0, v0 = sc.state_to_mujoco(
        np.array([0.1, -0.2, 0.3]),
        np.array([0.01, 0.02, -0.01]),
        np.radians([10.0, 20, 30, 40]),
        np.zeros(4),
        np.full(4, 14.4),
    )
    ev = system._evaluate(q0, v0, need_mass=True)
    buf = np.concatenate([np.asarray(ev["M"], float).ravel(), ev["bias"], ev["passive"]])
    face = kernels.steering_face("velocity")
    dofs = (sc.gimbal_qpos, sc.gimbal_dofs, sc.wheel_dofs)
    forces = {}
    for built_for in (nv - 1, nv):
        row = kernels.face_row(law.kind, 0, law.params, 10.0, dofs, built_for)
        out = np.zeros(nv)
        q, v = np.ascontiguousarray(q0, float), np.ascontiguousarray(v0, float)
        face(row.ctypes.data, 0.0, nq, nv, q.ctypes.data, v.ctypes.data, buf.ctypes.data, out.ctypes.data)
        forces[built_for] = (out, kernels.face_failure(row))
    assert np.isnan(forces[nv - 1][0]).all() and "fewer dofs" in str(forces[nv - 1][1])
    assert forces[nv][1] is None and np.isfinite(forces[nv][0]).all() and np.abs(forces[nv][0][6:]).max() > 0


@pytest.mark.parametrize("kind", kernels.FACE_KINDS)
def test_steering_face_writes_nothing_past_its_row(plant, kind) -> None:  # type: ignore[no-untyped-def]
    """Each face's scratch (the laws' views carved by _mat, which checks no bounds) stays inside the row
    face_row sized: the row at the head of a longer buffer, the floats after it unchanged, the force
    finite and the row's head and parameters as built."""
    law = _loop_laws(plant)[kind]
    sc, system = plant.sc, plant.system
    nq, nv = system.model.nq, system.model.nv
    q0, v0 = sc.state_to_mujoco(
        np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, -0.01]), np.radians([10.0, 20, 30, 40]),
        np.array([0.1, -0.1, 0.2, 0.0]), np.full(4, 14.4),
    )  # fmt: skip
    ev = system._evaluate(q0, v0, need_mass=True)
    buf = np.concatenate([np.asarray(ev["M"], float).ravel(), ev["bias"], ev["passive"]])
    row = kernels.face_row(
        law.kind, law.null_code, law.params, 10.0, (sc.gimbal_qpos, sc.gimbal_dofs, sc.wheel_dofs), nv
    )
    start = int(row[6])
    padded = np.concatenate([row, np.full(64, 1.2345e300)])
    out = np.zeros(nv)
    q, v = np.ascontiguousarray(q0, float), np.ascontiguousarray(v0, float)
    kernels.steering_face(kind)(
        padded.ctypes.data, 0.0, nq, nv, q.ctypes.data, v.ctypes.data, buf.ctypes.data, out.ctypes.data
    )
    assert kernels.face_failure(padded) is None and np.isfinite(out).all()
    assert np.array_equal(padded[row.size :], np.full(64, 1.2345e300))
    assert np.array_equal(padded[:start], row[:start])


def _null_laws(plant):  # type: ignore[no-untyped-def]
    from eqv.vscmg.closed_loop import null_law

    n = plant.params.N
    kw = dict(Ws=2.0, Wg=1.0, k_e=0.7, a_RW=1, a_CMG=1, alpha0=0.02, h_bar=1.5)
    g_f = np.radians([40.0, -30.0, 20.0, 10.0])
    return {
        f"null-{k}": null_law(plant.params, kind=k, Omega_f=np.full(n, 12.0), gamma_f=g_f, **kw)
        for k in ("vscmg", "rw")
    }


@pytest.mark.parametrize("tier", ["python", "compiled"])
def test_row_kernels_are_the_one_state_kernels_bit_for_bit(plant, tier, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A law of k rows (its row kernel, what the loop and the batched recording call: its Python loop over the
    compiled one-state kernel, or once the process has computed ``ROWS_BEFORE_COMPILING`` rows, its compiled
    loop) gives each row the one-state command (``at_state``) exactly, for every law kind; an odd row differs
    from its neighbours."""
    monkeypatch.setattr(kernels, "ROWS_BEFORE_COMPILING", 0 if tier == "compiled" else 10**9)
    states = list(_states(plant.params.N, count=7, seed=5))
    rows = VSCMGState(*(np.array([s[i] for s in states]) for i in range(5)))
    for name, law in {**_loop_laws(plant), **_null_laws(plant)}.items():
        many = law(np.zeros(len(states)), rows)
        for r, s in enumerate(states):
            one, got = law.at_state(0.0, VSCMGState(*s)), many.row(r)
            for f in ("Omega_dot", "L_r", "L_a", "delta", "O", "gamma_dot", "gamma_ddot"):
                a, b = getattr(got, f), getattr(one, f)
                assert (a is None) == (b is None), (name, f)
                assert a is None or np.array_equal(np.asarray(a, float), np.asarray(b, float)), (name, f, r)
            assert set(got.extra) == set(one.extra)
            assert all(np.array_equal(got.extra[k], np.asarray(one.extra[k], float)) for k in one.extra), name
        assert not np.array_equal(many.Omega_dot[0], many.Omega_dot[1]) or not np.array_equal(many.L_a[0], many.L_a[1])


def test_recorded_rows_and_hub_states_are_the_one_state_kernels_bit_for_bit(plant, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """:func:`kernels.recorded_rows`, :func:`kernels.hub_states` and the bridge's one-pass momentum and energy
    of k rows (compiled, and through the Python API where eqv.mjc is not usable): each row what the
    one-state kernel / MuJoCo query gives, exactly."""
    par, sc = plant.params, plant.sc
    rng = np.random.default_rng(17)
    states = list(_states(par.N, count=6, seed=9))
    qv = [sc.state_to_mujoco(*s) for s in states]
    q, v = np.array([x[0] for x in qv]), np.array([x[1] for x in qv])
    v[:, :3] = rng.normal(size=(len(q), 3))  # hub translation too (the energy includes it)
    frames = (np.asarray(par.I_s, float), par.g_s0, par.g_t0, np.ascontiguousarray(par.g_g), par.J_s, par.J_t)
    frames += (par.J_g, par.I_Ws)
    st = sc.states_of(q, v)
    # C-order rows whatever k (numpy's column index gives F order): the rows kernels compile one variant
    assert all(getattr(st, f).flags.c_contiguous for f in ("sigma", "omega", "gamma", "gamma_dot", "Omega"))
    Od, wd = rng.normal(size=(len(q), par.N)), rng.normal(size=(len(q), 3))
    many = kernels.recorded_rows(*frames, st.omega, st.gamma, st.gamma_dot, st.Omega, Od, wd)
    compiled = kernels.recorded_rows.compiled(*frames, st.omega, st.gamma, st.gamma_dot, st.Omega, Od, wd)
    assert all(np.array_equal(a, b) for a, b in zip(many, compiled))
    H, T = sc.momentum_and_energy(q, v)
    for r in range(len(q)):
        one = sc.state_of(q[r], v[r])
        for f in ("sigma", "omega", "gamma", "gamma_dot", "Omega"):
            assert np.array_equal(getattr(st, f)[r], getattr(one, f)), f
        ref = kernels.recorded_terms(*frames, one.omega, one.gamma, one.gamma_dot, one.Omega, Od[r], wd[r])
        assert all(np.array_equal(m[r], x) for m, x in zip(many, ref))
        assert np.array_equal(H[r], sc.angular_momentum(q[r], v[r]))
        assert T[r] == sc.kinetic_energy(q[r], v[r])
    assert len(set(T.tolist())) == len(T)  # the rows are different states
    monkeypatch.setattr(type(plant.system), "kernel_context", lambda self: None)
    H2, T2 = sc.momentum_and_energy(q, v)
    assert np.array_equal(H2, H) and np.array_equal(T2, T)


_ONE_VARIANT_SCRIPT = """
import numpy as np
from numba.core import types
from numba.core.registry import CPUDispatcher
from eqv.vscmg import kernels
from eqv.vscmg.closed_loop import make_plant, rows_of
from eqv.vscmg.model import VSCMGState
import tests.test_vscmg_kernels as t

plant = make_plant()
states = [VSCMGState(*s) for s in t._states(plant.params.N, count=2, seed=4)]
for kind in ("velocity", "cmg"):
    kernels.steering_face(kind)  # the face: the law reading its matrices out of the run's row
    for budget in (10**9, 0):  # the rows kernel of the recording: its Python loop, then compiled
        kernels.ROWS_BEFORE_COMPILING = budget
        t._loop_laws(plant)[kind](np.zeros(2), rows_of(*states))
for name, d in sorted(vars(kernels).items()):
    if isinstance(d, CPUDispatcher):
        sigs = {tuple(types.unliteral(a) for a in s) for s in d.signatures}
        print(name, len(sigs))
"""


def test_face_and_rows_kernel_compile_a_law_once(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A law called by its compiled face, by its rows kernel's Python loop and by its compiled rows kernel
    compiles for one signature (up to literal values), in a process with an empty numba cache: a second
    variant (e.g. C- against A-layout frames) is a whole second compile of the law. With the faces'
    matrices as A-layout views and the rows kernels' C arrays (the tree before c4b88bc), ``_velocity_into``
    and ``_cmg_into`` count 2."""
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), PYTHONPATH=root)
    out = subprocess.run(
        [sys.executable, "-c", _ONE_VARIANT_SCRIPT], env=env, cwd=root, capture_output=True, text=True, check=True
    ).stdout
    counts = {name: int(n) for name, n in (line.split() for line in out.splitlines())}
    assert counts["_velocity_into"] == 1 and counts["_cmg_into"] == 1, counts
    assert {k for k, n in counts.items() if n > 1} == set(), counts


def test_rows_kernel_compiles_after_its_budget_of_rows(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A rows kernel runs its Python loop until the process has computed ``ROWS_BEFORE_COMPILING`` rows with
    it, then its compiled loop; the same numbers either way."""
    calls: list[str] = []
    tiered = kernels._Tiered(kernels._hub_states)
    monkeypatch.setattr(tiered, "loop", lambda *a: calls.append("python") or kernels._hub_states(*a))
    monkeypatch.setattr(tiered, "compiled", lambda *a: calls.append("compiled") or kernels.hub_states(*a))
    monkeypatch.setattr(kernels, "ROWS_BEFORE_COMPILING", 5)
    q, v = np.zeros((3, 7)), np.zeros((3, 6))
    q[:, 3] = 1.0
    outs = [tiered(q, v) for _ in range(3)]
    assert calls == ["python", "python", "compiled"]  # 3 rows, 6 rows (>= 5): compiled from the third call
    assert all(np.array_equal(a, b) for o in outs[1:] for a, b in zip(outs[0], o))
