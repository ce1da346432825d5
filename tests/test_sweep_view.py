"""A sweep in Rerun: the live view's recording read back with Rerun's dataframe API equals the run table
(runs.parquet), and a selected run written by `eqv compare --recordings` (run again from the spec, its
trajectory not kept) has the signals of the single `eqv run --set` of its parameters. No viewer, no
display: file and memory sinks, and a served web viewer answered over HTTP."""

from __future__ import annotations

import json
import math
import shutil
import socket
import urllib.request
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from eqv.errors import InputError
from eqv.lab import sweep
from eqv.lab.cli import main
from eqv.lab.runner import run_study
from eqv.lab.sweep_rerun import live_view, select_runs, signal_arrays, swept_params
from viz import sweep_view

pytest.importorskip("datafusion")  # Rerun's dataframe API (rerun-sdk[catalog])

STUDY = "eqv-three-link-compare"
SPEC = sweep.SweepSpec(
    STUDY,
    fixed={"t_final": 2.0, "late_from": 1.0},
    random={"thetadot0_deg": "uniform(-120, 120)"},
    samples=5,
    seed=3,
)


def _frame(path: Path, index: str, contents: str) -> dict[str, list]:
    """A recording's rows on ``index`` as {column: values}, through Rerun's dataframe API."""
    store = RrdReader(str(path)).stream().collect()
    table = store.reader(index=index, contents=contents).to_arrow_table()
    return {n: table.column(n).to_pylist() for n in table.column_names if n != "log_time"}


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sv") / "sw"
    sweep.run(
        SPEC,
        d,
        workers=1,
        progress=False,
        keep_trajectories=True,
        echo=lambda *a: None,
        view=live_view(SPEC, d, "file", interval=0.0),  # a flush per chunk
    )
    return d


def test_the_live_view_holds_the_run_table(swept: Path) -> None:
    rows = pq.read_table(swept / "runs.parquet").to_pylist()
    entry = RrdReader(str(swept / "sweep.rrd")).recordings()
    assert [(e.application_id, e.recording_id) for e in entry] == [(f"eqv-sweep-live:{STUDY}", "sw")]
    df = _frame(swept / "sweep.rrd", "finished", "/sweep/**")
    assert df["finished"] == list(range(1, len(rows) + 1))
    ids = [int(v[0]) for v in df["/sweep/run_id:Scalars:scalars"]]
    assert sorted(ids) == [r["run_id"] for r in rows]
    by_id = {r["run_id"]: r for r in rows}
    groups = sweep_view.law_metrics([k for k, v in rows[0].items() if isinstance(v, float)])
    assert set(groups["s_per_decade_final"]) == {"eqv", "xdot"}
    compared = 0
    for name, laws in groups.items():
        for law, col in laws.items():
            got = df[f"/sweep/metrics/{law}/{name}:Scalars:scalars"]
            for i, v in zip(ids, got):
                want = by_id[i][col]
                assert v[0] == want or (want is None and math.isnan(v[0])), (col, i)
                compared += 1
    assert compared >= 20 * len(rows)
    theta = df["/sweep/params/thetadot0_deg:Scalars:scalars"]
    assert [by_id[i]["p.thetadot0_deg"] for i in ids] == theta
    status = df["/sweep/status:Scalars:scalars"]
    assert status[-1] == [float(len(rows)), 0.0, 0.0]
    claim = next(k for k in rows[0] if k.startswith("c."))
    counts = df[f"/sweep/claims/{sweep_view.entity_part(claim[2:])}:Scalars:scalars"][-1]
    assert counts == [float(sum(r[claim] == s for r in rows)) for s in sweep_view.CLAIM_STATUSES]
    pts = df["/sweep/scatter/thetadot0_deg\\[0\\]/eqv:Points2D:positions"]  # 2D y is down: -metric
    want = np.array([[by_id[i]["p.thetadot0_deg"][0], -by_id[i]["m.eqv.decades_per_s_overall"]] for i in ids])
    assert np.allclose(np.array([p[0] for p in pts]), want, rtol=1e-6)  # Rerun stores positions as float32
    # the last blueprint sent (latest log_time): its 2D bounds, stretched to the data, hold every point
    rd = RrdReader(str(swept / "sweep.rrd"))
    sent = []
    for store in rd.blueprints():
        views = [c.to_record_batch() for c in rd.stream(store=store).to_chunks()]
        views = [rb for rb in views if "VisualBounds2D:range" in rb.schema.names]
        if views:
            t = max(rb.column("log_time").cast(pa.int64())[0].as_py() for rb in views)
            sent.append((t, [rb.column("VisualBounds2D:range")[0][0].as_py() for rb in views]))
    bounds = max(sent, key=lambda x: x[0])[1]
    assert len(bounds) == 3  # one view per component of the swept thetadot0_deg
    for j in range(3):
        for law in ("eqv", "xdot"):
            p = np.array([v[0] for v in df[f"/sweep/scatter/thetadot0_deg\\[{j}\\]/{law}:Points2D:positions"]])
            assert any(
                b["x_range"][0] <= p[:, 0].min()
                and p[:, 0].max() <= b["x_range"][1]
                and b["y_range"][0] <= p[:, 1].min()
                and p[:, 1].max() <= b["y_range"][1]
                for b in bounds
            ), (j, law)
    hist = _frame(swept / "sweep.rrd", "finished", "/sweep/dist/xdot")["/sweep/dist/xdot:BarChart:values"]
    assert sum(hist[-1][0]["buffer"]) == len(rows)  # the last histogram counts every run


