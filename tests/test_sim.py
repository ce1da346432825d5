"""The loop: per-stage control equals a continuous law, recording, sinks, partial results."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from eqv.errors import InputError, RunInterrupted
from eqv.sim import PartialRunError, StopRequest, simulate
from eqv.system import System


def test_stagewise_control_is_the_continuous_law():
    """A damped three-link with a state-dependent law: MuJoCo RK4 (dt 0.01) vs solve_ivp (rtol 1e-11).

    With the law evaluated at every RK4 stage the global error is O(dt^4) (~1e-9 here); with a
    zero-order hold it is O(dt) (~1e-3), which the second assertion shows.
    """
    s = System("three_link")
    gain = 0.8

    def law(t, q, v):
        return -gain * v + 0.1 * np.sin(q)

    q0, v0 = np.array([0.2, -0.4, 0.3]), np.array([0.5, -0.2, 0.1])
    tr = simulate(s, law, t_final=2.0, q0=q0, v0=v0, dt=0.01, record_every=10)

    def rhs(t, x):
        q, v = x[:3], x[3:]
        dyn = s.dynamics(q, v, law(t, q, v))
        return np.r_[v, dyn["qacc"]]

    ref = solve_ivp(rhs, (0, 2.0), np.r_[q0, v0], rtol=1e-11, atol=1e-12, t_eval=tr.t, method="DOP853")
    assert np.abs(tr["q"] - ref.y[:3].T).max() < 1e-8
    held = simulate(s, law, t_final=2.0, q0=q0, v0=v0, dt=0.01, record_every=10, hold=True)
    assert np.abs(held["q"] - ref.y[:3].T).max() > 1e-5


def test_recording_and_sinks():
    s = System("two_link")
    chunks = []

    class Sink:
        def open(self, info):
            self.info = info

        def write(self, chunk):
            chunks.append(chunk)

        def close(self):
            chunks.append("closed")

    sink = Sink()
    tr = simulate(
        s,
        None,
        t_final=1.0,
        dt=0.01,
        record_every=5,
        sinks=[sink],
        signals=lambda t, q, v, tau, d: {"E": d.energy.sum()},
    )
    assert tr.t.shape == (21,) and np.allclose(tr.t, np.arange(21) * 0.05)
    assert tr.xpos.shape == (21, s.model.nbody, 3) and tr.xquat.shape == (21, s.model.nbody, 4)
    assert chunks[-1] == "closed" and sum(len(c.t) for c in chunks[:-1]) == 21
    assert sink.info.body_names[1] == "link1"
    # energy is conserved to RK4 accuracy (dt 0.01: ~1e-4 relative over 1 s, docs/mujoco-facts.md sec. 2)
    assert np.ptp(tr["E"]) / tr["E"][0] < 1e-4


def test_controller_errors_and_partial_results():
    s = System("two_link")
    with pytest.raises(InputError, match="shape"):  # wrong from the start: bad input, nothing ran
        simulate(s, lambda t, q, v: np.zeros(3), t_final=1.0)

    def narrows(t, q, v):  # a (1,) force later in the run is never broadcast to every dof
        return np.zeros(2) if t < 0.3 else np.zeros(1)

    with pytest.raises(PartialRunError, match=r"shape \(2,\), got \(1,\)") as exc:
        simulate(s, narrows, t_final=1.0, dt=0.01)
    assert exc.value.partial.complete is False and 25 <= len(exc.value.partial.t) <= 31

    def blowup(t, q, v):
        if t > 0.5:
            return np.array([np.nan, 0.0])
        return np.zeros(2)

    with pytest.raises(PartialRunError, match="non-finite") as exc:
        simulate(s, blowup, t_final=1.0, dt=0.01)
    part = exc.value.partial
    assert 40 <= len(part.t) <= 52 and part.t[-1] <= 0.51


def test_bad_arguments():
    s = System("two_link")
    with pytest.raises(ValueError, match="t_final"):
        simulate(s, None, t_final=-1.0)
    with pytest.raises(ValueError, match="dt"):
        simulate(s, None, t_final=1.0, dt=0.0)
    with pytest.raises(ValueError, match="shape"):
        simulate(s, None, t_final=1.0, q0=np.zeros(5))


def test_stop_request_interrupts_with_the_partial_trajectory():
    s = System("two_link")
    req = StopRequest()

    def law(t, q, v):
        if t > 0.25:
            req.set(2)
        return np.zeros(2)

    with pytest.raises(RunInterrupted) as exc:
        simulate(s, law, t_final=1.0, dt=0.01, stop_request=req)
    assert exc.value.signum == 2 and not exc.value.partial.complete
    assert 0.25 <= exc.value.partial.t[-1] <= 0.3


def test_memory_budget_refuses_before_the_first_step():
    s = System("two_link")
    with pytest.raises(InputError, match="memory budget") as exc:
        simulate(s, None, t_final=1e6, dt=0.01, memory_budget=10_000_000)
    assert "record_every" in str(exc.value)
    tr = simulate(s, None, t_final=1.0, dt=0.01, memory_budget=10_000_000)
    assert tr.complete


def test_reserved_signal_names_and_zero_quaternions():
    s = System("two_link")
    with pytest.raises(InputError, match="own names"):
        simulate(s, None, t_final=0.1, dt=0.01, signals=lambda t, q, v, tau, d: {"q": q})
    rb = System("rigid_body")
    q0 = rb.initial_state()[0]
    q0[3:7] = 0.0
    with pytest.raises(InputError, match="unit quaternion"):
        simulate(rb, None, t_final=0.1, q0=q0)
    with pytest.raises(InputError, match="shorter than one step"):
        simulate(s, None, t_final=0.001, dt=0.01)


def test_adaptive_records_are_solve_ivps_and_count_the_accepted_steps():
    """The adaptive path steps scipy's solver as solve_ivp does: the rows at t_eval are solve_ivp's (to
    rounding, 1e-14) and ``steps`` is the number of accepted steps (solve_ivp's step times without t_eval)."""
    from scipy.integrate import solve_ivp

    from eqv.dynamics import EulerEquations
    from eqv.errors import InputError

    I = np.array([[3.0, 0.2, 0.1], [0.2, 2.0, -0.3], [0.1, -0.3, 1.5]])
    model = EulerEquations(I, lambda w: -0.4 * w)
    w0 = np.array([1.0, -0.5, 0.3])
    t_eval = np.linspace(0.0, 4.0, 41)
    for method in ("RK23", "DOP853"):
        tr = simulate(
            model, q0=np.zeros(0), y0=w0, dt=4.0, t_final=4.0, method=method, rtol=1e-8, atol=1e-10, t_eval=t_eval
        )
        Iinv = np.linalg.inv(I)

        def f(t, w):
            return Iinv @ (-np.cross(w, I @ w) - 0.4 * w)

        ref = solve_ivp(f, (0.0, 4.0), w0, method=method, rtol=1e-8, atol=1e-10, t_eval=t_eval)
        free = solve_ivp(f, (0.0, 4.0), w0, method=method, rtol=1e-8, atol=1e-10)
        assert np.abs(tr["y"] - ref.y.T).max() < 1e-14
        assert tr.steps == len(free.t) - 1 and tr.evaluations == ref.nfev  # dense output counted as solve_ivp counts it
    with pytest.raises(InputError, match="solve_ivp method"):
        simulate(model, q0=np.zeros(0), y0=w0, dt=4.0, t_final=4.0, method="Euler")
