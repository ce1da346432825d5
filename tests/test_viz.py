"""viz: the Rerun sink read back from its .rrd, the sink factory's fallbacks, blueprints, figures.

The recordings are read back with rerun-sdk 0.47's ``rerun.chunk.RrdReader``: its chunk stream (via
:func:`viz.rerun_sink.read_rrd`), its ``LazyStore`` (``store()``, which needs the file's footer:
``schema()``) and its blueprint stores, and compared with the trajectory that
:func:`eqv.sim.simulate` returned for the same run.
Tolerances: Rerun stores translations and quaternions as float32, so poses are compared with
the float32-rounded trajectory exactly (``astype(float32)``); scalars are float64 and compared
exactly; ``sim_time`` is integer ns, compared with ``round(t * 1e9)`` exactly.
"""

from __future__ import annotations

import socket
import time

import mujoco
import numpy as np
import pytest
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from eqv.lab.studies import get
from eqv.sim import Trajectory, simulate
from eqv.system import System
from viz import figures, rerun_sink
from viz.blueprints import panel_entities, study_blueprint
from viz.rerun_sink import RerunSink, make_sink_factory, read_rrd


def _signals(t, q, v, tau, d):
    return {"E": float(d.energy.sum()), "Mdiag": np.diag(np.eye(len(v)) * (1 + t)), "R": np.outer(v, v)}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two runs of the two-link model and one of the rigid body in one study recording."""
    out = tmp_path_factory.mktemp("rec")
    factory, finish = make_sink_factory(out, "viz-test", mode="file")
    two = System("two_link")
    runs = {
        "eqv": simulate(
            two,
            lambda t, q, v: -0.5 * v + 0.2 * np.sin(t),
            t_final=1.0,
            record_every=3,
            signals=_signals,
            sinks=factory("eqv"),
        ),
        "xdot": simulate(two, lambda t, q, v: -0.2 * v, t_final=0.5, signals=_signals, sinks=factory("xdot")),
    }
    body = System("rigid_body")
    runs["body"] = simulate(body, None, t_final=2.0, record_every=7, signals=_signals, sinks=factory("body"))
    path = finish()
    return path, runs, {"eqv": two, "xdot": two, "body": body}


def test_file_written_with_footer(recorded):
    import rerun_bindings
    from rerun.chunk import RrdReader

    path, runs, _ = recorded
    assert path.name == "recording.rrd" and path.is_file()
    assert rerun_bindings.check_for_rrd_footer(str(path))
    reader = RrdReader(str(path))
    assert [(r.application_id, r.recording_id) for r in reader.recordings()] == [("eqv", "viz-test")]
    # the LazyStore of the footer's manifest: every body's pose and every signal, on sim_time
    schema = reader.store().schema()
    assert "sim_time" in [c.name for c in schema.index_columns()]
    static = {(c.entity_path, c.component): c.is_static for c in schema.component_columns()}
    for label, traj in runs.items():
        for body in traj.body_names:
            assert static[(f"/world/{label}/{body}", "Transform3D:translation")] is False
            assert static[(f"/world/{label}/{body}", "Transform3D:quaternion")] is False
        for name in traj.signals:
            assert static[(f"/plots/{label}/{name}", "Scalars:scalars")] is False
            assert static[(f"/plots/{label}/{name}", "SeriesLines:names")] is True


def test_poses_per_body_per_step(recorded):
    path, runs, _ = recorded
    data = read_rrd(path)
    for label, traj in runs.items():
        t_ns = np.round(traj.t * 1e9).astype(np.int64)
        for b, body in enumerate(traj.body_names):
            ent = data[f"/world/{label}/{body}"]
            order = np.argsort(ent["sim_time"], kind="stable")
            assert np.array_equal(ent["sim_time"][order], t_ns)
            tr = ent["Transform3D:translation"][order][:, 0]
            qu = ent["Transform3D:quaternion"][order][:, 0]
            assert np.array_equal(tr, traj.xpos[:, b].astype(np.float32).astype(float))
            assert np.array_equal(qu, traj.xquat[:, b][:, [1, 2, 3, 0]].astype(np.float32).astype(float))


def test_signals_equal_trajectory(recorded):
    path, runs, _ = recorded
    data = read_rrd(path)
    for label, traj in runs.items():
        for name, values in traj.signals.items():
            ent = data[f"/plots/{label}/{name}"]
            order = np.argsort(ent["sim_time"], kind="stable")
            got = ent["Scalars:scalars"][order]
            want = np.asarray(values, float).reshape(len(traj.t), -1)
            assert got.shape == want.shape, name
            assert np.array_equal(got, want), name
            assert np.array_equal(ent["sim_time"][order], np.round(traj.t * 1e9).astype(np.int64))
        names = data[f"/plots/{label}/R"]["static:SeriesLines:names"]
        assert list(names[0]) == ["R_11", "R_12", "R_21", "R_22"] if label != "body" else len(names[0]) == 36


def _geom_world_pose(data, label, body, geom):
    """World pose of a geom entity composed from the recording (last body pose, static geom offset)."""
    b = data[f"/world/{label}/{body}"]
    last = np.argmax(b["sim_time"])
    Rb = Rotation.from_quat(b["Transform3D:quaternion"][last, 0])
    pb = b["Transform3D:translation"][last, 0]
    g = data[f"/world/{label}/{body}/{geom}"]
    Rg = Rotation.from_quat(g["static:Transform3D:quaternion"][0, 0])
    pg = g["static:Transform3D:translation"][0, 0]
    return Rb * Rg, pb + Rb.apply(pg), g


@pytest.mark.parametrize("label", ["eqv", "body"])
def test_geoms_match_mujoco_geom_poses(recorded, label):
    """Composing body pose + geom offset + shape frame gives MuJoCo's own geom_xpos/geom_xmat
    at the last recorded state (float32 storage: 1e-5 m / 1e-5 rad)."""
    path, runs, systems = recorded
    data, traj, m = read_rrd(path), runs[label], systems[label].model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = traj["q"][-1], traj["v"][-1]
    mujoco.mj_forward(m, d)
    for g in range(m.ngeom):
        R, p, ent = _geom_world_pose(data, label, traj.body_names[m.geom_bodyid[g]], m.geom(g).name or f"geom{g}")
        xmat = d.geom_xmat[g].reshape(3, 3)
        assert np.allclose(R.as_matrix(), xmat, atol=1e-5)
        size = m.geom_size[g]
        color = np.round(m.geom_rgba[g] * 255).astype(np.uint32)
        packed = (color[0] << 24) | (color[1] << 16) | (color[2] << 8) | color[3]
        kind = m.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            start = p + R.apply(ent["static:Capsules3D:translations"][0, 0])
            assert np.allclose(start, d.geom_xpos[g] - xmat[:, 2] * size[1], atol=1e-5)  # capsule's -z end
            assert np.isclose(ent["static:Capsules3D:lengths"][0, 0], 2 * size[1], rtol=1e-6)
            assert np.isclose(ent["static:Capsules3D:radii"][0, 0], size[0], rtol=1e-6)
            assert ent["static:Capsules3D:colors"][0, 0] == packed
        else:
            assert np.allclose(p, d.geom_xpos[g], atol=1e-5)
            key = "Boxes3D" if kind == mujoco.mjtGeom.mjGEOM_BOX else "Ellipsoids3D"
            half = size if kind == mujoco.mjtGeom.mjGEOM_BOX else np.full(3, size[0])
            assert np.allclose(ent[f"static:{key}:half_sizes"][0, 0], half, rtol=1e-6)
            assert ent[f"static:{key}:colors"][0, 0] == packed


def test_label_reused_gets_suffix(tmp_path):
    sink = RerunSink(tmp_path / "r.rrd", study="dup")
    two = System("two_link")
    for _ in range(2):
        simulate(two, None, t_final=0.05, sinks=[sink], label="eqv")
    assert sink.labels == ["eqv", "eqv-2"] and sink.rows == {"eqv": 6, "eqv-2": 6}
    path = sink.finish()
    ents = set(read_rrd(path))
    assert {"/world/eqv-2/link2", "/plots/eqv-2/q", "/plots/eqv/tau"} <= ents
    with pytest.raises(RuntimeError, match="finished"):
        sink.open(None)


def test_log_trajectory_without_simulation(tmp_path):
    sink = RerunSink(tmp_path / "t.rrd", study="own")
    t = np.arange(5) * 0.1
    sink.log_trajectory("ode", {"t": t, "x": np.c_[t, -t], "meta": np.zeros(2)})
    data = read_rrd(sink.finish())
    assert np.array_equal(data["/plots/ode/x"]["Scalars:scalars"], np.c_[t, -t])
    assert "/plots/ode/meta" not in data
    with pytest.raises(ValueError, match="'t'"):
        RerunSink(tmp_path / "u.rrd", study="own").log_trajectory("x", {"x": t})


def test_spawn_without_display_falls_back(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    factory, finish = make_sink_factory(tmp_path, "s", mode="spawn")
    t0 = time.perf_counter()
    simulate(System("two_link"), None, t_final=0.05, sinks=factory("mujoco"))
    path = finish()
    assert time.perf_counter() - t0 < 5
    err = capsys.readouterr().err
    assert "no display" in err and err.count("\n") == 1
    assert path == tmp_path / "recording.rrd" and "/world/mujoco/link1" in read_rrd(path)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_without_server_falls_back(tmp_path, capsys):
    url = f"rerun+http://127.0.0.1:{_closed_port()}/relay"
    factory, finish = make_sink_factory(tmp_path, "c", mode="connect", url=url)
    t0 = time.perf_counter()
    simulate(System("two_link"), None, t_final=0.05, sinks=factory("mujoco"))
    path = finish()
    assert time.perf_counter() - t0 < 3  # connect_grpc itself would block 5 s
    assert "no viewer listening" in capsys.readouterr().err
    assert path.is_file()


def test_port_open_probe():
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        assert rerun_sink.port_open(f"rerun+http://127.0.0.1:{srv.getsockname()[1]}/relay")
        assert rerun_sink.port_open(f"rerun+http://127.0.0.1:{srv.getsockname()[1]}/proxy")  # 0.41's path
    assert not rerun_sink.port_open(f"rerun+http://127.0.0.1:{_closed_port()}/relay")
    assert rerun_sink.DEFAULT_URL == "rerun+http://127.0.0.1:9876/relay"
    with pytest.raises(ValueError, match="URL"):
        rerun_sink.port_open("not a url")


def test_factory_none_and_bad_input(tmp_path):
    factory, finish = make_sink_factory(tmp_path, "n", mode="none")
    assert factory("x") == [] and finish() is None
    assert not (tmp_path / "recording.rrd").exists()
    factory, finish = make_sink_factory(tmp_path, "n")
    assert finish() is None  # no run, no recording
    with pytest.raises(ValueError, match="mode"):
        make_sink_factory(tmp_path, "n", mode="browser")
    with pytest.raises(TypeError, match="path_or_mode"):
        RerunSink(3, study="n")
    with pytest.raises(ValueError, match="study"):
        RerunSink(tmp_path / "x.rrd", study="")


def test_view_messages(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert rerun_sink.view(tmp_path / "missing.rrd") == 2  # a missing input: exit 2, as everywhere
    assert "no recording" in capsys.readouterr().err
    f = tmp_path / "recording.rrd"
    f.write_bytes(b"")
    assert rerun_sink.view(tmp_path) == 1
    assert "no display" in capsys.readouterr().err


class _FakeViewer:
    """Stands in for ``rr.Viewer``: records the control calls :func:`viz.rerun_sink.view` makes."""

    calls: list = []
    fail: str | None = None  # "open" or "set_time": raise there as the gRPC client does

    @classmethod
    def spawn(cls, **kwargs):
        cls.calls.append(("spawn", kwargs))
        return cls()

    def open(self, url):
        self.calls.append(("open", url))
        if self.fail == "open":
            raise ConnectionError("gRPC error (Unimplemented)\n- metadata: {}")

    def set_time(self, timeline, **kwargs):
        self.calls.append(("set_time", timeline, kwargs))
        if self.fail == "set_time":
            raise RuntimeError("Expected a set_time_cursor response, got {}")


@pytest.mark.parametrize(
    "fail, held", [(None, False), (None, True), ("open", True), ("open", False), ("set_time", False)]
)
def test_view_opens_at_the_end_through_the_viewer_api(tmp_path, monkeypatch, capsys, fail, held):
    """With a display, ``eqv view`` starts (or finds) a viewer, opens the file and sets sim_time to
    "following" (0.47: no play state in the blueprint). A held port that does not answer gets a new
    viewer of its own (exit 0); a viewer started here that does not answer is an error (exit 1); a
    refused cursor leaves the file shown from t = 0 (exit 0); each with one line on stderr."""
    exe = tmp_path / "rerun"
    exe.write_text("")
    f = tmp_path / "run" / "recording.rrd"
    f.parent.mkdir()
    f.write_bytes(b"")
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setenv("RERUN_CLI_PATH", str(exe))
    monkeypatch.setattr(_FakeViewer, "calls", [])
    monkeypatch.setattr(_FakeViewer, "fail", fail)
    monkeypatch.setattr(rerun_sink.rr, "Viewer", _FakeViewer)
    started: list = []
    monkeypatch.setattr(rerun_sink.subprocess, "Popen", lambda args, **kw: started.append(args))
    probed: list = []
    monkeypatch.setattr(rerun_sink, "port_open", lambda url: probed.append(url) or held)
    rc = rerun_sink.view(f.parent, port=9877)
    assert probed == ["rerun+http://127.0.0.1:9877/relay"]
    spawn = ("spawn", {"port": 9877, "executable_path": str(exe), "detach_process": True, "hide_welcome_screen": True})
    following = ("set_time", "sim_time", {"play_state": "following"})
    err = capsys.readouterr().err
    if fail is None:
        assert rc == 0 and _FakeViewer.calls == [spawn, ("open", str(f.resolve())), following]
        assert started == [] and err == ""
    elif fail == "open" and held:
        assert rc == 0 and _FakeViewer.calls == [spawn, ("open", str(f.resolve()))]
        assert started == [[str(exe), "--new", str(f.resolve())]]
        assert err.count("\n") == 1 and "no Rerun viewer answers on port 9877 (gRPC error (Unimplemented))" in err
    elif fail == "open":
        assert rc == 1 and _FakeViewer.calls == [spawn, ("open", str(f.resolve()))] and started == []
        assert err.count("\n") == 1 and "did not start (gRPC error (Unimplemented))" in err
    else:
        assert rc == 0
        assert _FakeViewer.calls == [spawn, ("open", str(f.resolve())), following]
        assert started == [] and err.count("\n") == 1 and "from t = 0" in err


def test_blueprint_panels_follow_figures():
    sig = {"mujoco": ["q", "sigma", "omega", "u", "V", "eps"]}
    p = _figs("mrp-tumble")[0].panels
    assert panel_entities(p[0], sig) == ["/plots/mujoco/sigma"]
    assert panel_entities(p[3], sig) == ["/plots/mujoco/eps"]
    two = {"eqv": ["T", "Q"], "xdot": ["T", "Q"]}
    assert panel_entities(_figs("eqv-three-link-large")[0].panels[1], two) == ["/plots/eqv/T", "/plots/xdot/T"]
    two["study"] = ["xdot_T_x", "T_ratio"]  # the study's own trajectory entries: exact names only
    assert panel_entities(_figs("eqv-three-link-large")[0].panels[1], two) == ["/plots/eqv/T", "/plots/xdot/T"]
    assert panel_entities(p[0], {"study": ["ind_sigma"]}) == ["/plots/study/ind_sigma"]
    for figs in (_figs("mrp-tumble"), ()):
        bp = study_blueprint(figs, sig)
        assert bp is not None


def _figs(study: str):
    """The figure specs a registered study declares."""
    return get(study).figures


def _last_blueprint(reader):
    """The chunks of the blueprint store sent last (latest ``log_time``): each ``send_blueprint`` is
    a store of its own, and ``RrdReader.blueprints()`` does not list them in the order sent."""
    import pyarrow as pa

    stores = [reader.stream(store=bp).to_chunks() for bp in reader.blueprints()]
    assert len(stores) >= 2  # re-sent as runs and signals appeared

    def sent(chunks):
        return max(int(c.to_record_batch().column("log_time").cast(pa.int64()).to_numpy().max()) for c in chunks)

    return max(stores, key=sent)


def test_saved_blueprint_has_every_run_and_signal(recorded):
    """The last blueprint store in the file (sent by ``finish``): a 3D view per run at /world/<label>,
    one plot per signal (the test study has no figures), the time panel collapsed on sim_time."""
    from rerun.chunk import RrdReader

    path, runs, _ = recorded
    views, panel = [], {}
    for c in _last_blueprint(RrdReader(str(path))):
        rb = c.to_record_batch()
        cells = {n: rb.column(n).to_pylist()[-1] for n in rb.schema.names if ":" in n}
        if "ViewBlueprint:class_identifier" in cells:
            views.append(
                tuple(cells[f"ViewBlueprint:{k}"][0] for k in ("class_identifier", "display_name", "space_origin"))
            )
        if c.entity_path == "/time_panel":
            panel = cells
    assert sorted(v for v in views if v[0] == "3D") == sorted(("3D", f"3D {lab}", f"/world/{lab}") for lab in runs)
    names = {n for traj in runs.values() for n in traj.signals}
    assert sorted(v[1] for v in views if v[0] == "TimeSeries") == sorted(names)
    assert {v[2] for v in views if v[0] == "TimeSeries"} == {"/plots"}
    assert panel["TimePanelBlueprint:timeline"] == ["sim_time"]
    assert panel["TimePanelBlueprint:state"] == [rrb.components.PanelState.Collapsed.value]


# ----------------------------------------------------------------------------- figures
def _tumble_like(n: int = 400) -> dict[str, np.ndarray]:
    t = np.linspace(0, 300, n)
    sigma = np.c_[np.exp(-t / 15) * np.cos(0.09 * t), 0.3 * np.exp(-t / 75), -np.exp(-t / 15) * np.sin(0.13 * t)]
    omega = np.gradient(sigma, t, axis=0)
    return {
        "t": t,
        "sigma": sigma,
        "omega": omega,
        "u": -sigma - omega,
        "V": (sigma**2).sum(1),
        "Vdot": np.sin(t / 10),
        "eps": np.sqrt(sigma**2 + omega**2),
    }


def _tumble_runs(run: str = "mujoco") -> dict[str, Trajectory]:
    """The tumble-like signals as the one run ``run`` of a study."""
    return {run: Trajectory.of(run, **_tumble_like())}


@pytest.mark.skipif(not figures.available(), reason="matplotlib not installed")
def test_figures_pixel_size(tmp_path):
    from PIL import Image

    traj = _tumble_runs()
    paths, _ = figures.make_figures(_figs("mrp-tumble"), traj, tmp_path)
    assert paths == [tmp_path / "fig2_5.png"]
    paths += figures.make_figures(_figs("mrp-saturated"), traj, tmp_path)[0]
    assert paths[-1].name == "fig2_6.png"
    for p in paths:
        with Image.open(p) as im:
            assert im.size == figures.PIXELS == (1000, 750)
        assert p.stat().st_size < 500_000


@pytest.mark.skipif(not figures.available(), reason="matplotlib not installed")
def test_figures_missing_signals_skip_with_note(tmp_path):
    traj = _tumble_runs("vscmg")
    made, notes = figures.make_figures(_figs("vscmg-velocity"), traj, tmp_path, study="vscmg-velocity")
    assert made == [tmp_path / "fig4_4.png"]
    assert any("4.5 skipped" in n for n in notes) and any("4.4 panels without data" in n for n in notes)
    assert figures.make_figures((), traj, tmp_path) == ([], [])
    assert (
        figures.make_figures(_figs("mrp-tumble"), {"mujoco": Trajectory.of("mujoco", np.arange(3.0))}, tmp_path)[0]
        == []
    )
    with pytest.raises(TypeError, match="mapping"):
        figures.make_figures(_figs("mrp-tumble"), [1, 2], tmp_path)  # type: ignore[arg-type]


def test_series_of_runs():
    t = np.arange(4.0)
    bad = Trajectory.of("bad", t, T_x=t)
    bad.signals["T"] = np.zeros(3)  # not one row per time of its run
    runs = {
        "eqv": Trajectory.of("eqv", t, T=t**2),
        "xdot": Trajectory.of("xdot", t * 2, T=t),
        "bad": bad,
        "ind": Trajectory.of("ind", t, T=-t, energy_error_lu=t),
    }
    found = {r: (tt, v) for r, _, tt, v in figures.series(runs, ("*", "T"))}
    assert list(found) == ["eqv", "xdot", "scipy"]  # bad's T has no time of its length; T_x does not match
    assert np.array_equal(found["xdot"][0], t * 2) and np.array_equal(found["eqv"][0], t)  # each run's own time
    assert [r for r, _, _, _ in figures.series(runs, ("eqv", "energy_*"))] == []  # eqv records none
    assert [(r, k) for r, k, _, _ in figures.series(runs, ("ind", "energy_error_*"))] == [("lu", "energy_error_lu")]
    assert [r for r, _, _, _ in figures.series(runs, ("eqv", "T"))] == ["eqv"]
    assert figures.panel_series(_figs("eqv-three-link-large")[0].panels[1], runs) == [("eqv", "T"), ("xdot", "T")]
    with pytest.raises(ValueError, match="not a \\(run, signal\\) pair"):
        figures.Panel("T", ("eqv_T",), "T")  # type: ignore[arg-type]


def test_figures_unavailable_returns_empty(tmp_path, monkeypatch):
    monkeypatch.setattr(figures, "available", lambda: False)
    assert figures.make_figures(_figs("mrp-tumble"), _tumble_runs(), tmp_path) == ([], [])
    assert list(tmp_path.iterdir()) == []


def test_tendon_and_sites_match_mujoco(recorded):
    """The hand spring drawn from the recorded body poses ends at MuJoCo's site_xpos (float32: 1e-5 m)
    at every recorded step; the anchor site is logged once as a sphere of the site's size."""
    path, runs, systems = recorded
    data, traj, m = read_rrd(path), runs["eqv"], systems["eqv"].model
    ent = data["/world/eqv/_tendons/hand_spring"]
    order = np.argsort(ent["sim_time"], kind="stable")
    strips = ent["LineStrips3D:strips"][order][:, 0]
    assert strips.shape == (len(traj.t), 2, 3)
    d = mujoco.MjData(m)
    hand, anchor = m.site("hand").id, m.site("anchor").id
    for k in range(len(traj.t)):
        d.qpos[:] = traj["q"][k]
        mujoco.mj_kinematics(m, d)
        assert np.allclose(strips[k], d.site_xpos[[hand, anchor]], atol=1e-5)
    site = data["/world/eqv/world/anchor"]
    assert np.allclose(site["static:Ellipsoids3D:half_sizes"][0, 0], m.site_size[anchor][0])