def test_an_unknown_view_metric_is_said_once(capsys) -> None:
    view = sweep_view.open_live_view("memory", study="demo", name="t", params=["p.K"], metric="nope", interval=0.0)
    for i in range(3):
        view.add([{"run_id": i, "status": "ok", "p.K": float(i), "m.x": 1.0}])
    err = capsys.readouterr().err
    assert err.count("--view-metric nope is not a metric of the sweep; metrics: x") == 1
    assert view.finished == 3  # the rows are logged all the same
    view.shutdown()


def test_rows_are_logged_at_most_once_per_interval() -> None:
    now = [0.0]
    view = sweep_view.open_live_view(
        "memory", study="demo", name="t", params=["p.K"], interval=1.0, clock=lambda: now[0]
    )
    for i in range(10):
        view.add([{"run_id": i, "status": "ok", "p.K": float(i), "m.a.x": 1.0 + i, "m.b.x": 2.0 * i}])
    assert view.flushes == 1 and view.finished == 1  # the first row at once, the rest buffered
    now[0] = 1.5
    view.add([{"run_id": 10, "status": "error", "p.K": 10.0}])
    assert view.flushes == 2 and view.finished == 11
    view.close()
    assert view.flushes == 2  # nothing was left to log
    view.shutdown()


def test_selected_runs_as_recordings_equal_their_single_runs(swept: Path, tmp_path: Path) -> None:
    rows = pq.read_table(swept / "runs.parquet").to_pylist()
    chosen = select_runs(rows, metric="s_per_decade_final")
    worst_xdot = max(rows, key=lambda r: r["m.xdot.s_per_decade_final"])["run_id"]
    median = sorted(rows, key=lambda r: r["m.xdot.s_per_decade_final"])[2]["run_id"]
    assert any(r["run_id"] == worst_xdot and "worst xdot" in why for r, why in chosen)
    assert any(r["run_id"] == median and "median xdot" in why for r, why in chosen)
    d = tmp_path / "sw"
    shutil.copytree(swept, d)
    shutil.rmtree(d / "trajectories" / f"run_id={worst_xdot}")  # not kept: run again from the spec
    assert main(["compare", str(d), "--recordings", "--metric", "s_per_decade_final"]) == 0
    rec = d / "recordings" / f"run-{worst_xdot}.rrd"
    entry = RrdReader(str(rec)).recordings()
    assert [(e.application_id, e.recording_id) for e in entry] == [(f"eqv-sweep:{STUDY}", str(worst_xdot))]
    ours = _frame(rec, "sim_time", f"/plots/run-{worst_xdot}/**")
    # the same run alone, as COMPARE.md's command gives it: `eqv run STUDY --set ...`
    sets = [f"{k}={json.dumps(v)}" for k, v in json.loads(rows[worst_xdot]["overrides"]).items()]
    run_study(STUDY, tmp_path / "single", overrides=sets, rerun="file", progress=False, figures=False)
    single = _frame(tmp_path / "single" / STUDY / "recording.rrd", "sim_time", "/plots/**")
    assert ours["sim_time"] == single["sim_time"] and len(ours["sim_time"]) == 401
    compared = 0
    for law in ("eqv", "xdot"):
        for name in ("T", "effort", "theta", "thetadot", "Q", "eta"):
            a = ours[f"/plots/run-{worst_xdot}/{law}_{name}:Scalars:scalars"]
            b = single[f"/plots/{law}/{name}:Scalars:scalars"]
            assert a == b, (law, name)  # bit for bit: the same run
            compared += 1
    assert compared == 12
    # a kept run: its trajectory (the sweep's batched run) in the recording, overlaid in compare.rrd
    kept = next(r["run_id"] for r, _ in select_runs(rows, metric="s_per_decade_final") if r["run_id"] != worst_xdot)
    table = pq.read_table(swept / "trajectories" / f"run_id={kept}" / "part.parquet")
    t, sig = signal_arrays({k: table.column(k).to_numpy() for k in table.column_names})
    both = _frame(d / "recordings" / "compare.rrd", "sim_time", "/plots/**")
    got = np.array([v if v is not None else [np.nan] for v in both[f"/plots/run-{kept}/xdot_T:Scalars:scalars"]])
    assert np.array_equal(got[:, 0], sig["xdot_T"])
    assert f"/plots/run-{worst_xdot}/xdot_T:Scalars:scalars" in both
    assert RrdReader(str(d / "recordings" / "compare.rrd")).recordings()[0].recording_id == "compare"
    # another selection replaces the files of the first (eqv view DIR opens every one)
    assert main(["compare", str(d), "--recordings", "--runs", str(kept)]) == 0
    assert sorted(p.name for p in (d / "recordings").glob("*.rrd")) == ["compare.rrd", f"run-{kept}.rrd"]


