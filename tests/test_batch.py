"""Batched closed loops: MuJoCo 4's RK4 by hand, runs of a batch equal to the same runs alone, per-run
switches, dispersions, stops and failures, and no process-global state (two threads)."""

import ctypes
import threading

import mujoco
import numpy as np
import pytest

from controllers.mrp import MRPRegulator, SaturatedMRP
from eqv import attitude as att
from eqv import lie, mjc
from eqv.errors import InputError, PartialRunError
from eqv.laws import ChainLaw, RigidBodyLoop
from eqv.sim import State, simulate, simulate_batch
from eqv.system import System

K, P = 7.11, np.array([18.67, 2.67, 10.67])


def _diff(a, b, keys=("q", "v", "tau")):
    return max(float(np.abs(a[k] - b[k]).max()) for k in keys)


def _tumbles(n, seed=0, spread=0.25):
    """Rigid-body states around Table 2.1's tumble (they cross |sigma| = 1 at different steps)."""
    rng = np.random.default_rng(seed)
    q = np.zeros((n, 7))
    q[:, 3:7] = [att.quat_from_mrp(s) for s in np.array([0.6, -0.4, 0.2]) + spread * rng.standard_normal((n, 3))]
    v = np.zeros((n, 6))
    v[:, 3:6] = np.array([0.7, 0.2, -0.15]) + spread * rng.standard_normal((n, 3))
    return q, v


# ----------------------------------------------------------------------------- eqv.lie
def _qmul(a, b):
    return np.r_[a[0] * b[0] - a[1:] @ b[1:], a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])]


def test_deriv_expmap_is_the_rotation_vector_rate():
    """q(t) = exp(r(t)) with body rate omega, q(t + e) = q(t) exp(e omega): r-dot = dexp^-1_{-r}(omega),
    checked by central differences (and angles beyond pi are wrapped to the same rotation)."""
    rng = np.random.default_rng(3)
    eps = 1e-6
    for _ in range(20):
        r = rng.standard_normal(3)
        r *= rng.choice([1e-3, 0.5, 2.0, 3.0]) / np.linalg.norm(r)
        w = rng.standard_normal(3)
        q = lie.quat_exp(r)
        rp = lie.quat_log(_qmul(q, lie.quat_exp(eps * w)))
        rm = lie.quat_log(_qmul(q, lie.quat_exp(-eps * w)))
        fd = (rp - rm) / (2 * eps)
        assert np.abs(lie.deriv_expmap(r, w) - fd).max() < 1e-7
    r = np.array([0.0, 0.0, 2.5])
    wrapped = r * (1 - 2 * np.pi / 2.5)  # the same rotation, angle - 2 pi
    assert np.allclose(lie.deriv_expmap(r * (1 + 2 * np.pi / 2.5), w), lie.deriv_expmap(r, w), atol=1e-12)
    assert np.allclose(lie.deriv_expmap(wrapped, w), lie.deriv_expmap(r, w), atol=1e-12)


def test_lie_kernels_match_mujoco():
    """quat_integrate = mj_integratePos of a free joint (to rounding); deriv_expmap = libmujoco's
    mju_derivExpmap; the compiled row kernels equal the numpy functions."""
    m = System("rigid_body").model
    rng = np.random.default_rng(4)
    ptr = ctypes.POINTER(ctypes.c_double)
    deriv_expmap = mjc.internal_function("mju_derivExpmap", [ptr, ptr, ptr])  # exported, not in mujoco.h
    assert deriv_expmap is not None
    for _ in range(50):
        q = np.zeros(7)
        q[3:] = rng.standard_normal(4)
        q[3:] /= np.linalg.norm(q[3:])
        v = rng.standard_normal(6)
        ref = q.copy()
        mujoco.mj_integratePos(m, ref, v, 0.01)
        assert np.abs(lie.quat_integrate(q[3:], v[3:], 0.01) - ref[3:]).max() < 1e-15
        r, w, out = rng.standard_normal(3) * 2, rng.standard_normal(3), np.zeros(3)
        deriv_expmap(out.ctypes.data_as(ptr), r.ctypes.data_as(ptr), w.ctypes.data_as(ptr))
        assert np.abs(lie.deriv_expmap(r, w) - out).max() < 1e-14
        dv = rng.standard_normal((1, 6))
        assert (
            np.abs(lie.rk_correct(v, dv[0], 0.01, np.array([3]))[3:] - lie.deriv_expmap(0.01 * dv[0, 3:], v[3:])).max()
            < 1e-15
        )


