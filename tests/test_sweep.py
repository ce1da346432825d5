"""Sweeps: parameter spaces, rows equal to single runs, part files, resume after SIGINT, a Dask cluster
that loses a worker, and bad input as one-line errors."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from eqv.errors import InputError
from eqv.lab import sweep, sweep_table
from eqv.lab.runner import run_study

CLI = [sys.executable, "-m", "eqv.lab.cli"]


def test_expand_grid_random_rows_and_validation(tmp_path):
    spec = sweep.SweepSpec(
        "mrp-tumble",
        fixed={"t_final": 20.0},
        grid={"K": [5.0, 7.11]},
        random={"sigma0": "mrp_uniform", "inertia": "inertia(50, 150)"},
        samples=3,
        seed=4,
    )
    runs = sweep.expand(spec)
    assert len(runs) == 6 and [r["run_id"] for r in runs] == list(range(6))
    for r in runs:
        p = r["params"]
        assert p["t_final"] == 20.0 and p["K"] in (5.0, 7.11)
        assert np.linalg.norm(p["sigma0"]) <= 1.0
        J = np.sort(p["inertia"])
        assert 50 <= J[0] and J[2] <= 150 and J[0] + J[1] >= J[2]
    assert sweep.expand(spec) == runs  # seeded: the same draws again
    assert len({json.dumps(r["params"]["sigma0"]) for r in runs}) == 6
    full = sweep.expand(sweep.SweepSpec("eqv-rigid-body", random={"inertia": "inertia(2, 9)"}, samples=5))
    for r in full:
        I = np.array(r["params"]["inertia"])
        lam = np.linalg.eigvalsh(I)
        assert np.allclose(I, I.T) and lam[0] > 0 and lam[0] + lam[1] >= lam[2] - 1e-12
    rows = tmp_path / "rows.csv"
    rows.write_text("K,t_final\n5.0,20.0\n6.0,30.0\n")
    assert [r["params"]["K"] for r in sweep.expand(sweep.SweepSpec("mrp-tumble", rows=sweep.read_rows(rows)))] == [
        5.0,
        6.0,
    ]
    for bad, match in [
        (dict(grid={"nope": [1]}), "has no parameter 'nope'"),
        (dict(grid={"K": []}), "non-empty JSON list"),
        (dict(grid={"K": ["a"]}), "expected a value like"),
        (dict(random={"K": "gauss(1, 2)"}), "not a distribution"),
        (dict(random={"K": "uniform(2, 1)"}), "a < b"),
        (dict(random={"K": "mrp_uniform"}), "shape"),
        (dict(random={"K": "uniform(0, 1)"}, samples=0), "--samples"),
    ]:
        with pytest.raises(InputError, match=match):
            sweep.expand(sweep.SweepSpec("mrp-tumble", **bad))


def _metrics(res: dict) -> dict:
    out: dict = {}
    sweep_table.flatten(res["metrics"], "m", out)
    return out


def test_rows_equal_single_runs(tmp_path):
    """Each row of the issue's grid sweep (K x t_final = 300, 400 s) equals the metrics of the single
    `eqv run` with the same values (1e-9)."""
    spec = sweep.SweepSpec("mrp-tumble", grid={"K": [5.0, 7.11, 9.0], "t_final": [300.0, 400.0]})
    table = sweep.run(spec, tmp_path / "sw", workers=2, progress=False, echo=lambda *a: None)
    rows = table.to_pylist()
    assert [r["run_id"] for r in rows] == list(range(6)) and all(r["status"] != "error" for r in rows)
    for r in rows[::2]:  # three of the six alone
        d = tmp_path / f"single{r['run_id']}"
        run_study(
            "mrp-tumble",
            d,
            overrides=[f"K={r['p.K']}", f"t_final={r['p.t_final']}"],
            rerun="none",
            progress=False,
            figures=False,
            echo=lambda *a: None,
        )
        single = _metrics(json.loads((d / "mrp-tumble" / "results.json").read_text()))
        for k, v in single.items():
            w = r.get(k)
            if isinstance(v, float) and "runtime" not in k:
                assert w == pytest.approx(v, rel=1e-9, abs=1e-300) or (math.isnan(v) and w is None), k
    assert (tmp_path / "sw" / "runs.parquet").exists()
    meta = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert meta["spec"]["grid"]["K"] == [5.0, 7.11, 9.0] and meta["environment"]["versions"]["mujoco"]
    with pytest.raises(InputError, match="already holds a sweep"):
        sweep.run(spec, tmp_path / "sw", workers=1, progress=False)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the blown-up run's signals overflow before it is failed
def test_batched_study_rows_equal_single_runs_and_a_blow_up_is_one_error_row(tmp_path, monkeypatch):
    """A study with a batched run function (eqv-three-link-compare) runs a chunk's runs in one batch:
    each row equals the single `eqv run` (1e-9 relative, or 1e-12 absolute for the round-off measures
    such as max_T_eta_err_rel ~5e-14: a batched run equals the run alone to 1e-12, not bit for bit),
    and a run that blows up is an error row while the runs of its batch finish."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    rates = [[93.0, -110.0, -73.0], [40.0, 10.0, -20.0], [1e5, -1e5, 1e5], [-60.0, 80.0, 5.0]]
    spec = sweep.SweepSpec(
        "eqv-three-link-compare",
        fixed={"t_final": 2.0, "late_from": 1.0},
        rows=[{"thetadot0_deg": r} for r in rates],
    )
    rows = sweep.run(spec, tmp_path / "sw", workers=1, progress=False, echo=lambda *a: None).to_pylist()
    assert [r["status"] for r in rows] == ["ok", "ok", "error", "ok"]
    assert "non-finite" in rows[2]["error"] or "cannot be continued" in rows[2]["error"]
    from eqv.lab.compare import compare

    text = compare(tmp_path / "sw").read_text()  # COMPARE.md: statuses, share tables, the run to look at
    assert "Runs: 3 ok, 0 with a failed verification, 1 errors." in text
    assert "| EQV kinetic energy T0 exp(-2 P^eta t) (3.86) to 1e-6 at dt (RK4) | 100.0% |" in text
    assert "| claim | reproduced | not reproduced | not evaluable |" in text
    assert "| 2 | error |" in text and "eqv run eqv-three-link-compare --set" in text
    for r in (rows[0], rows[3]):
        d = tmp_path / f"single{r['run_id']}"
        sets = [f"thetadot0_deg={json.dumps(rates[r['run_id']])}", "t_final=2.0", "late_from=1.0"]
        run_study("eqv-three-link-compare", d, overrides=sets, rerun="none", progress=False, figures=False)
        single = _metrics(json.loads((d / "eqv-three-link-compare" / "results.json").read_text()))
        assert single
        for k, v in single.items():
            if isinstance(v, float) and "runtime" not in k:
                assert r.get(k) == pytest.approx(v, rel=1e-9, abs=1e-12), k