def test_rotate_matches_scipy():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(50, 3))
    from viz.scene import rotate

    want = Rotation.from_quat(q[:, [1, 2, 3, 0]]).apply(v)
    assert np.allclose(rotate(q, v), want, atol=1e-14)


def test_component_names():
    assert rerun_sink.component_names("E", ()) == ["E"]
    assert rerun_sink.component_names("s", (3,)) == ["s_1", "s_2", "s_3"]
    assert rerun_sink.component_names("W", (2, 2)) == ["W_11", "W_12", "W_21", "W_22"]
    assert rerun_sink.component_names("W", (10, 10))[10] == "W_2,1"


def test_finish_logs_study_trajectory(tmp_path):
    """finish(trajectory) adds the signals no run logged under /plots/study; without runs it still
    writes a recording."""
    factory, finish = make_sink_factory(tmp_path / "a", "s")
    traj = simulate(System("two_link"), None, t_final=0.1, sinks=factory("mujoco"))
    eps = np.abs(traj["v"]).sum(1)
    path = finish(
        {"t": traj.t, "q": traj["q"], "mujoco_v": traj["v"], "eps": eps, "label": np.array(["x"] * len(traj.t))}
    )
    data = read_rrd(path)
    assert np.array_equal(data["/plots/study/eps"]["Scalars:scalars"][:, 0], eps)
    assert not {"/plots/study/q", "/plots/study/mujoco_v", "/plots/study/label"} & set(data)
    factory, finish = make_sink_factory(tmp_path / "b", "s")
    t = np.linspace(0, 1, 11)
    data = read_rrd(finish({"t": t, "x": t**2}))
    assert np.array_equal(data["/plots/study/x"]["sim_time"], np.round(t * 1e9).astype(np.int64))