# ----------------------------------------------------------------------------- the hand RK4
def test_hand_rk4_is_mujocos_rk4():
    """Uncontrolled tumble: the hand RK4 (one run, and a batch) equals mj_step's RK4 bit for bit (free joint:
    the RKMK velocity correction included; without it the difference would be ~5e-7)."""
    rb = System("rigid_body")
    q, v = _tumbles(3, seed=1, spread=0.5)
    ref = [simulate(rb, None, t_final=2.0, q0=q[i], v0=v[i], engine="callback") for i in range(3)]
    zero = np.zeros(6)
    one = simulate(rb, lambda t, q, v: zero, t_final=2.0, q0=q[0], v0=v[0])  # a law: the hand RK4 runs
    assert _diff(one, ref[0]) == 0.0  # MuJoCo's own mj_integratePos on the single-run path
    free = simulate(rb, None, t_final=2.0, q0=q[0], v0=v[0], record_every=7)  # mj_step(m, d, k) between records
    assert _diff(free, simulate(rb, None, t_final=2.0, q0=q[0], v0=v[0], record_every=7, engine="callback")) == 0.0
    for tr, r in zip(simulate_batch(rb, None, t_final=2.0, q0=q, v0=v), ref):
        assert _diff(tr, r) == 0.0  # the batch's rows take the single run's compiled stage: bit for bit


def test_single_run_equals_the_callback_path_with_switches():
    """The single run (stepped by the law's compiled batch face, kinks bracketed by the Illinois
    iteration) against the legacy mjcb_control path (bisection): the same trajectory to 1e-12, in
    fewer law evaluations; without the compiled face the hand RK4 is the callback path bit for bit."""
    rb = System("rigid_body")
    law = lambda: RigidBodyLoop(rb, SaturatedMRP(K=K, P=P, u_max=1.0))  # noqa: E731
    a = simulate(rb, law(), t_final=20.0, record_every=10)
    b = simulate(rb, law(), t_final=20.0, record_every=10, engine="callback")
    c = simulate(rb, _NoBatchFace(rb, SaturatedMRP(K=K, P=P, u_max=1.0)), t_final=20.0, record_every=10)
    assert _diff(a, b) < 1e-12 and a.evaluations < b.evaluations
    assert _diff(c, b) == 0.0 and c.evaluations == b.evaluations


# ----------------------------------------------------------------------------- batch == alone
@pytest.mark.parametrize("saturated", [False, True])
def test_batched_mrp_runs_equal_the_runs_alone(saturated):
    """Runs crossing the shadow surface (and saturation kinks) at different steps, per-run gains."""
    rb = System("rigid_body")
    n = 6
    q, v = _tumbles(n, seed=2)
    Ks = K * (1 + 0.2 * np.arange(n) / n)
    Ps = P * (1 + 0.1 * np.arange(n)[:, None] / n)

    def inner(i=None):
        if i is None:
            if saturated:
                return SaturatedMRP(K=Ks, P=Ps, u_max=np.full(n, 1.0), per_run=True)
            return MRPRegulator(K=Ks, P=Ps, per_run=True)
        return SaturatedMRP(K=Ks[i], P=Ps[i], u_max=1.0) if saturated else MRPRegulator(K=Ks[i], P=Ps[i])

    batch = simulate_batch(rb, RigidBodyLoop(rb, inner()), t_final=10.0, q0=q, v0=v, record_every=5)
    crossings = set()
    for i, tr in enumerate(batch):
        alone = simulate(rb, RigidBodyLoop(rb, inner(i)), t_final=10.0, q0=q[i], v0=v[i], record_every=5)
        assert tr.complete and _diff(tr, alone) < 1e-12
        sig = np.array([att.mrp_from_quat(x) for x in tr["q"][:, 3:7]])
        crossings.add(int(np.argmax(tr["q"][:, 3] < 0)) if np.any(tr["q"][:, 3] < 0) else -1)
        assert np.all(np.linalg.norm(sig, axis=1) <= 1 + 1e-12)
    assert len(crossings - {-1}) >= 3  # the runs switch at different steps


