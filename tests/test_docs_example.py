"""The "add a study" example of docs/architecture.md, extracted and run as a user would: the one file
registers a study with its own law and parameters (no other file edited), which then runs, lists its
parameters' units, sweeps over the law in batches, compares and reports."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from eqv.lab.cli import main
from eqv.lab.studies import REGISTRY, load_all

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
NAME = "example-chain-damping"


@pytest.fixture
def example(tmp_path):
    """The documented block as the user's own module, imported (which registers the study)."""
    load_all()
    block = re.search(r"<!-- study-example[^>]*-->\n```python\n(.*?)```", DOC.read_text(), re.S)
    assert block is not None, "docs/architecture.md lost its study example"
    path = tmp_path / "my_study.py"
    path.write_text(block.group(1))
    spec = importlib.util.spec_from_file_location("my_study", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["my_study"] = module
    spec.loader.exec_module(module)
    yield module
    REGISTRY.pop(NAME, None)
    sys.modules.pop("my_study", None)


def _results(d: Path) -> dict:
    return json.loads((d / NAME / "results.json").read_text())


def test_the_example_is_one_file_with_its_own_parameter_units(example, capsys):
    assert NAME in REGISTRY and REGISTRY[NAME].run_batch is not None
    assert main(["list", NAME]) == 0
    out = capsys.readouterr().out
    assert "1/s: damping gain c" in out and "rad/s: initial joint rates" in out


def test_the_example_runs_and_its_checks_measure_the_motion(example, tmp_path):
    runs = tmp_path / "runs"
    assert main(["run", NAME, "--out", str(runs), "--workers", "1", "--no-rerun"]) == 0
    res = _results(runs)
    assert [c["passed"] for c in res["checks"]] == [True, True]
    assert res["metrics"]["decades_per_s"] == pytest.approx(2 * 0.5 / np.log(10), rel=1e-6)  # T0 exp(-2ct)
    assert (runs / NAME / "figex1.png").is_file()
    assert main(["run", NAME, "--out", str(runs), "--workers", "1", "--no-rerun", "--set", 'law="qdot"']) == 0
    assert len(_results(runs)["checks"]) == 1  # the exponential identity is the mass-weighted law's only
    assert main(["report", str(runs)]) == 0
    assert NAME in (runs / "REPORT.md").read_text()


def test_the_example_sweeps_over_its_law_in_batches_and_compares(example, tmp_path):
    out = tmp_path / "sweep"
    argv = ["sweep", NAME, "--grid", 'law=["mass","qdot"]', "--random", "thetadot0=uniform(-1,1)"]
    argv += ["--samples", "3", "--seed", "1", "--set", "t_final=2.0", "--out", str(out), "--workers", "1"]
    assert main(argv) == 0
    rows = pq.read_table(out / "runs.parquet").to_pylist()
    assert sorted(r["p.law"] for r in rows) == ["mass"] * 3 + ["qdot"] * 3
    assert all(r["status"] == "ok" for r in rows)
    mass = [r for r in rows if r["p.law"] == "mass"]
    assert all(r["m.decades_per_s"] == pytest.approx(2 * 0.5 / np.log(10), rel=1e-6) for r in mass)
    one = mass[0]  # a row of the batched sweep is the single run with its parameters
    single = tmp_path / "single"
    v0 = json.dumps(list(one["p.thetadot0"]))
    assert main(["run", NAME, "--out", str(single), "--workers", "1", "--no-rerun", "--no-figures",
                 "--set", "t_final=2.0", "--set", f"thetadot0={v0}"]) == 0  # fmt: skip
    assert _results(single)["metrics"]["T_final_over_T0"] == pytest.approx(one["m.T_final_over_T0"], rel=1e-12)
    assert main(["compare", str(out), "--by", "law"]) == 0
    assert (out / "COMPARE.md").is_file()
