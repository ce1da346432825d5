"""The registry contract: every registered study is well formed, and a short run of each (its ``quick``
parameters) produces every signal its figures name, finite-or-None metrics, and well-formed rows and checks.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from eqv.lab.flat import flat_arrays
from eqv.lab.runner import _jsonable, parse_overrides
from eqv.lab.studies import Check, Context, Row, StudyResult, load_all
from viz.figures import FigureSpec, panel_series

STUDIES = load_all()


def test_every_study_module_is_discovered():
    """load_all imports every module of the package: each module that calls register is found."""
    import pkgutil
    import sys

    import eqv.lab.studies as pkg

    modules = {f"eqv.lab.studies.{m.name}" for m in pkgutil.iter_modules(pkg.__path__)}
    assert {"eqv.lab.studies.mrp_tumble", "eqv.lab.studies.chapter4", "eqv.lab.studies.large_rotation"} <= modules
    assert modules <= set(sys.modules)
    assert {"mrp-tumble", "two-link", "vscmg-velocity"} <= set(STUDIES)


def test_registry_is_well_formed():
    for name, s in STUDIES.items():
        assert s.name == name and s.ref and s.summary and callable(s.run)
        assert s.figures and all(isinstance(f, FigureSpec) for f in s.figures), name
        assert set(s.quick) <= set(s.params), (
            f"{name}: quick overrides unknown parameters {set(s.quick) - set(s.params)}"
        )
        s.check_params(dict(s.params))  # the defaults meet the study's own requirements
        s.check_params({**s.params, **s.quick})  # and so do the short run's


def _flat(x, key=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _flat(v, f"{key}.{k}")
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            yield from _flat(v, f"{key}[{i}]")
    else:
        yield key, x


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_short_run_produces_what_the_study_declares(name):
    study = STUDIES[name]
    params = parse_overrides(study, [f"{k}={json.dumps(v)}" for k, v in study.quick.items()])
    t0 = time.perf_counter()
    result = study.run(params, Context(progress=False))
    wall = time.perf_counter() - t0
    assert isinstance(result, StudyResult)
    traj = flat_arrays(result.runs, result.main)  # the names of trajectory.npz: one rule, no collision
    assert "t" in traj and np.ndim(traj["t"]) == 1 and len(traj["t"]) >= 2
    assert all(len(tr.t) >= 2 for tr in result.runs.values())
    for fig in study.figures:
        for panel in fig.panels:
            found = panel_series(panel, result.runs)
            assert found, f"{name}: Fig {fig.number} panel {panel.title!r} finds none of {panel.signals} in the runs"
    doc = json.loads(json.dumps(_jsonable(result.metrics)))  # JSON-able; NaN/inf become None ("not measured")
    for key, value in _flat(doc):
        assert value is None or isinstance(value, (bool, int, str)) or math.isfinite(value), (name, key)
    assert result.checks and all(
        isinstance(c, Check) and c.kind in ("verification", "claim", "limit") for c in result.checks
    )
    assert all(isinstance(c.passed, bool) for c in result.checks if c.kind == "verification")
    assert all(isinstance(r, Row) and r.quantity for r in result.rows)
    assert wall < 60, f"{name}: the quick run took {wall:.1f} s"


def test_every_parameter_has_units_and_meaning():
    missing = sorted({f"{s.name}.{k}" for s in STUDIES.values() for k in s.params if not s.describe(k)})
    assert not missing, f"parameters without units and meaning (param(...) of the study's dataclass): {missing}"


def test_a_parameter_dataclass_carries_its_units_meaning_and_dissertation_value():
    from dataclasses import dataclass

    from eqv.errors import InputError
    from eqv.lab.studies import registry
    from eqv.lab.studies.registry import Study, param

    @dataclass(frozen=True)
    class P:
        gain: float = param(0.5, "1/s: damping gain", dissertation=0.7)
        theta0_deg: list = param([10.0, 20.0], "deg: initial angles")
        t_final: float = param(5.0, "")

    s = Study("x", "ref", "summary", P(), lambda p, c: None)  # type: ignore[arg-type,return-value]
    assert s.params == {"gain": 0.5, "theta0_deg": [10.0, 20.0], "t_final": 5.0}
    assert s.describe("gain") == "1/s: damping gain (dissertation: 0.7)"
    assert s.describe("theta0_deg") == "deg: initial angles"
    assert s.describe("t_final") == ""  # no shared glossary to fall back on: a field without a doc has none
    assert not hasattr(registry, "PARAMETERS") and not hasattr(registry, "describe_param")
    d = Study("d", "ref", "summary", {"gain": 0.5, "t_final": 5.0}, lambda p, c: None, param_docs={"gain": "1/s: c"})  # type: ignore[arg-type,return-value]
    assert (d.describe("gain"), d.describe("t_final")) == ("1/s: c", "")  # a dict study: only the docs it gives
    assert P().theta0_deg is not P().theta0_deg  # a mutable default is copied per instance
    with pytest.raises(InputError, match="params must be a dict or a dataclass"):
        Study("y", "ref", "summary", [1, 2], lambda p, c: None)  # type: ignore[arg-type,return-value]


def test_table35_rows_file_is_the_enumeration():
    """sweeps/table35-readings.rows.json is exactly table35_readings() (no stale data shipped)."""
    from pathlib import Path

    from eqv.lab.studies.rigid_body_euler import table35_readings

    rows = json.loads((Path(__file__).resolve().parents[1] / "sweeps" / "table35-readings.rows.json").read_text())
    assert rows == table35_readings() and len(rows) == 180
    assert len({json.dumps(r["inertia"]) for r in rows}) == 180


def test_run_all_leaves_out_the_on_demand_studies(tmp_path, capsys, monkeypatch):
    """`eqv run all` runs every study but the on-demand ones (minutes each), and names what it left out."""
    from eqv.lab import cli, runner

    ran: list[str] = []
    monkeypatch.setattr(runner, "run_study", lambda name, *a, **k: ran.append(name) or True)
    on_demand = sorted(n for n, s in STUDIES.items() if s.on_demand)
    assert on_demand == ["vscmg-pyramid-score"]
    cli.main(["run", "all", "--out", str(tmp_path), "--no-rerun", "--workers", "1"])
    assert sorted(ran) == sorted(set(STUDIES) - set(on_demand))
    assert "leaves out vscmg-pyramid-score" in capsys.readouterr().err