def test_chain_eqv_batch_with_dispersed_masses_equals_alone():
    """EQV feedback (3.87) with factors warm-started per run; per-run link masses (Batch.expand)."""
    tl = System("three_link", K=0.0)
    n = 4
    rng = np.random.default_rng(5)
    q = tl.initial_state()[0] + 0.2 * rng.standard_normal((n, 3))
    v = 0.5 * rng.standard_normal((n, 3))
    mass = np.tile(tl.model.body_mass, (n, 1))
    mass[:, 1:] *= 1 + 0.3 * rng.random((n, 3))
    law = ChainLaw(tl, "eqv", 0.5)
    batch = simulate_batch(tl, law, t_final=1.0, q0=q, v0=v, model_fields={"body_mass": mass}, record_every=5)
    for i, tr in enumerate(batch):
        one = simulate_batch(
            tl,
            ChainLaw(tl, "eqv", 0.5),
            t_final=1.0,
            q0=q[i],
            v0=v[i],
            model_fields={"body_mass": mass[i : i + 1]},
            record_every=5,
        )[0]
        edited = System(tl)
        edited.model.body_mass[:] = mass[i]
        mujoco.mj_setConst(edited.model, mujoco.MjData(edited.model))
        alone = simulate(edited, ChainLaw(edited, "eqv", 0.5), t_final=1.0, q0=q[i], v0=v[i], record_every=5)
        assert _diff(tr, one) == 0.0 and _diff(tr, alone) < 1e-12
    assert law.max_sweeps >= 1


def test_vscmg_velocity_steering_batch_equals_alone():
    from eqv.lab.studies.chapter4 import NUMERICS, TABLE_4_1, pyramid_model_params
    from eqv.vscmg.closed_loop import SteeringLoop, VelocitySteeringLoop, make_plant, start_state, velocity_law

    p = TABLE_4_1
    plant = make_plant(pyramid_model_params(NUMERICS["pyramid"]))
    gains = {k: p[k] for k in ("K", "P", "Ws0", "Wg", "mu")}
    q0, v0 = start_state(
        plant,
        velocity_law(plant.params, **gains),
        sigma0=p["sigma0"],
        omega0=p["omega0"],
        gamma0=np.radians(p["gamma0_deg"]),
        Omega0=np.full(4, p["Omega0"]),
    )
    n = 3
    V = np.tile(v0, (n, 1))
    V[:, 3:6] += 0.01 * np.random.default_rng(6).standard_normal((n, 3))
    law = VelocitySteeringLoop(plant, servo_gain=NUMERICS["servo_gain"], **gains)
    kw = dict(t_final=3.0, dt=0.05, record_every=2)
    batch = simulate_batch(plant.system, law, q0=np.tile(q0, (n, 1)), v0=V, **kw)  # the compiled face
    numpy_law = VelocitySteeringLoop(plant, servo_gain=NUMERICS["servo_gain"], **gains)
    numpy_law.compiled_batch = lambda: None  # type: ignore[method-assign]  (the numpy batch of (4.69))
    by_numpy = simulate_batch(plant.system, numpy_law, q0=np.tile(q0, (n, 1)), v0=V, **kw)
    for i, tr in enumerate(batch):
        alone = simulate(plant.system, lambda t, s: SteeringLoop.__call__(law, t, s), q0=q0, v0=V[i], **kw)  # kernels
        assert tr.complete and _diff(tr, alone) < 1e-12
        assert by_numpy[i].complete and _diff(by_numpy[i], alone) < 1e-12


# ----------------------------------------------------------------------------- failures, stops, sinks
def test_a_run_that_blows_up_fails_alone_and_the_others_finish(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT in the working directory
    rb = System("rigid_body")
    q, v = _tumbles(4, seed=7)
    v[2, 3:6] = 1e200  # overflows in the first stages
    law = RigidBodyLoop(rb, MRPRegulator(K=K, P=P))
    trs = simulate_batch(rb, law, t_final=3.0, q0=q, v0=v, record_every=10)
    assert not trs[2].complete and trs[2].error and len(trs[2].t) <= 1
    for i in (0, 1, 3):
        alone = simulate(rb, RigidBodyLoop(rb, MRPRegulator(K=K, P=P)), t_final=3.0, q0=q[i], v0=v[i], record_every=10)
        assert trs[i].complete and trs[i].error is None and _diff(trs[i], alone) < 1e-12


def test_a_law_that_raises_for_one_run_fails_that_run_only():
    tl = System("three_link", K=0.0)
    q = np.tile(tl.initial_state()[0], (3, 1))
    v = np.array([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]])

    def picky(t, s):
        if np.any((s.ids == 1) & (t > 0.5)):
            raise ValueError("run 1 refuses")
        return -0.5 * s.v

    trs = simulate_batch(tl, picky, t_final=1.0, q0=q, v0=v, record_every=10)
    assert [tr.complete for tr in trs] == [True, False, True]
    assert "refuses" in trs[1].error and 0.4 < trs[1].t[-1] <= 0.5 + 1e-12
    assert trs[0].t[-1] == pytest.approx(1.0)


