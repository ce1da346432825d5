"""eqv.inertia: physical inertias and batched Euler feedback runs; eqv.tuning.match_gains.

The batched RK4 of Euler's equations (3.73) is held to the project's one loop (``simulate`` on the
``EulerEquations`` ODE model, the same RK4 tableau: equal to rounding, 1e-13) and to an independent scipy
integration (DOP853 at rtol 1e-11: RK4 at 0.01 s is within ~1e-9 of it over 5 s).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.velocity import momentum_feedback, rate_feedback
from eqv.dynamics import EulerEquations
from eqv.errors import InputError
from eqv.inertia import euler_feedback_runs, physical_inertias
from eqv.reference import euler_rate_feedback
from eqv.sim import simulate
from eqv.tuning import match_gain, match_gains

W0 = np.radians([90.0, -70.0, 50.0])


def test_physical_inertias_are_real_mass_distributions():
    I = physical_inertias(500, moments=(0.5, 20.0), seed=3)
    assert I.shape == (500, 3, 3)
    assert np.allclose(I, np.swapaxes(I, 1, 2), atol=1e-12)
    J = np.linalg.eigvalsh(I)
    assert J.min() >= 0.5 * (1 - 1e-12) and J.max() <= 20.0 * (1 + 1e-12)
    assert np.all(J[:, 0] + J[:, 1] >= J[:, 2] * (1 - 1e-12))  # triangle inequality
    off = np.abs(I[:, [0, 0, 1], [1, 2, 2]])
    assert np.all(off.min(axis=1) > 0)  # fully populated
    assert np.array_equal(I, physical_inertias(500, moments=(0.5, 20.0), seed=3))  # reproducible
    assert not np.array_equal(I, physical_inertias(500, moments=(0.5, 20.0), seed=4))


@pytest.mark.parametrize("kind", ["momentum", "rate"])
def test_batched_runs_are_the_one_loop_run(kind):
    I = physical_inertias(4, seed=1)
    gains = np.array([0.3, 0.5, 1.0, 2.0])
    runs = euler_feedback_runs(I, W0, kind=kind, gain=gains, dt=0.1, t_final=3.0)
    for k in range(4):
        law = (
            (lambda w, k=k: momentum_feedback(I[k], w, gain=gains[k]))
            if kind == "momentum"
            else (lambda w, k=k: rate_feedback(w, gain=gains[k]))
        )
        model = EulerEquations(I[k], law)
        tr = simulate(
            model,
            q0=np.zeros(0),
            y0=W0,
            dt=0.1,
            t_final=3.0,
            signals=lambda t, q, v, tau, y: {"w": y, "T": model.kinetic(y), "u": float(np.linalg.norm(tau))},
        )
        assert np.abs(tr["w"] - runs.omega[k]).max() < 1e-13
        assert np.abs(tr["T"] - runs.T[k]).max() < 1e-13 * tr["T"].max()
        assert np.abs(tr["u"] - runs.effort[k]).max() < 1e-13 * tr["u"].max()


def test_batched_runs_converge_to_scipy():
    I = physical_inertias(3, seed=2)
    runs = euler_feedback_runs(I, W0, kind="rate", gain=1.5, dt=0.01, t_final=5.0)
    for k in range(3):
        ref = euler_rate_feedback(I[k], W0, 1.5, runs.t)
        assert np.abs(runs.omega[k] - ref).max() < 1e-8


def test_momentum_feedback_energy_is_exponential():
    """(3.108): T = T0 exp(-2 P t) up to RK4 error at 0.01 s (a bound, 1e-9 in ln T over 5 s)."""
    I = physical_inertias(8, seed=5)
    runs = euler_feedback_runs(I, W0, kind="momentum", gain=0.33, dt=0.01, t_final=5.0)
    dev = np.log(runs.T) - (np.log(runs.T[:, :1]) - 0.66 * runs.t)
    assert np.abs(dev).max() < 1e-9


def test_bad_input_raises():
    I = physical_inertias(2)
    with pytest.raises(InputError, match="n must be"):
        physical_inertias(0)
    with pytest.raises(InputError, match="moments must be"):
        physical_inertias(3, moments=(2.0, 1.0))
    with pytest.raises(InputError, match="kind must be"):
        euler_feedback_runs(I, W0, kind="eqv", gain=1.0, dt=0.1, t_final=1.0)
    with pytest.raises(InputError, match="positive-definite"):
        euler_feedback_runs(-I, W0, kind="rate", gain=1.0, dt=0.1, t_final=1.0)
    with pytest.raises(InputError, match="gain must be"):
        euler_feedback_runs(I, W0, kind="rate", gain=[1.0, -1.0], dt=0.1, t_final=1.0)
    with pytest.raises(InputError, match="shape"):
        euler_feedback_runs(I[0], W0, kind="rate", gain=1.0, dt=0.1, t_final=1.0)


def test_match_gains_equals_match_gain():
    """The batched bisection finds, run by run, the gain the scalar brentq rule finds (to 1e-9 relative)."""
    I = physical_inertias(5, seed=7)
    targets = euler_feedback_runs(I, W0, kind="momentum", gain=0.33, dt=0.1, t_final=6.0).effort.max(axis=1)

    def peaks(g):
        return euler_feedback_runs(I, W0, kind="rate", gain=g, dt=0.1, t_final=6.0).effort.max(axis=1)

    gains = match_gains(peaks, targets, bracket=(0.1, 8.0))
    assert np.allclose(peaks(gains), targets, rtol=1e-9)
    for k in range(5):
        one = match_gain(
            lambda g, k=k: float(
                euler_feedback_runs(I[k : k + 1], W0, kind="rate", gain=g, dt=0.1, t_final=6.0).effort.max()
            ),
            float(targets[k]),
            bracket=(0.1, 8.0),
        )
        assert gains[k] == pytest.approx(one.gain, rel=1e-9)
    with pytest.raises(InputError, match="does not straddle"):
        match_gains(peaks, targets, bracket=(5.0, 8.0))
    with pytest.raises(InputError, match="targets must be"):
        match_gains(peaks, -targets)
