"""Chapter III studies: registered, run on shortened horizons, JSON-able, checks pass."""

import json

import numpy as np
import pytest

from eqv.studies import registry
from eqv.studies import chapter3  # noqa: F401  (registers)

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
    assert "t" in res.trajectory and all(np.all(np.isfinite(v)) for v in res.trajectory.values())
    failed = [c for c in res.checks if not c.passed]
    if name == "three-link-eigen":  # the first near-miss is at 4.6 s; all claims hold on 6 s
        assert not failed, failed
    elif name == "two-link":
        assert not failed, failed
        assert res.metrics["energy_error"]["eqv"]["max_abs"] < res.metrics["energy_error"]["lu"]["max_abs"]
    else:
        assert not failed, failed
        assert res.metrics["separate_mode_index"] in range(4)