def test_batched_signals_see_run_ids_and_dense_mass_matrices_and_fail_alone():
    """Batched signals get each recorded run's index and dense M (equal to System.mass at that state, 1e-12),
    for B = 1 (one MjData) and B = 3 (the batch); a run whose signals raise fails alone, and an error of
    every run is the caller's and propagates."""
    tl = System("three_link", K=0.0)
    q = np.tile(tl.initial_state()[0], (3, 1)) + np.array([[0.0], [0.3], [-0.2]])
    v = np.array([[0.1, 0.0, 0.0], [0.2, -0.1, 0.0], [0.3, 0.0, 0.1]])
    seen = []

    def signals(t, q, v, tau, fields):
        seen.append(fields.ids.copy())
        err = max(float(np.abs(M - tl.mass(qi)).max()) for M, qi in zip(fields.mass_matrix, q))
        assert fields.mass_matrix.shape == (len(q), 3, 3) and err < 1e-12
        if t > 0.45 and np.any(fields.ids == 2):
            raise ValueError("signal of run 2 refuses")
        return {"T": fields.energy[:, 1]}

    law = ChainLaw(tl, "xdot", 0.5)
    (one,) = simulate_batch(tl, law, t_final=0.3, q0=q[:1], v0=v[:1], record_every=10, signals=signals)
    assert one.complete and one["T"].shape == (len(one.t),) and all(ids.tolist() == [0] for ids in seen)
    seen.clear()
    trs = simulate_batch(tl, ChainLaw(tl, "xdot", 0.5), t_final=1.0, q0=q, v0=v, record_every=10, signals=signals)
    assert [tr.complete for tr in trs] == [True, True, False] and "refuses" in trs[2].error
    assert trs[2].t[-1] == pytest.approx(0.45) and trs[0].t[-1] == pytest.approx(1.0)
    assert seen[0].tolist() == [0, 1, 2] and [2] in [s.tolist() for s in seen]  # the retry of one run at a time
    assert seen[-1].tolist() == [0, 1]
    for i in (0, 1):
        alone = simulate(tl, ChainLaw(tl, "xdot", 0.5), t_final=1.0, q0=q[i], v0=v[i], record_every=10)
        assert _diff(trs[i], alone) < 1e-12

    def broken(t, q, v, tau, fields):
        raise KeyError("a bug in the caller's signals")

    with pytest.raises(PartialRunError, match="a bug"):
        simulate_batch(tl, ChainLaw(tl, "xdot", 0.5), t_final=0.1, q0=q, v0=v, signals=broken)


def test_per_run_stops_and_sinks():
    rb = System("rigid_body")
    q, v = _tumbles(3, seed=8, spread=0.1)
    v[:, 3:6] *= np.array([[1.0], [0.2], [0.05]])
    chunks = []

    class Sink:
        def open(self, info):
            self.info = info

        def write(self, chunk):
            chunks.append(chunk)

        def close(self):
            chunks.append(None)

    sink = Sink()
    trs = simulate_batch(
        rb,
        RigidBodyLoop(rb, MRPRegulator(K=K, P=P)),
        t_final=10.0,
        q0=q,
        v0=v,
        record_every=10,
        stop=lambda t, q, v: np.linalg.norm(v[:, 3:6], axis=1) < 0.1,
        signals=lambda t, q, v, tau, f: {"T": f.energy[:, 1], "w": np.linalg.norm(v[:, 3:6], axis=1)},
        sinks={1: [sink]},
    )
    assert all(tr.complete for tr in trs) and trs[2].stopped_early and not trs[0].stopped_early
    assert len(trs[2].t) < len(trs[1].t) <= len(trs[0].t)
    assert sink.info.label == "mujoco[1]" and chunks[-1] is None
    streamed = np.concatenate([c.t for c in chunks[:-1]])
    assert np.array_equal(streamed, trs[1].t) and np.array_equal(
        chunks[0].signals["w"], trs[1]["w"][: len(chunks[0].t)]
    )
    alone = simulate(
        rb,
        RigidBodyLoop(rb, MRPRegulator(K=K, P=P)),
        t_final=10.0,
        q0=q[1],
        v0=v[1],
        record_every=10,
        signals=lambda t, q, v, tau, d: {"T": d.energy[1]},
    )
    assert np.abs(alone["T"][: len(trs[1].t)] - trs[1]["T"]).max() < 1e-12


