"""Chapter III studies: registered, run on shortened horizons, JSON-able, checks pass."""

import json

import numpy as np
import pytest

from eqv.lab.studies import (
    constrained_multi_link,  # noqa: F401  (registers)
    registry,
    three_link_manipulator,  # noqa: F401  (registers)
    unconstrained_two_link,  # noqa: F401  (registers)
)

SHORT = {
    "three-link-eigen": {"t_final": 6.0, "samples": 600},
    "two-link": {"t_final": 4.0},
    "forked-chain": {"t_final": 2.0},
}


@pytest.mark.parametrize("name", sorted(SHORT))
def test_study_runs_and_its_checks_pass(name):
    st = registry.REGISTRY[name]
    params = {**st.params, **SHORT[name]}
    res = st.run(params, registry.Context(progress=False))
    json.dumps(res.metrics)
    json.dumps(res.reference)
    assert res.runs and all(
        np.all(np.isfinite(tr.t)) and all(np.all(np.isfinite(v)) for v in tr.signals.values())
        for tr in res.runs.values()
    )
    failed = [c for c in res.checks if c.kind == "verification" and not c.passed]  # claims are about the defaults
    if name == "three-link-eigen":  # the first near-miss is at 4.6 s; all claims hold on 6 s
        assert not failed, failed
    elif name == "two-link":
        assert not failed, failed
        assert res.metrics["energy_error"]["eqv"]["max_abs"] < res.metrics["energy_error"]["lu"]["max_abs"]
    else:
        assert not failed, failed
        assert res.metrics["separate_mode_index"] in range(4)


def test_chain_xy_points_are_the_point_masses():
    import math

    import numpy as np

    from eqv import models
    from eqv.lab.eqv_layer import chain_xy
    from eqv.lab.studies.constrained_multi_link import FORKED_PATH
    from eqv.system import System

    s = System("two_link")
    q = np.array([[0.3, 0.9], [-1.0, 2.0]])
    xy = chain_xy(s, q)
    for k in range(2):
        th = s.to_theta(q[k])
        elbow = 0.5 * np.array([math.cos(th[0]), math.sin(th[0])])
        assert np.allclose(xy[k, 0], 0) and np.allclose(xy[k, 1], elbow, atol=1e-15)
        assert np.allclose(xy[k, 2], s.site_position("hand", q[k])[:2], atol=1e-15)
    f = System("forked_chain")
    xy = chain_xy(f, np.array([[0.2, 0.1, 0.4, 2.0]]), FORKED_PATH)
    assert xy.shape == (1, 4, 2) and np.allclose(xy[0, 1], 0)
    assert np.allclose(xy[0, 3], f.site_position("hand", np.array([0.2, 0.1, 0.4, 2.0]))[:2], atol=1e-15)
    assert np.isclose(np.linalg.norm(xy[0, 0]), 1.5)  # the third link's tip, l3 = 1.5
    assert models.pfaffian_rows(f.model)


def test_three_link_never_equal_claim_fails_when_the_sampling_cannot_resolve_the_near_misses():
    """The claim compares each sampled minimum of lambda3 - lambda2 with how far it could fall between samples;
    at 0.5 s samples it cannot exclude a crossing (not reproduced), at 0.005 s it can."""
    st = registry.REGISTRY["three-link-eigen"]
    verdict = {}
    for samples in (12, 1200):
        res = st.run({**st.params, "t_final": 6.0, "samples": samples}, registry.Context(progress=False))
        (c,) = [c for c in res.checks if c.name == "eigenvalues never equal"]
        verdict[samples] = (c.status, res.metrics["min_gap_over_resolution"])
    assert verdict[12][0] == "not reproduced" and verdict[12][1] <= 1, verdict
    assert verdict[1200][0] == "reproduced" and verdict[1200][1] > 1, verdict
