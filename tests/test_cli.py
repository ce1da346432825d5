"""The `eqv` command: listing, bad input as one-line errors, a short real run writing its files."""

import json
import subprocess
import sys

import numpy as np
import pytest

from eqv.lab.cli import main
from eqv.lab.studies import load_all


def _run(*args):
    return subprocess.run([sys.executable, "-m", "eqv.lab.cli", *args], capture_output=True, text=True, timeout=600)


def test_every_registered_study_is_well_formed():
    studies = load_all()
    assert {"mrp-tumble", "mrp-saturated"} <= set(studies)
    for s in studies.values():
        assert s.name and s.ref and s.summary
        json.dumps(s.params)


def test_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "mrp-tumble" in out and "2.3.4.1" in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["run", "no-such-study"], "unknown study 'no-such-study'"),
        (["run", "mrp-tumble", "--set", "K=abc"], "--set K"),
        (["run", "mrp-tumble", "--set", "nokey=1"], "has no parameter 'nokey'"),
        (["run", "mrp-tumble", "--set", "sigma0=[1, 2]"], "expected a value like"),
        (["run", "mrp-tumble", "--set", "K"], "KEY=VALUE"),
    ],
)
def test_bad_input_is_one_line_without_traceback(args, message):
    r = _run(*args)
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_short_run_writes_results_and_fails_unmeasurable_checks(tmp_path):
    """30 s of mrp-tumble is too short to fit the slow axis: the run must say so (exit 1), not pass."""
    r = _run("run", "mrp-tumble", "--set", "t_final=30", "--out", str(tmp_path), "--no-rerun", "--no-figures")
    assert r.returncode == 1, r.stderr
    res = json.loads((tmp_path / "mrp-tumble" / "results.json").read_text())
    assert {"study", "dissertation_ref", "params", "metrics", "reference", "checks"} <= set(res)
    assert res["params"]["t_final"] == 30
    assert any(not c["passed"] for c in res["checks"])
    traj = np.load(tmp_path / "mrp-tumble" / "trajectory.npz")
    assert {"t", "sigma", "omega", "u"} <= set(traj.files)
    assert traj["sigma"].shape == (len(traj["t"]), 3)
    assert "T_1 measured" in r.stdout


def test_exit_codes_follow_verifications_and_expected_claims(tmp_path):
    """Exit 0 when every verification passes and every claim has its expected status (eqv-rigid-body-euler
    has a claim expected *not reproduced*); exit 1 for a changed claim or a failed verification."""
    name = "eqv-rigid-body-euler"
    ok = _run("run", name, "--out", str(tmp_path), "--no-rerun", "--no-figures")
    assert ok.returncode == 0, ok.stderr
    res = json.loads((tmp_path / name / "results.json").read_text())
    claims = [c for c in res["checks"] if c["kind"] == "claim"]
    assert any(c["status"] == "not reproduced" == c["expected"] and c["why"] for c in claims)
    assert res["verdict"] == {"verifications_failed": [], "claims_changed": []}
    # claims that change status: another rate gain (the equal-effort and onset statements move)
    changed = _run("run", name, "--set", "P_x=1.0", "--out", str(tmp_path), "--no-rerun", "--no-figures")
    assert changed.returncode == 1 and "CHANGED: claim not reproduced, expected reproduced" in changed.stdout
    assert json.loads((tmp_path / name / "results.json").read_text())["verdict"]["claims_changed"]
    # a verification that fails: MuJoCo against the independent integration at an impossible tolerance
    failed = _run(
        "run",
        "mrp-saturated",
        "--set",
        "t_final=50",
        "--set",
        "independent_tolerance=1e-15",
        "--out",
        str(tmp_path),
        "--no-rerun",
        "--no-figures",
    )
    assert failed.returncode == 1 and "[FAIL] MuJoCo agrees with the independent integration" in failed.stdout
    verdict = json.loads((tmp_path / "mrp-saturated" / "results.json").read_text())["verdict"]
    assert verdict["verifications_failed"] == ["MuJoCo agrees with the independent integration to 1e-15"]


def test_a_bug_is_an_internal_error_not_bad_input(tmp_path, monkeypatch, capsys):
    """Only the project's InputError exits 2: a ValueError from deep inside a study is a bug (exit 1)."""
    import dataclasses

    from eqv.lab.studies.registry import REGISTRY

    load_all()
    study = REGISTRY["mrp-tumble"]

    def broken(params, ctx):
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setitem(REGISTRY, "mrp-tumble", dataclasses.replace(study, run=broken))
    code = main(["run", "mrp-tumble", "--out", str(tmp_path), "--no-rerun", "--no-figures", "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 1
    assert "internal error: ValueError: operands could not be broadcast together" in err


def test_interruption_is_not_a_simulation_failure():
    from eqv.errors import EqvError, PartialRunError, RunInterrupted, SimulationError
    from eqv.lab.runner import describe_failure

    exc = RunInterrupted("stopped", None, 15)
    assert isinstance(exc, EqvError) and not isinstance(exc, (SimulationError, PartialRunError))
    assert describe_failure(exc)[1] == 128 + 15
    assert describe_failure(ValueError("x"))[1:] == (1, True)
    assert describe_failure(KeyError("x"))[1:] == (1, True)
