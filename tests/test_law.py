"""The law interface ``law(t, s)`` (eqv.sim.Law): a user's numpy law of the runs' State, batched by
construction, against the loop's other law shapes and against MuJoCo's own stepping."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from controllers.mrp import MRPRegulator
from eqv.errors import InputError
from eqv.laws import RigidBodyLoop
from eqv.sim import State, simulate, simulate_batch
from eqv.sim.batch_law import _is_state_law
from eqv.system import System

K, P = 7.11, np.array([18.67, 2.67, 10.67])


@dataclass(frozen=True)
class UserMRP:
    """(2.71) on the MRP of the selected set (2.31)/(2.35), written as a user would: numpy on (k, ...) rows."""

    K: float
    P: np.ndarray

    def start(self, n: int) -> None:
        object.__setattr__(self, "sign", np.ones(n))

    def sigma(self, s: State) -> np.ndarray:
        sg = self.sign[s.ids][:, None]  # type: ignore[attr-defined]
        return (sg * s.q[:, 4:7]) / (1.0 + sg * s.q[:, 3:4])

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        tau = np.zeros_like(s.v)
        tau[:, 3:6] = -self.K * self.sigma(s) - s.v[:, 3:6] * self.P  # (2.71), diagonal [P]
        return tau

    def switch(self, s: State) -> np.ndarray:
        return s.q[:, 3]  # beta_0 = 0 where |sigma| = 1

    def select(self, s: State) -> None:
        self.sign[s.ids] = np.where(s.q[:, 3] < 0, -1.0, 1.0)  # type: ignore[attr-defined]


def _tumble(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    sig = np.array([0.6, -0.4, 0.2]) + 0.05 * rng.standard_normal((n, 3))
    s2 = np.sum(sig**2, axis=1, keepdims=True)
    quat = np.column_stack([(1 - s2[:, 0]) / (1 + s2[:, 0]), 2 * sig / (1 + s2)])
    q = np.zeros((n, 7))
    q[:, 3:] = quat
    v = np.zeros((n, 6))
    v[:, 3:] = np.array([0.7, 0.2, -0.15]) + 0.1 * rng.standard_normal((n, 3))
    return q, v


def test_recognised_by_signature() -> None:
    assert _is_state_law(lambda t, s: s.v)
    assert _is_state_law(UserMRP(K, P))
    assert not _is_state_law(lambda t, q, v: v)
    assert _is_state_law(lambda t, s, gain=1.0: s.v)  # a parameter with a default leaves it (t, s)
    assert _is_state_law(RigidBodyLoop(System("rigid_body"), MRPRegulator(K=K, P=P)))  # the library's laws too


def test_state_law_single_run_equals_scalar_law_bitwise() -> None:
    """A damping law as law(t, s) and as (t, q, v): the same forces, so the same run, bit for bit."""
    tl = System("three_link", K=0.0)
    a = simulate(tl, lambda t, s: -0.5 * s.v, t_final=0.5, record_every=5)
    b = simulate(tl, lambda t, q, v: -0.5 * v, t_final=0.5, record_every=5)
    assert np.array_equal(a["q"], b["q"]) and np.array_equal(a["v"], b["v"]) and np.array_equal(a["tau"], b["tau"])


def test_state_law_batch_rows_equal_single_runs() -> None:
    """Each row of a batch of a law(t, s) equals the run alone (rounding of batched numpy: 1e-13)."""
    tl = System("three_link", K=0.0)
    q0, v0 = tl.initial_state()
    v0s = v0 + np.linspace(-0.5, 0.5, 4)[:, None]
    law = lambda t, s: -0.5 * s.v - 0.1 * s.q  # noqa: E731
    batch = simulate_batch(tl, law, v0=v0s, t_final=0.4, record_every=4)
    for i, tr in enumerate(batch):
        one = simulate(tl, law, v0=v0s[i], t_final=0.4, record_every=4)
        np.testing.assert_allclose(tr["q"], one["q"], rtol=0, atol=1e-13)
        np.testing.assert_allclose(tr["v"], one["v"], rtol=0, atol=1e-13)


def test_user_mrp_law_with_switch_matches_library_law() -> None:
    """A user's (2.71) with shadow-set switch and select, batched, against the library's RigidBodyLoop
    (MRPRegulator, its compiled face) over a tumble through 180 deg: the same switch located, states equal
    to 1e-10 (the arithmetic of [P] omega differs: diagonal product vs matrix product)."""
    rb = System("rigid_body")
    q0, v0 = _tumble(3)
    ours = simulate_batch(rb, UserMRP(K, P), q0=q0, v0=v0, t_final=20.0, record_every=20)
    lib = simulate_batch(rb, RigidBodyLoop(rb, MRPRegulator(K=K, P=P)), q0=q0, v0=v0, t_final=20.0, record_every=20)
    for a, b in zip(ours, lib):
        assert a.complete and b.complete
        np.testing.assert_allclose(a["q"], b["q"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(a["v"], b["v"], rtol=0, atol=1e-10)
    assert any(np.any(tr["q"][:, 3] < 0) for tr in ours)  # the tumble crosses 180 deg: a switch was located


def test_state_law_reads_mass_matrix() -> None:
    """``needs = ("M",)`` gives s.M, MuJoCo's dense mass matrix at the stage state (System.mass there)."""
    tl = System("three_link", K=0.0)
    seen: list[np.ndarray] = []

    class Momentum:
        needs = ("M",)

        def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
            seen.append((s.q[0].copy(), s.M[0].copy()))  # type: ignore[arg-type]
            return -0.2 * np.einsum("kij,kj->ki", s.M, s.v)

    simulate(tl, Momentum(), t_final=0.05)
    assert len(seen) >= 4
    for q, M in seen[:8]:
        np.testing.assert_allclose(M, tl.mass(q), rtol=0, atol=1e-12)


def test_state_law_errors() -> None:
    tl = System("three_link", K=0.0)
    with pytest.raises(InputError, match=r"shape \(1, 3\)"):
        simulate(tl, lambda t, s: np.zeros(3), t_final=0.01)
    with pytest.raises(AttributeError, match="needs"):
        State(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, int)).M


def test_the_documented_example_runs() -> None:
    """docs/architecture.md's law example, extracted and run as written: 256 complete runs, each the run
    of the same law alone (1e-13), and the law's damping takes kinetic energy out (T(2 s) < T(0))."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "architecture.md").read_text()
    block = re.search(r"<!-- law-example[^>]*-->\n```python\n(.*?)```", doc, re.S)
    assert block is not None, "docs/architecture.md lost its law example"
    scope: dict = {}
    exec(compile(block.group(1), "docs/architecture.md", "exec"), scope)
    runs, chain, damping, v0 = scope["runs"], scope["chain"], scope["damping"], scope["v0"]
    assert len(runs) == 256 and all(tr.complete for tr in runs)
    one = simulate(chain, damping, v0=v0[7], t_final=2.0, record_every=10)
    np.testing.assert_allclose(runs[7]["v"], one["v"], rtol=0, atol=1e-13)
    M0, M1 = chain.mass(runs[7]["q"][0]), chain.mass(runs[7]["q"][-1])
    v_0, v_1 = runs[7]["v"][0], runs[7]["v"][-1]
    assert 0.5 * v_1 @ M1 @ v_1 < 0.5 * v_0 @ M0 @ v_0