def test_swept_params_and_input_errors(swept: Path) -> None:
    assert swept_params(SPEC) == ["p.thetadot0_deg"]
    rows = pq.read_table(swept / "runs.parquet").to_pylist()
    with pytest.raises(InputError, match="no such run"):
        select_runs(rows, run_ids=[99])
    with pytest.raises(InputError, match="not a metric of the sweep"):
        select_runs(rows, metric="nope")
    assert [r["run_id"] for r, _ in select_runs(rows, run_ids=[3, 1, 3])] == [3, 1]
    assert main(["compare", str(swept), "--recordings", "--runs", "x"]) == 2
    assert main(["sweep", STUDY, "--out", str(swept.parent / "z"), "--view-metric", "T"]) == 2


def test_an_error_run_is_refused_with_its_command(swept: Path, tmp_path: Path, capsys) -> None:
    d = tmp_path / "sw"
    shutil.copytree(swept, d)
    table = pq.read_table(d / "runs.parquet")
    status = table.column("status").to_pylist()
    status[1] = "error"
    pq.write_table(table.set_column(table.column_names.index("status"), "status", pa.array(status)), d / "runs.parquet")
    assert main(["compare", str(d), "--recordings", "--runs", "1"]) == 2
    assert f"run it alone with `eqv run {STUDY} --set" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_prints_a_web_viewer_address_that_answers(tmp_path: Path) -> None:
    said: list[str] = []
    web, grpc = _free_port(), _free_port()
    view = sweep_view.open_live_view(
        "serve",
        study="demo",
        name="served",
        path=tmp_path / "sweep.rrd",
        bind="127.0.0.1",
        grpc_port=grpc,
        web_port=web,
        echo=said.append,
        params=["p.K"],
        interval=0.0,
    )
    try:
        view.add([{"run_id": 0, "status": "ok", "p.K": 1.0, "m.x": 2.0}])
        view.close()  # a served view stays open
        address = next(s for s in said if "web viewer at" in s).split(" at ", 1)[1]
        assert address.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}")
        with urllib.request.urlopen(address, timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read().lower()
        with socket.create_connection(("127.0.0.1", grpc), timeout=5):
            pass  # the relay listens
    finally:
        view.shutdown()
    df = _frame(tmp_path / "sweep.rrd", "finished", "/sweep/metrics/**")
    assert df["/sweep/metrics/all/x:Scalars:scalars"] == [[2.0]]


def test_a_table_column_of_vectors_and_scalars() -> None:
    rows = [{"a": [1.0, 2.0]}, {"a": None}, {"a": 3}, {"b": 1}, {"a": ["x", "y", "z"]}]
    vals = sweep_view.column_values(rows, "a")
    assert vals is not None and vals.shape == (5, 2) and np.isnan(vals[4]).all()
    assert np.array_equal(vals[0], [1.0, 2.0]) and np.isnan(vals[1]).all() and vals[2, 0] == 3.0
    assert sweep_view.column_values(rows, "c") is None
    groups = sweep_view.law_metrics(["run_id", "m.eqv.T", "m.xdot.T", "m.eqv.only", "m.ratio", "p.K"])
    assert groups == {
        "T": {"eqv": "m.eqv.T", "xdot": "m.xdot.T"},
        "eqv.only": {"all": "m.eqv.only"},
        "ratio": {"all": "m.ratio"},
    }


def test_eqv_view_of_a_sweep_folder(swept: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from eqv.lab.sweep_rerun import recording_paths

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "sweep.json").write_text((swept / "sweep.json").read_text())
    assert main(["view", str(bare)]) == 2  # a sweep folder without recordings: what to run first
    assert "eqv compare" in capsys.readouterr().err
    assert recording_paths(swept)[0] == swept / "sweep.rrd"
    assert main(["view", str(swept)]) == 1  # no display: one line, no viewer started
    assert "no display" in capsys.readouterr().err
    assert main(["compare", str(swept), "--view"]) == 2  # --view goes with --recordings


def test_pick_the_worst_and_the_median_of_one_law(swept: Path) -> None:
    rows = pq.read_table(swept / "runs.parquet").to_pylist()
    col = "m.xdot.s_per_decade_final"
    order = sorted(rows, key=lambda r: r[col])
    chosen = select_runs(rows, metric="xdot.s_per_decade_final", picks=["worst", "median"])
    assert [(r["run_id"], why.split(" ")[0]) for r, why in chosen] == [
        (order[2]["run_id"], "median"),
        (order[-1]["run_id"], "worst"),
    ]
    higher = select_runs(rows, metric="xdot.s_per_decade_final", picks=["worst"], better="higher")
    assert [r["run_id"] for r, _ in higher] == [order[0]["run_id"]]
    with pytest.raises(InputError, match="--pick"):
        select_runs(rows, picks=["typical"])


def test_eqv_sweep_serve_keeps_the_web_viewer_up_until_ctrl_c(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    web, grpc = _free_port(), _free_port()
    out = tmp_path / "served"
    args = ["sweep", "mrp-tumble", "--grid", "K=[5.0,7.0]", "--set", "t_final=6.0", "--out", str(out)]
    args += ["--workers", "1", "--no-progress", "--serve", "--bind", "127.0.0.1"]
    args += ["--web-port", str(web), "--grpc-port", str(grpc)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "eqv.lab.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        lines: list[str] = []
        t0 = time.time()
        while not any("stays up until Ctrl-C" in x for x in lines):
            line = proc.stdout.readline() if proc.stdout else ""
            assert line or proc.poll() is None, (lines, proc.stderr.read() if proc.stderr else "")
            lines.append(line)
            assert time.time() - t0 < 240, lines
        address = next(x for x in lines if "web viewer at" in x).split(" at ", 1)[1].strip()
        with urllib.request.urlopen(address, timeout=10) as page:
            assert page.status == 200
        assert any("2 runs (2 ok" in x for x in lines)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    from viz.rerun_sink import _has_footer

    assert _has_footer(out / "sweep.rrd")  # closed on Ctrl-C
    df = _frame(out / "sweep.rrd", "finished", "/sweep/run_id")
    assert sorted(v[0] for v in df["/sweep/run_id:Scalars:scalars"]) == [0.0, 1.0]


def test_a_resumed_sweep_logs_the_earlier_runs_first(swept: Path, tmp_path: Path) -> None:
    d = tmp_path / "sw"
    shutil.copytree(swept, d)
    (d / "sweep.rrd").unlink()
    (d / "runs.parquet").unlink()
    (d / "parts" / sorted(p.name for p in (d / "parts").glob("part-*.parquet"))[-1]).unlink()  # a chunk lost
    table = sweep.run(
        SPEC, d, workers=1, progress=False, resume=True, echo=lambda *a: None, view=live_view(SPEC, d, "file")
    )
    df = _frame(d / "sweep.rrd", "finished", "/sweep/run_id")
    assert sorted(int(v[0]) for v in df["/sweep/run_id:Scalars:scalars"]) == table.column("run_id").to_pylist()
    assert table.num_rows == 5
