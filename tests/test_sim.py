"""The loop: per-stage control equals a continuous law, recording, sinks, partial results."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from eqv.sim import PartialRunError, simulate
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
    tr = simulate(s, None, t_final=1.0, dt=0.01, record_every=5, sinks=[sink],
                  signals=lambda t, q, v, tau, d: {"E": d.energy.sum()})
    assert tr.t.shape == (21,) and np.allclose(tr.t, np.arange(21) * 0.05)
    assert tr.xpos.shape == (21, s.model.nbody, 3) and tr.xquat.shape == (21, s.model.nbody, 4)
    assert chunks[-1] == "closed" and sum(len(c.t) for c in chunks[:-1]) == 21
    assert sink.info.body_names[1] == "link1"
    # energy is conserved to RK4 accuracy (dt 0.01: ~1e-4 relative over 1 s, notes sec. 2)
    assert np.ptp(tr["E"]) / tr["E"][0] < 1e-4


def test_controller_errors_and_partial_results():
    s = System("two_link")
    with pytest.raises(PartialRunError, match="shape") as exc:
        simulate(s, lambda t, q, v: np.zeros(3), t_final=1.0)
    assert exc.value.partial.complete is False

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