@pytest.mark.parametrize("study", ["mrp-tumble", "mrp-saturated"])
def test_batched_mrp_rows_equal_single_runs(tmp_path, study):
    """Chapter 2's studies batch their runs over the initial state (the shadow switches and saturation
    kinks fall at different steps in each run): every row equals the single run to 1e-9 relative, or
    1e-12 absolute for metrics that are themselves differences of trajectories (MuJoCo against the
    independent integration, ~1e-11): a batched run equals the run alone to 1e-12, not bit for bit."""
    states = [
        ([0.6, -0.4, 0.2], [0.7, 0.2, -0.15]),
        ([0.1, 0.5, -0.3], [-0.4, 0.3, 0.6]),
        ([0.0, 0.0, 0.9], [0.2, 0.0, 0.0]),
    ]
    spec = sweep.SweepSpec(study, fixed={"t_final": 40.0}, rows=[{"sigma0": s0, "omega0": w0} for s0, w0 in states])
    rows = sweep.run(spec, tmp_path / "sw", workers=1, progress=False, echo=lambda *a: None).to_pylist()
    assert [r["status"] for r in rows] == ["ok"] * 3
    for r, (s0, w0) in zip(rows, states):
        d = tmp_path / f"single{r['run_id']}"
        sets = [f"sigma0={json.dumps(s0)}", f"omega0={json.dumps(w0)}", "t_final=40.0"]
        run_study(study, d, overrides=sets, rerun="none", progress=False, figures=False, echo=lambda *a: None)
        single = _metrics(json.loads((d / study / "results.json").read_text()))
        for k, v in single.items():
            if isinstance(v, float) and "runtime" not in k:
                assert r.get(k) == pytest.approx(v, rel=1e-9, abs=1e-12) or (math.isnan(v) and r.get(k) is None), k