def test_batch_input_errors():
    rb = System("rigid_body")
    with pytest.raises(InputError, match=r"law\(t, s\) of the runs. states"):
        simulate_batch(rb, lambda t, q, v: np.zeros(6), t_final=0.1, n=2)
    with pytest.raises(InputError, match="per-run values"):
        simulate_batch(rb, None, t_final=0.1, n=2, model_fields={"body_mass": np.ones((3, 2))})


# ----------------------------------------------------------------------------- threads
def test_two_threads_give_the_results_of_two_sequential_runs():
    """No process-global callback: two simulate calls (and two batches) at once in two threads."""
    rb, tl = System("rigid_body"), System("three_link", K=0.0)
    q, v = _tumbles(3, seed=9)

    def job_a():
        return simulate(rb, RigidBodyLoop(rb, SaturatedMRP(K=K, P=P, u_max=1.0)), t_final=5.0, record_every=10)

    def job_b():
        return simulate(tl, lambda t, q, v: -0.5 * v, t_final=2.0, record_every=10)

    def job_c():
        return simulate_batch(rb, RigidBodyLoop(rb, MRPRegulator(K=K, P=P)), t_final=3.0, q0=q, v0=v, record_every=10)

    seq = [job_a(), job_b(), job_c()]
    out: dict[int, object] = {}
    threads = [
        threading.Thread(target=lambda k=k, f=f: out.__setitem__(k, f())) for k, f in enumerate((job_a, job_b, job_c))
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert _diff(out[0], seq[0]) == 0.0 and _diff(out[1], seq[1]) == 0.0
    assert all(_diff(a, b) == 0.0 for a, b in zip(out[2], seq[2]))
    assert mujoco.get_mjcb_control() is None


def test_per_run_lengths_and_spring_constants_equal_alone():
    """Dispersions the batch cannot expand (link lengths: one compiled model per run, Batch.set_models)
    and ones it can (the hand spring's stiffness, Batch.expand)."""
    base = System("three_link")  # with the tendon spring, cancelled by the law's V_x
    n = 3
    q = np.tile(base.initial_state()[0], (n, 1))
    v = np.zeros((n, 3))
    v[:, 0] = [0.1, 0.2, 0.3]
    systems = [System("three_link", l1=a, l2=b) for a, b in ((1.0, 1.0), (1.1, 0.9), (0.8, 1.2))]
    kw = dict(t_final=0.5, record_every=5)
    trs = simulate_batch(base, ChainLaw(base, "eqv", 0.5), q0=q, v0=v, models=[s.model for s in systems], **kw)
    for i, s in enumerate(systems):
        assert _diff(trs[i], simulate(s, ChainLaw(s, "eqv", 0.5), q0=q[i], v0=v[i], **kw)) < 1e-12
    ks = base.model.tendon_stiffness * np.array([[1.0], [2.0], [0.5]])
    trs = simulate_batch(base, ChainLaw(base, "eqv", 0.5), q0=q, v0=v, model_fields={"tendon_stiffness": ks}, **kw)
    for i in range(n):
        s = System(base)
        s.model.tendon_stiffness[:] = ks[i]
        mujoco.mj_setConst(s.model, mujoco.MjData(s.model))
        assert _diff(trs[i], simulate(s, ChainLaw(s, "eqv", 0.5), q0=q[i], v0=v[i], **kw)) < 1e-12


# ----------------------------------------------------------------------------- a law's compiled batch face
class _NoBatchFace(RigidBodyLoop):
    """The same law without its compiled batch face: the batch steps by Batch.forward and a single run by
    the hand RK4, the law in numpy / Python at every stage."""

    def compiled_batch(self):  # type: ignore[override]
        return None


@pytest.mark.parametrize("saturated", [False, True])
def test_single_runs_with_the_compiled_face_equal_the_python_law(saturated):
    """A single run stepped whole by the compiled face (switches located in the kernel) against the
    Python law at every stage (switches bisected by _step_across): 1e-12 over runs that cross."""
    rb = System("rigid_body")
    q, v = _tumbles(3, seed=5)

    def inner():
        return SaturatedMRP(K=K, P=P, u_max=1.0) if saturated else MRPRegulator(K=K, P=P)

    crossed = 0
    for i in range(3):
        a = simulate(rb, RigidBodyLoop(rb, inner()), t_final=8.0, q0=q[i], v0=v[i], record_every=5)
        b = simulate(rb, _NoBatchFace(rb, inner()), t_final=8.0, q0=q[i], v0=v[i], record_every=5)
        assert _diff(a, b) < 1e-12
        crossed += bool(np.any(a["q"][:, 3] < 0))
    assert crossed  # a run crossed to the shadow set


def test_a_non_finite_compiled_force_fails_the_run():
    rb = System("rigid_body")
    law = RigidBodyLoop(rb, MRPRegulator(K=K, P=P))
    object.__setattr__(law.law, "Kb", np.asarray(float("nan")))  # past the gains' validation: a fault
    q, v = _tumbles(1)
    with pytest.raises(PartialRunError, match="non-finite force") as e:
        simulate(rb, law, t_final=1.0, q0=q[0], v0=v[0])
    assert not e.value.partial.complete


@pytest.mark.parametrize("saturated", [False, True])
def test_compiled_batch_face_equals_the_batched_numpy_law(saturated):
    """force, switch function and branch selection of the compiled variant against the numpy law's
    __call__ / switch / select: bitwise for a diagonal [P] (shared gains), to 1e-14 for a full one and per-run gains."""
    rb = System("rigid_body")
    rng = np.random.default_rng(9)
    n = 5
    full = np.array([[18.0, 1.0, -2.0], [1.0, 3.0, 0.5], [-2.0, 0.5, 11.0]])
    cases = ((dict(K=K, P=P), True), (dict(K=K, P=full), False))
    cases += ((dict(K=K * (1 + 0.1 * np.arange(n)), P=P * (1 + 0.1 * np.arange(n))[:, None], per_run=True), False),)
    for gains, exact in cases:
        if saturated:
            um = np.full(n, 1.0) if gains.get("per_run") else 1.0
            inner = SaturatedMRP(u_max=um, **gains)
        else:
            inner = MRPRegulator(**gains)
        law = RigidBodyLoop(rb, inner)
        law.start(n)
        for _ in range(10):
            q, v = np.zeros((n, 7)), rng.normal(size=(n, 6))
            q[:, 3:7] = rng.normal(size=(n, 4))
            q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
            ids = np.arange(n)
            law.select(State(q, v, ids))
            ref_tau = law(np.zeros(n), State(q, v, ids))
            ref_f = law.switch(State(q, v, ids))
            force, switch, select, rows = law.compiled_batch()
            sign_ref = law._sign[:, 0].copy()
            modes_ref = law._modes.copy() if saturated else np.zeros((n, 3))
            rows[:, 0] = 0.0  # the faces' selection must write them again
            if saturated:
                rows[:, 11:14] = 7.0
            tau, f = np.full((n, 6), np.nan), np.full((n, 8), np.nan)
            for r in range(n):
                ptr = rows[r].ctypes.data
                qp, vp = q[r].ctypes.data, v[r].ctypes.data
                select(ptr, 7, 6, qp, vp)
                m = switch(ptr, 7, 6, qp, vp, f[r].ctypes.data)
                force(ptr, 0.0, 7, 6, qp, vp, 0, tau[r].ctypes.data)  # M: not read
                assert m == ref_f.shape[1]
            assert np.array_equal(rows[:, 0], sign_ref) and np.array_equal(rows[:, 11:14], modes_ref)
            tol = 0.0 if exact else 1e-14
            assert np.abs(tau - ref_tau).max() <= tol * np.abs(ref_tau).max()
            assert np.abs(f[:, : ref_f.shape[1]] - ref_f).max() <= tol * np.abs(ref_f).max()


@pytest.mark.parametrize("saturated", [False, True])
def test_compiled_batch_runs_equal_the_numpy_batch_and_two_threads_equal_one(saturated):
    """The compiled steps (switches located in the kernel) against the batch stepped by Batch.forward with
    the numpy law, to 1e-13 (the two integrate positions with different rounding, so a bracket may take
    other sub-steps); two threads give the one-thread result bitwise, with the same evaluations, and so
    does each run stepped alone."""
    rb = System("rigid_body")
    q, v = _tumbles(70, seed=10)  # enough runs for two thread chunks

    def inner():
        return SaturatedMRP(K=K, P=P, u_max=1.0) if saturated else MRPRegulator(K=K, P=P)

    kw = dict(t_final=6.0, q0=q, v0=v, record_every=5)
    one = simulate_batch(rb, RigidBodyLoop(rb, inner()), threads=1, **kw)
    two = simulate_batch(rb, RigidBodyLoop(rb, inner()), threads=2, **kw)
    ref = simulate_batch(rb, _NoBatchFace(rb, inner()), threads=1, **kw)
    crossed = 0
    for a, b, c in zip(one, two, ref):
        assert a.complete and _diff(a, b) == 0.0 and a.evaluations == b.evaluations
        assert _diff(a, c) < 1e-13
        crossed += bool(np.any(a["q"][:, 3] < 0))
    assert crossed >= 10
    for i in range(3):  # a single run is stepped by the same kernel: bit for bit
        alone = simulate(rb, RigidBodyLoop(rb, inner()), t_final=6.0, q0=q[i], v0=v[i], record_every=5)
        assert _diff(one[i], alone) == 0.0 and one[i].evaluations == alone.evaluations


def test_compiled_batch_with_dispersed_inertias_and_a_failing_run():
    """Per-run inertias (Batch.expand, the runs' own models in the kernel) equal separately edited models
    run alone; a run whose gain is NaN fails with the non-finite force, the others finish."""
    rb = System("rigid_body")
    n = 3
    q, v = _tumbles(n, seed=11)
    inertia = rb.model.body_inertia[1] * np.array([[1.0], [1.3], [0.7]])
    fields = {"body_inertia": np.repeat(rb.model.body_inertia[None], n, axis=0)}
    fields["body_inertia"][:, 1] = inertia
    Ks = np.array([K, K, np.nan])
    with pytest.raises(ValueError):
        MRPRegulator(K=Ks, P=P, per_run=True)  # the gains are checked: make the NaN appear after
    law = MRPRegulator(K=np.full(n, K), P=P, per_run=True)
    trs = simulate_batch(rb, RigidBodyLoop(rb, law), t_final=3.0, q0=q, v0=v, record_every=10, model_fields=fields)
    for i in range(n):
        s = System(rb)
        s.model.body_inertia[1] = inertia[i]
        mujoco.mj_setConst(s.model, mujoco.MjData(s.model))
        alone = simulate(s, RigidBodyLoop(s, MRPRegulator(K=K, P=P)), t_final=3.0, q0=q[i], v0=v[i], record_every=10)
        assert trs[i].complete and _diff(trs[i], alone) < 1e-12
    law2 = MRPRegulator(K=np.full(n, K), P=P, per_run=True)
    loop = RigidBodyLoop(rb, law2)
    original = loop.compiled_batch

    def poisoned():
        face = original()
        face[3][2, 1] = np.nan  # run 2's K, in the face's own per-run rows
        return face

    loop.compiled_batch = poisoned  # type: ignore[method-assign]
    trs = simulate_batch(rb, loop, t_final=1.0, q0=q, v0=v, record_every=10)
    assert [tr.complete for tr in trs] == [True, True, False] and "non-finite force" in trs[2].error


def test_compiled_steps_between_records_keep_per_run_failure_steps():
    """The compiled face takes the steps between two records in one call; a run whose force turns
    non-finite inside such a call fails at that step (its partial recording ends at the record before),
    and the others go on, equal to their runs alone."""
    rb = System("rigid_body")
    n = 3
    q, v = _tumbles(n, seed=12)
    loop = RigidBodyLoop(rb, MRPRegulator(K=K, P=P))
    original = loop.compiled_batch
    rows = []

    def keep():
        face = original()
        rows.append(face[3])
        return face

    loop.compiled_batch = keep  # type: ignore[method-assign]

    def signals(t, q, v, tau, fields):
        if t >= 0.5 - 1e-12:
            rows[0][1, 1] = np.nan  # run 1's K from the step after t = 0.5
        return {}

    trs = simulate_batch(rb, loop, t_final=2.0, q0=q, v0=v, record_every=10, signals=signals)
    assert [tr.complete for tr in trs] == [True, False, True] and "non-finite force" in trs[1].error
    assert trs[1].steps == 50 and trs[1].t[-1] == pytest.approx(0.5)
    for i in (0, 2):
        alone = simulate(rb, RigidBodyLoop(rb, MRPRegulator(K=K, P=P)), t_final=2.0, q0=q[i], v0=v[i], record_every=10)
        assert trs[i].steps == 200 and _diff(trs[i], alone) < 1e-12


class _NoChainFace(ChainLaw):
    """The same chain law without its compiled batch face: the law in Python at every stage."""

    def compiled_batch(self):  # type: ignore[override]
        return None


def test_chain_faces_equal_the_python_law():
    """ChainLaw's batch faces of (3.89) (it reads only q-dot) and (3.88) (the kernel gives it M from
    mj_fwdPosition / mj_fullM): single runs stepped by the compiled kernel against the Python law at
    every stage (bitwise for (3.89) with scalar and per-mode gains, 1e-14 for a full matrix and for
    (3.88)), and batches against their runs alone."""

    tl = System("three_link", K=0.0)
    q0, v0 = tl.initial_state()
    v0 = v0 + np.array([0.5, -0.3, 0.2])
    full = np.array([[1.0, 0.2, 0.0], [0.2, 0.8, 0.1], [0.0, 0.1, 0.6]])
    cases = [("xdot", 0.7, 0.0), ("xdot", np.array([0.5, 0.7, 0.9]), 0.0), ("xdot", full, 1e-14)]
    for kind, gain, tol in cases + [("eqv_scalar", 0.7, 1e-14)]:
        law = ChainLaw(tl, kind, gain)
        law.start(1)
        assert law.compiled_batch() is not None
        a = simulate(tl, ChainLaw(tl, kind, gain), t_final=3.0, q0=q0, v0=v0, record_every=3)
        b = simulate(tl, _NoChainFace(tl, kind, gain), t_final=3.0, q0=q0, v0=v0, record_every=3)
        assert _diff(a, b) <= tol * max(1.0, float(np.abs(b["tau"]).max())) and a.evaluations == b.evaluations
    rng = np.random.default_rng(13)
    q = q0 + 0.2 * rng.standard_normal((4, 3))
    v = 0.5 * rng.standard_normal((4, 3))
    for kind in ("xdot", "eqv_scalar", "eqv"):
        trs = simulate_batch(tl, ChainLaw(tl, kind, 0.7), t_final=2.0, q0=q, v0=v, record_every=4)
        for i, tr in enumerate(trs):
            alone = simulate(tl, ChainLaw(tl, kind, 0.7), t_final=2.0, q0=q[i], v0=v[i], record_every=4)
            assert tr.complete and _diff(tr, alone) < 1e-12


@pytest.mark.parametrize("gain", [0.7, np.array([0.4, 0.7, 1.0])])
def test_chain_eqv_face_equals_the_python_law(gain):
    """(3.87)'s face warm-starts each run's factors at every stage in the kernel (its first factors from
    eigh at the initial state, as the Python law's); the Python law's chain of warm starts also passes
    through the recorded states, so the factors differ by the sweeps' tolerance (1e-15) and the runs
    by 1e-12 over 10 s, with the same most sweeps per evaluation."""

    tl = System("three_link", K=0.0)
    q0, v0 = tl.initial_state()
    v0 = v0 + np.array([0.5, -0.3, 0.2])
    a_law, b_law = ChainLaw(tl, "eqv", gain), _NoChainFace(tl, "eqv", gain)
    a = simulate(tl, a_law, t_final=10.0, q0=q0, v0=v0, record_every=10)
    b = simulate(tl, b_law, t_final=10.0, q0=q0, v0=v0, record_every=10)
    assert _diff(a, b) < 1e-12 and a.evaluations == b.evaluations
    assert a_law.sweeps_of(0) == b_law.sweeps_of(0) >= 1


def test_chain_eqv_face_reports_a_warm_start_that_fails():
    """A run whose factors cannot be continued (here: primed non-finite) fails with the reason, alone."""

    class Twisted(ChainLaw):
        def prime_face(self, rows, q):  # type: ignore[override]
            super().prime_face(rows, q)
            rows[1, 27:36] = np.nan  # run 1's factors C

    tl = System("three_link", K=0.0)
    q0, v0 = tl.initial_state()
    q = np.tile(q0, (3, 1))
    v = np.tile(v0, (3, 1)) + np.array([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]])
    trs = simulate_batch(tl, Twisted(tl, "eqv", 0.5), t_final=0.5, q0=q, v0=v, record_every=5)
    assert [tr.complete for tr in trs] == [True, False, True]
    assert "eigenvalues of M_theta are not all positive" in trs[1].error and trs[1].steps == 0