def test_memory_mode_and_forced_label(tmp_path):
    sink = RerunSink("memory", study="mem", label="fixed")
    simulate(System("two_link"), None, t_final=0.05, sinks=[sink], label="ignored")
    sink.finish()
    f = tmp_path / "m.rrd"
    f.write_bytes(sink.memory_bytes())
    data = read_rrd(f)
    assert data["/world/fixed/link1"]["sim_time"].shape == (6,) and not any("ignored" in e for e in data)
    with pytest.raises(RuntimeError, match="memory"):
        RerunSink(tmp_path / "x.rrd", study="m").memory_bytes()


@pytest.mark.skipif(not figures.available(), reason="matplotlib not installed")
def test_figures_3d_and_snapshot_panels(tmp_path):
    from PIL import Image

    t = np.linspace(0, 10, 50)
    path3 = np.c_[np.cos(t), np.sin(t), t / 10]
    traj = {
        "mixed": Trajectory.of("mixed", t, sigma=path3, costate=path3 * 2, Phi=t, omega=path3, u=path3),
        "sigma": Trajectory.of("sigma", t, sigma=-path3),
    }
    out, _ = figures.make_figures(_figs("mrp-optimal"), traj, tmp_path)
    assert [p.name for p in out] == ["fig2_9.png", "fig2_10.png"]
    chain = np.stack([np.zeros((50, 2)), np.c_[np.cos(t), np.sin(t)], np.c_[np.cos(t) + 1, np.sin(t)]], axis=1)
    out, _ = figures.make_figures(_figs("two-link"), {"mujoco": Trajectory.of("mujoco", t, chain_xy=chain)}, tmp_path)
    assert [p.name for p in out] == ["fig3_3.png"]
    for p in tmp_path.iterdir():
        with Image.open(p) as im:
            assert im.size == figures.PIXELS


def test_sink_streams_an_ode_model_without_bodies():
    """An ODE model with no MuJoCo model (Euler's equations) streams its plots; no scene, no error."""
    from eqv.dynamics import EulerEquations
    from eqv.sim import simulate

    sink = RerunSink("memory", study="euler")
    model = EulerEquations(np.diag([1.0, 2.0, 3.0]), lambda w: -0.5 * w)
    tr = simulate(
        model,
        q0=np.zeros(0),
        y0=np.array([0.3, -0.2, 0.1]),
        dt=0.1,
        t_final=2.0,
        sinks=[sink],
        signals=lambda t, q, v, tau, y: {"T": model.kinetic(y)},
    )
    sink.finish()
    assert tr.complete and tr.xpos.shape == (21, 0, 3) and sink.rows[sink.labels[0]] == 21