def test_an_error_is_a_row_not_the_end(tmp_path, monkeypatch):
    spec = sweep.SweepSpec("eqv-rigid-body", grid={"P_x": [2.0, -1.0]}, fixed={"t_final": 4.0, "late_from": 2.0})
    table = sweep.run(spec, tmp_path, workers=1, progress=False, keep_trajectories=True)
    rows = table.to_pylist()
    assert [r["status"] for r in rows] == ["ok", "error"] and "gain" in rows[1]["error"]
    traj = pq.read_table(tmp_path / "trajectories" / "run_id=0" / "part.parquet")
    assert "t" in traj.column_names and "eqv_T" in traj.column_names


def _sweep_cmd(out: Path, *extra: str) -> list[str]:
    return [
        *CLI,
        "sweep",
        "mrp-tumble",
        "--out",
        str(out),
        "--grid",
        f"K={json.dumps(list(np.linspace(4, 9, 40).round(3)))}",
        "--set",
        "t_final=8.0",
        "--no-progress",
        *extra,
    ]


@pytest.mark.parametrize("workers", [1, 2])
def test_sigint_then_resume_loses_and_duplicates_nothing(tmp_path, workers):
    """The first SIGINT stops the running runs at their next step (in worker processes too: the signal is
    forwarded); an interrupted run is left for --resume, never kept as an error row, and --resume gives
    every row once."""
    out = tmp_path / "sw"
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(
        json.dumps(
            {
                "study": "mrp-tumble",
                "grid": {"K": list(np.linspace(4, 9, 40).round(3))},
                "fixed": {"t_final": 8.0},
                "chunk": 1,
            }
        )
    )
    proc = subprocess.Popen(
        [*CLI, "sweep", "--spec", str(spec_file), "--out", str(out), "--workers", str(workers), "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    t0 = time.time()
    while len(list((out / "parts").glob("part-*.parquet"))) < 5 and time.time() - t0 < 120:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    kept = sweep.read_table(out).column("run_id").to_pylist()
    assert 5 <= len(kept) < 40 and len(set(kept)) == len(kept)
    assert not (out / "runs.parquet").exists()
    again = subprocess.run(
        [*CLI, "sweep", "--spec", str(spec_file), "--out", str(out), "--resume", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr
    assert f"resuming: {len(kept)} of 40 runs already done" in again.stdout
    table = pq.read_table(out / "runs.parquet")
    assert table.column("run_id").to_pylist() == list(range(40))
    assert set(table.column("status").to_pylist()) == {"ok"}  # no interrupted run kept as a row


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_cluster_losing_a_worker_loses_no_runs(tmp_path):
    pytest.importorskip("distributed")
    port = _free_port()
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    sched = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-dashboard",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    addr = f"tcp://127.0.0.1:{port}"
    workers = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_worker",
                addr,
                "--nthreads",
                "1",
                "--nworkers",
                "1",
                "--no-nanny",
                "--no-dashboard",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        for _ in range(2)
    ]
    try:
        from distributed import Client

        t0 = time.time()
        while True:
            try:
                with Client(addr, timeout="2s") as c:
                    if len(c.scheduler_info()["workers"]) == 2:
                        break
            except OSError:
                pass
            assert time.time() - t0 < 60, "the Dask cluster did not start"
            time.sleep(0.2)
        out = tmp_path / "sw"
        spec = tmp_path / "spec.json"
        spec.write_text(
            json.dumps(
                {
                    "study": "mrp-tumble",
                    "grid": {"K": list(np.linspace(4, 9, 64).round(4))},
                    "fixed": {"t_final": 6.0},
                    "chunk": 1,
                }
            )
        )
        proc = subprocess.Popen(
            [*CLI, "sweep", "--spec", str(spec), "--out", str(out), "--scheduler", addr, "--no-progress", "--record"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        t0 = time.time()
        while len(list((out / "parts").glob("part-*.parquet"))) < 10 and time.time() - t0 < 120:
            time.sleep(0.05)
        workers[0].kill()  # a worker lost mid-sweep
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr
        rows = pq.read_table(out / "runs.parquet").to_pylist()
        assert [r["run_id"] for r in rows] == list(range(64))
        assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows if r["status"] != "ok"][:3]
        # the live view, logged by this process as the cluster's results came in, holds every run once
        from rerun.chunk import RrdReader

        ids = [
            int(v[0])
            for c in RrdReader(str(out / "sweep.rrd")).stream().to_chunks()
            if c.entity_path == "/sweep/run_id" and "finished" in c.to_record_batch().schema.names
            for v in c.to_record_batch().column("Scalars:scalars").to_pylist()
        ]
        assert sorted(ids) == list(range(64))
    finally:
        for p in [*workers, sched]:
            p.kill()
            p.wait()


def test_cli_errors_are_one_line(tmp_path):
    for args, match in [
        (["sweep", "mrp-tumble", "--out", str(tmp_path / "a"), "--grid", "nokey=[1]"], "has no parameter 'nokey'"),
        (["sweep", "mrp-tumble", "--out", str(tmp_path / "b"), "--grid", "K=5"], "non-empty JSON list"),
        (["sweep", "mrp-tumble", "--out", str(tmp_path / "c"), "--random", "K=beta(1,2)"], "not a distribution"),
        (["sweep", "--spec", "no-such-sweep", "--out", str(tmp_path / "d")], "no shipped sweep"),
        (["sweep", "--spec", "vscmg-vs-cmg-random", "--out", str(tmp_path / "e"), "--grid", "K=[1,2]"], "--spec"),
        (["sweep", "--spec", "vscmg-alpha0-pyramid", "--out", str(tmp_path / "f"), "--set", "alpha0=0.1"], "alpha0"),
        (["compare", str(tmp_path)], "holds no sweep results"),
    ]:
        r = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and match in r.stderr and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)


def test_a_row_has_a_column_per_check_kind_and_an_exceeded_limit_is_ok():
    from eqv.lab.studies.registry import Check, StudyResult, claim, limit
    from eqv.sim import Trajectory

    res = StudyResult(
        {"x": 1.0},
        {},
        [
            Check("identity", True, "1e-15"),
            claim("tumbles", False, "0", ref="Fig 2.5", expected="not reproduced", why="a reason"),
            limit("wheel speeds within the limit", False, "SATURATION"),
        ],
        {"run": Trajectory.of("run", [0.0, 1.0])},
    )
    row = sweep_table.row_of({"run_id": 0, "seed": 0, "params": {"K": 1.0}})
    sweep_table.finish_row(row, res, 0, None)
    assert row["v.identity"] == "passed" and row["c.tumbles"] == "not reproduced"
    assert row["l.wheel speeds within the limit"] == "exceeded" and row["status"] == "ok"
    assert row["m.x"] == 1.0 and row["failed_checks"] == [] and row["claims_changed"] == []


SHIPPED_SPECS = sorted(
    p for p in (Path(__file__).parent.parent / "sweeps").glob("*.json") if not p.name.endswith(".rows.json")
)


@pytest.mark.parametrize("path", SHIPPED_SPECS, ids=[p.stem for p in SHIPPED_SPECS])
def test_every_shipped_spec_expands_to_runs_the_study_accepts(path):
    """Each spec in sweeps/ reads, names a registered study and expands to runs whose every value the
    schema and the study's requirements accept (nothing runs): a spec edited into an invalid one fails here."""
    spec = sweep.SweepSpec.from_file(path)
    runs = sweep.expand(spec)
    assert len(runs) == sweep.count_runs(spec) >= 1
    assert all(set(r) >= {"run_id", "params"} for r in runs)


def test_a_shipped_spec_with_an_unknown_key_is_refused(tmp_path):
    doc = json.loads((Path(__file__).parent.parent / "sweeps" / "vscmg-tracking-reference.json").read_text())
    doc["grid"]["ref_amplitudes"] = doc["grid"].pop("ref_amplitude")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="ref_amplitudes"):
        sweep.expand(sweep.SweepSpec.from_file(bad))


def test_set_and_seed_apply_on_top_of_a_spec(tmp_path):
    """--set and --seed with --spec change the runs (they were once accepted and ignored)."""
    out = tmp_path / "sw"
    args = ["sweep", "--spec", "saturated-tumbles-vs-rate", "--out", str(out), "--workers", "1"]
    r = subprocess.run(
        [*CLI, *args, "--set", "t_final=5", "--set", "record_every=5"], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    rows = sweep.read_table(out).to_pylist()
    assert rows and all(row["p.t_final"] == 5.0 and row["p.record_every"] == 5 for row in rows)
    draws = []
    for seed in ("0", "3"):
        d = tmp_path / f"seed{seed}"
        extra = ["--samples", "1", "--seed", seed, "--set", "t_final=1.0", "--set", "ideal=false", "--workers", "1"]
        r = subprocess.run(
            [*CLI, "sweep", "--spec", "vscmg-vs-cmg-random", "--out", str(d), *extra],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        (row,) = sweep.read_table(d).to_pylist()
        assert row["p.ideal"] is False
        draws.append(row["p.sigma0"])
    assert draws[0] != draws[1]


def test_batched_vscmg_rows_equal_single_runs(tmp_path):
    """vscmg-velocity batches its VSCMG and CMG MuJoCo runs over the initial state (run_batch): every row
    is the single `eqv run --set` bit for bit (metrics, and each check's status), with and without the
    velocity-level model."""
    from eqv.lab.studies import get
    from eqv.lab.studies.registry import CHECK_KINDS

    assert get("vscmg-velocity").run_batch is not None  # the rows below come from it
    states = [
        ([0.414, 0.3, 0.2], [0.01, 0.05, -0.01], True),
        ([-0.2, 0.5, 0.1], [0.02, -0.03, 0.01], False),
        ([0.7, -0.1, 0.2], [0.05, 0.0, -0.05], False),
    ]
    rows_in = [{"sigma0": s0, "omega0": w0, "ideal": ideal} for s0, w0, ideal in states]
    spec = sweep.SweepSpec("vscmg-velocity", fixed={"t_final": 30.0}, rows=rows_in)
    rows = sweep.run(spec, tmp_path / "sw", workers=1, progress=False, echo=lambda *a: None).to_pylist()
    assert [r["status"] for r in rows] == ["ok"] * 3
    for r, (s0, w0, ideal) in zip(rows, states):
        d = tmp_path / f"single{r['run_id']}"
        sets = [f"sigma0={json.dumps(s0)}", f"omega0={json.dumps(w0)}", "t_final=30.0", f"ideal={json.dumps(ideal)}"]
        run_study(
            "vscmg-velocity", d, overrides=sets, rerun="none", progress=False, figures=False, echo=lambda *a: None
        )
        res = json.loads((d / "vscmg-velocity" / "results.json").read_text())
        single = _metrics(res)
        assert single and all(r.get(k) == v for k, v in single.items()), [k for k, v in single.items() if r.get(k) != v]
        assert all(r[f"{CHECK_KINDS[c['kind']]}.{c['name']}"] == c["status"] for c in res["checks"])
        assert ("m.ideal.final_sigma_norm" in r and r["m.ideal.final_sigma_norm"] is not None) == ideal


def test_chapter4_batch_over_a_law_constant_runs_each_law_once(monkeypatch):
    """A Chapter IV batch whose sets differ in the CMG's alpha0 (4.93) and repeat an initial state: the
    VSCMG law, which alpha0 does not enter, is run once per distinct initial state on MuJoCo and in the
    velocity-level model, the CMG law once per (alpha0, state), and every set's result equals its study's
    run alone bit for bit."""
    from eqv.lab.studies import chapter4_batch, get, vscmg_velocity
    from eqv.lab.studies.registry import Context

    made: list[int] = []
    ideal: list[int] = []
    plain, plain_ideal = chapter4_batch.run_mujoco_batch, vscmg_velocity.run_velocity_level

    def counted(plant, law, q0, v0, **kw):  # type: ignore[no-untyped-def]
        made.append(len(q0))
        return plain(plant, law, q0, v0, **kw)

    def counted_ideal(*a, **kw):  # type: ignore[no-untyped-def]
        ideal.append(1)
        return plain_ideal(*a, **kw)

    monkeypatch.setattr(chapter4_batch, "run_mujoco_batch", counted)
    monkeypatch.setattr(vscmg_velocity, "run_velocity_level", counted_ideal)
    study = get("vscmg-velocity")
    assert "alpha0" in study.batch_over
    base = {**study.params, "t_final": 8.0, "ideal": True}
    sets = [
        {**base, "alpha0": 0.01},
        {**base, "alpha0": 0.1},
        {**base, "alpha0": 0.1, "omega0": [0.02, -0.03, 0.01]},
        {**base, "alpha0": 0.01},
    ]
    assert len({study.batch_key(q) for q in sets}) == 1
    rows = study.run_batch(sets, Context(progress=False))
    # vel: its two initial states in one batch; cmg at 0.01: one run (sets 0 and 3 share it); at 0.1: two states
    assert sorted(made) == [1, 2, 2] and len(ideal) == 2
    for q, row in zip(sets, rows):
        alone = study.run(q, Context(progress=False))
        assert not isinstance(row, Exception)
        flat_row, flat_alone = {}, {}  # type: ignore[var-annotated]
        sweep_table.flatten(row.metrics, "m", flat_row)
        sweep_table.flatten(alone.metrics, "m", flat_alone)
        assert flat_row and json.dumps(flat_row, sort_keys=True) == json.dumps(flat_alone, sort_keys=True)
        assert [c.status for c in row.checks] == [c.status for c in alone.checks]
    assert rows[1].metrics != rows[0].metrics  # alpha0 changes the CMG run


@pytest.mark.parametrize(
    ("study", "fixed", "states"),
    [
        (
            "vscmg-acceleration",
            {"t_final": 22.0},
            [([0.414, 0.3, 0.2], [0.01, 0.05, -0.01]), ([-0.2, 0.5, 0.1], [0.0, 0.02, 0.0])],
        ),
        ("vscmg-null-3", {"t_final": 6.0}, [([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), ([0.1, 0.0, -0.1], [0.0, 0.0, 0.0])]),
    ],
)
def test_batched_chapter4_rows_equal_single_runs(tmp_path, study, fixed, states):
    """The other Chapter IV studies batch their own MuJoCo runs over the initial state too (chapter4_batch),
    and take another scenario's run (null-3's null-2) at its registered parameters: every row is the single
    `eqv run --set` bit for bit (metrics and check statuses). A set the study's input check refuses is that
    row's error alone."""
    from eqv.lab.studies import get
    from eqv.lab.studies.registry import CHECK_KINDS

    assert get(study).run_batch is not None
    rows_in = [{"sigma0": s0, "omega0": w0} for s0, w0 in states]
    if study == "vscmg-null-3":
        rows_in.append({"sigma0": [0.0, 0.0, 0.0], "omega0": [0.0, 0.0, 0.0], "a_RW": 2})
    spec = sweep.SweepSpec(study, fixed=fixed, rows=rows_in)
    rows = sweep.run(spec, tmp_path / "sw", workers=1, progress=False, echo=lambda *a: None).to_pylist()
    assert [r["status"] for r in rows[: len(states)]] == ["ok"] * len(states)
    if study == "vscmg-null-3":
        assert rows[-1]["status"] == "error" and "a_RW must be 0 or 1" in rows[-1]["error"]
    for r, (s0, w0) in zip(rows, states):
        d = tmp_path / f"single{r['run_id']}"
        sets = [f"sigma0={json.dumps(s0)}", f"omega0={json.dumps(w0)}"] + [f"{k}={v}" for k, v in fixed.items()]
        run_study(study, d, overrides=sets, rerun="none", progress=False, figures=False, echo=lambda *a: None)
        res = json.loads((d / study / "results.json").read_text())
        single = _metrics(res)
        assert single and all(r.get(k) == v for k, v in single.items()), [k for k, v in single.items() if r.get(k) != v]
        assert all(r[f"{CHECK_KINDS[c['kind']]}.{c['name']}"] == c["status"] for c in res["checks"])
