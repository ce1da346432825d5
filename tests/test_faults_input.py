"""Fault injection into what a user hands the lab (issue 26, classes 2 and 4).

Class 2, everything sized before it starts: a run whose recording would not fit in memory, a run of
1e302 steps, a sweep of 1e7 or 1e8 runs and an ``eqv check`` of 1e7 states are refused up front (exit 2)
with the estimate and how to lower it; a run that would record too few samples for its metrics is
refused; a long sweep expansion answers the first SIGINT (exit 130 at once, nothing written).

Class 4, one validated schema (:mod:`eqv.lab.schema`): malformed sweep spec fields, duplicate keys,
NaN, keys both fixed and swept, a corrupt or missing manifest, unbounded distributions, bad counts and
tolerances are refused naming the file or option and the field, before anything is written; an
inertia given as the 3x3 matrix ``eqv list`` documents is accepted (and checked).

Every case drives the CLI (``main()`` in process, or a subprocess where the old behaviour hung) and
asserts the exit code, that the one-line message names the field, and that nothing was written.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eqv.errors import InputError
from eqv.lab.cli import main

CLI = [sys.executable, "-m", "eqv.lab.cli"]
QUIET = ["--no-rerun", "--no-figures", "--no-progress"]


def _main(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """``eqv ARGS`` in this process: (exit code, stderr)."""
    code = main(list(args))
    return code, capsys.readouterr().err


def _one_line(err: str, *words: str) -> None:
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


# ============================================================================ class 2: sized before it starts
def test_a_run_too_large_for_memory_is_refused_before_anything_is_allocated(tmp_path, capsys):
    code, err = _main(capsys, "run", "mrp-tumble", "--set", "t_final=1e12", "--out", str(tmp_path), *QUIET)
    assert code == 2
    _one_line(err, "recording would need at least", "GB", "t_final = 1e+12", "dt = 0.01", "record_every")
    assert not (tmp_path / "mrp-tumble").exists()
    from eqv.sim import simulate, simulate_batch
    from eqv.system import System

    s = System("two_link")
    for call in (
        lambda: simulate(s, None, t_final=1e12, dt=0.01),
        lambda: simulate_batch(s, None, n=4, t_final=1e10, dt=0.01, record_every=10),
    ):
        with pytest.raises(InputError, match="memory budget"):
            call()


def test_the_memory_budget_is_capped_by_the_memory_available(monkeypatch):
    from eqv.sim import records

    monkeypatch.setattr(records, "available_memory", lambda: 200 * 1024**2)  # 200 MiB free
    records.check_recording("r", 1000, 1000, 2 * 1024**3)  # 1 MB: no look at the memory
    with pytest.raises(InputError, match="half the 0.21 GB of memory available"):
        records.check_recording("r", 1_000_000, 120, 2 * 1024**3)  # 120 MB > 100 MiB, < 2 GiB


def test_a_run_of_absurdly_many_steps_names_dt_t_final_and_the_step_count(tmp_path, capsys):
    code, err = _main(capsys, "run", "mrp-tumble", "--set", "dt=1e-300", "--out", str(tmp_path), *QUIET)
    assert code == 2
    _one_line(err, "dt = 1e-300", "t_final = 300", "3e+302 steps")
    code, err = _main(
        capsys, "run", "mrp-tumble", "--set", "t_final=1e9", "--set", "record_every=1000000", "--out", str(tmp_path)
    )
    assert code == 2
    _one_line(err, "t_final = 1e+09", "dt = 0.01", "1e+11 steps", "raise dt or lower t_final")


@pytest.mark.parametrize("every", ["1e8", "100000000"])
def test_a_run_recording_too_few_samples_for_its_metrics_is_refused(tmp_path, capsys, every):
    code, err = _main(capsys, "run", "mrp-tumble", "--set", f"record_every={every}", "--out", str(tmp_path), *QUIET)
    assert code == 2
    _one_line(err, "record_every = 100000000 records 2 samples", "at least 10", "lower record_every")
    assert not (tmp_path / "mrp-tumble").exists()


@pytest.mark.parametrize("rtol", ["-1", "0"])
def test_a_non_positive_rtol_is_an_input_error_naming_rtol(tmp_path, capsys, rtol):
    code, err = _main(capsys, "run", "three-link-eigen", "--set", f"rtol={rtol}", "--out", str(tmp_path), *QUIET)
    assert code == 2
    _one_line(err, "--set rtol", "(0, 1)")
    assert "atol" not in err
    from eqv import dynamics as dy
    from eqv.sim import simulate
    from eqv.system import System

    eq = dy.EQVModel(System("two_link", coords="theta"))
    with pytest.raises(InputError, match="rtol must be a positive number"):
        simulate(eq, t_final=1.0, dt=0.1, method="DOP853", rtol=float(rtol))


def test_huge_grids_and_sample_counts_are_refused_at_once(tmp_path):
    spec = tmp_path / "big.json"
    grid = {"K": list(range(1000)), "P": [[1.0, 1.0, 1.0]] * 100, "u_max": [1.0] * 100}
    spec.write_text(json.dumps({"study": "mrp-saturated", "grid": grid}))
    for args, words in (
        (["--spec", str(spec)], ["10,000,000 runs", "1000 K x 100 P x 100 u_max", "1,000,000"]),
        (["mrp-tumble", "--random", "K=uniform(1,2)", "--samples", "100000000"], ["100,000,000 runs", "--samples"]),
    ):
        t0 = time.time()
        r = _cli("sweep", *args, "--out", str(tmp_path / "out"), "--no-progress", timeout=60)
        assert r.returncode == 2 and time.time() - t0 < 30, r.stderr
        _one_line(r.stderr, *words)
        assert not (tmp_path / "out").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_first_sigint_ends_a_long_sweep_expansion_at_once(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*CLI, "sweep", "mrp-tumble", "--random", "K=uniform(1,2)", "--samples", "1000000", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    ticks = os.sysconf("SC_CLK_TCK")
    t0 = time.time()
    while time.time() - t0 < 120:  # the imports take ~2 s of CPU; the expansion of 1e6 runs 40 s or more
        fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        if (int(fields[11]) + int(fields[12])) / ticks > 5.0:
            break
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.05)
    sent = time.time()
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError("the first SIGINT did not end the sweep's expansion") from None
    assert proc.returncode == 130 and time.time() - sent < 5, err
    _one_line(err, "interrupted by SIGINT while expanding the sweep's runs", "of 1,000,000", "nothing was run")
    assert not out.exists()


def test_check_states_are_capped_and_a_long_check_shows_progress(capsys):
    r = _cli("check", "two_link", "--states", "10000000", timeout=60)
    assert r.returncode == 2
    _one_line(r.stderr, "--states", "100,000", "10000000")
    from eqv.lab import check
    from eqv.models import load

    check.check_model(load("two_link"), states=check.PROGRESS_FROM, progress=True, traj_time=0.01)
    assert f"{check.PROGRESS_FROM}/{check.PROGRESS_FROM}" in capsys.readouterr().err


# ============================================================================ class 4: one validated schema
BASE = {"study": "mrp-tumble", "fixed": {"t_final": 2.0}}


@pytest.mark.parametrize(
    "fields, words",
    [
        ({"grid": [["K", [1, 2]]]}, ["grid: expected an object {KEY: [values]}"]),
        ({"random": {"K": "uniform(1, 2)"}, "samples": 2.7}, ["samples: expected a positive integer, got 2.7"]),
        ({"grid": {"K": [1, 2]}, "chunk": -1}, ["chunk: expected a non-negative integer", "-1"]),
        ({"grid": {"t_final": [1.0, 2.0]}}, ["grid.t_final", "also set by fixed.t_final", "either fixed or swept"]),
        ({"grid": {"K": [1, 2]}, "random": {"K": "uniform(1, 2)"}}, ["random.K", "also set by grid.K"]),
        ({"fixed": [["K", 1]], "grid": {"K": [1]}}, ["fixed: expected an object {KEY: value}"]),
        ({"seed": "x"}, ["seed: expected a non-negative integer", '"x"']),
        ({"grid": {"K": [1, "a"]}}, ["grid.K[1]: expected a value like 7.11 (a finite number)", '"a"']),
        ({"grid": {"dt": [0.01, -0.01]}}, ["grid.dt[1]: must be positive, got -0.01"]),
        ({"random": {"K": "uniform(0, inf)"}}, ["random.K", "must be finite numbers"]),
        ({"random": {"K": "uniform(-1e308, 1e308)"}}, ["random.K", "b - a to be a finite number"]),
        ({"random": {"dt": "uniform(-1, 1)"}, "samples": 4}, ["random.dt (run 0)", "must be positive"]),
        ({"random": {"K": 5}}, ["random.K: expected a distribution"]),
        ({"rows": {"K": 1}}, ["rows: expected a list of objects"]),
    ],
)
def test_malformed_spec_fields_are_refused_naming_the_file_and_the_field(tmp_path, capsys, fields, words):
    spec = tmp_path / "spec.json"
    doc = {**BASE, **fields}
    if "fixed" in fields and not isinstance(fields["fixed"], dict):
        doc["fixed"] = fields["fixed"]
    spec.write_text(json.dumps(doc))
    code, err = _main(capsys, "sweep", "--spec", str(spec), "--out", str(tmp_path / "out"), "--workers", "1")
    assert code == 2
    _one_line(err, f"sweep spec {str(spec)!r}", *words)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "text, words",
    [
        ('{"study": "mrp-tumble", "grid": {"K": [1, 2]}, "grid": {"K": [3]}}', ["the key 'grid' appears twice"]),
        ('{"study": "mrp-tumble", "grid": {"K": [1, 2], "K": [3]}}', ["the key 'K' appears twice"]),
        ('{"study": "mrp-tumble", "grid": {"K": [1, NaN]}}', ["NaN is not a number JSON allows"]),
        ('{"study": "mrp-tumble", "grid": {"K": [1, Infinity]}}', ["Infinity is not a number JSON allows"]),
    ],
)
def test_duplicate_keys_nan_and_bad_json_in_a_spec_are_refused(tmp_path, capsys, text, words):
    spec = tmp_path / "spec.json"
    spec.write_text(text)
    code, err = _main(capsys, "sweep", "--spec", str(spec), "--out", str(tmp_path / "out"))
    assert code == 2
    _one_line(err, f"sweep spec {str(spec)!r}", *words)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args, words",
    [
        (["--grid", "K=[1,2]", "--set", "K=3"], ["--grid K: 'K' is also set by --set K"]),
        (["--grid", "K=[1,2]", "--grid", "K=[3]"], ["--grid K is given twice"]),
        (["--random", "K=uniform(0,inf)", "--samples", "2"], ["--random K", "finite"]),
        (["--grid", "K=[1]", "--workers", "0"], ["--workers must be a positive integer", "got 0"]),
        (["--grid", "K=[1]", "--workers", "-1"], ["--workers must be a positive integer", "got -1"]),
        (["--random", "K=uniform(1,2)", "--samples", "0"], ["--samples: expected a positive integer, got 0"]),
        (["--grid", "record_every=[100000000]"], ["record_every = 100000000 records 2 samples"]),
    ],
)
def test_bad_sweep_options_are_refused_before_anything_is_written(tmp_path, capsys, args, words):
    code, err = _main(capsys, "sweep", "mrp-tumble", *args, "--set", "t_final=2", "--out", str(tmp_path / "out"))
    assert code == 2
    _one_line(err, *words)
    assert not (tmp_path / "out").exists()


def test_a_sweep_directory_is_recognised_by_its_manifest(tmp_path, capsys):
    corrupt = tmp_path / "corrupt"
    (corrupt / "parts").mkdir(parents=True)
    (corrupt / "sweep.json").write_text('{"spec": ')
    code, err = _main(capsys, "sweep", "mrp-tumble", "--grid", "K=[1]", "--resume", "--out", str(corrupt))
    assert code == 2
    _one_line(err, repr(str(corrupt / "sweep.json")), "is not valid JSON")
    (corrupt / "sweep.json").write_text('["not", "a", "manifest"]')
    code, err = _main(capsys, "sweep", "mrp-tumble", "--grid", "K=[1]", "--resume", "--out", str(corrupt))
    assert code == 2
    _one_line(err, repr(str(corrupt / "sweep.json")), "'spec'")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "runs.parquet").write_bytes(b"a table of another sweep")
    code, err = _main(capsys, "sweep", "mrp-tumble", "--grid", "K=[1]", "--set", "t_final=2", "--out", str(foreign))
    assert code == 2
    _one_line(err, "holds runs.parquet but no sweep.json")
    assert (foreign / "runs.parquet").read_bytes() == b"a table of another sweep"
    assert sorted(p.name for p in foreign.iterdir()) == ["runs.parquet"]


@pytest.mark.parametrize("workers", ["0", "-1"])
def test_run_refuses_a_worker_count_below_one(tmp_path, capsys, workers):
    code, err = _main(capsys, "run", "mrp-tumble", "--set", "t_final=2", "--workers", workers, "--out", str(tmp_path))
    assert code == 2
    _one_line(err, "--workers must be a positive integer", f"got {workers}")
    assert not (tmp_path / "mrp-tumble").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_check_refuses_a_tolerance_that_is_not_a_finite_non_negative_number(capsys, value):
    code, err = _main(capsys, "check", "two_link", "--tol-energy", value)
    assert code == 2
    _one_line(err, "--tol-energy must be a non-negative finite number", value)


def test_an_inertia_matrix_is_accepted_where_eqv_list_documents_it(tmp_path, capsys):
    assert main(["list", "mrp-tumble"]) == 0
    assert "or the full 3x3 matrix" in capsys.readouterr().out
    matrix = "inertia=[[140,0,0],[0,100,0],[0,0,80]]"
    results = []
    for name, inertia in (("matrix", matrix), ("moments", "inertia=[140,100,80]")):
        d = tmp_path / name
        # too short for the decay claims (exit 1): only the metrics are compared
        code, err = _main(capsys, "run", "mrp-tumble", "--set", inertia, "--set", "t_final=2", "--out", str(d), *QUIET)
        assert code in (0, 1) and "error" not in err, err
        doc = json.loads((d / "mrp-tumble" / "results.json").read_text())
        assert doc["status"] == "complete"
        results.append(doc["metrics"])
    assert results[0] == results[1]  # the diagonal matrix is the same body as its principal moments
    from eqv.lab import schema
    from eqv.lab.studies import get

    p = schema.parse_overrides(get("mrp-tumble"), [matrix])
    assert p["inertia"] == [[140.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 80.0]]
    # a 3-moment inertia for a study whose default is a matrix becomes the diagonal matrix
    assert (
        schema.parse_overrides(get("eqv-rigid-body"), ["inertia=[5,4,3]"])["inertia"] == np.diag([5.0, 4, 3]).tolist()
    )
    for bad, words in (
        ("[[140,0,0],[0,100,1],[0,0,80]]", ["--set inertia must be symmetric"]),
        ("[[140,0,0],[0,100,0],[0,0,-80]]", ["--set inertia must be positive definite"]),
        ("[[140,0],[0,100]]", ["--set inertia: expected 3 principal moments or a 3x3 matrix", "(2, 2)"]),
        ("[140,-100,80]", ["--set inertia: the principal moments must be positive"]),
    ):
        code, err = _main(capsys, "run", "mrp-tumble", "--set", f"inertia={bad}", "--out", str(tmp_path / "x"))
        assert code == 2
        _one_line(err, *words)
    # the study that classifies readings of Table 3.5's inertia still takes every reading, definite or not
    from eqv.lab import sweep

    spec = sweep.SweepSpec.from_file(Path(__file__).resolve().parents[1] / "sweeps" / "table35-readings.json")
    assert len(sweep.expand(spec)) == 180
