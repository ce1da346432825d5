"""Sweeps in Rerun: a live view of a sweep as its runs finish, and selected runs side by side.

The live view is one recording (application id ``eqv-sweep-live:<study>``, recording id the sweep
folder's name) logged by the process that collects the runs' rows (so it works the same with local
workers and with Dask workers on other machines). Timeline ``finished``: the number of runs finished
when a run's row was logged (1, 2, ...)::

    /sweep/run_id                   Scalars: the run's id
    /sweep/params/<p>               Scalars: a swept numeric parameter (one series per component)
    /sweep/metrics/<law>/<metric>   Scalars (points): every numeric metric of the run (``m.`` columns)
    /sweep/status                   Scalars: runs ok / failed / error so far
    /sweep/claims/<claim>           Scalars: runs with each claim status so far
    /sweep/scatter/<p>/<law>        Points2D: (parameter, -metric) of the view metric, one point per run
                                    (Rerun's 2D y axis points down: the larger metric is higher)
    /sweep/dist/<law>               BarChart: histogram of the view metric over the runs so far

Rows are buffered and logged at most once per ``interval`` seconds (one ``send_columns`` per entity),
so a long sweep pays per flush, not per run.

A *law* is the first part of a metric's name when at least two such parts share the rest
(``m.eqv.max_effort`` and ``m.xdot.max_effort``: laws ``eqv`` and ``xdot``); a study without such
metrics has the one law ``all``.
"""

from __future__ import annotations

import math
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from viz.rerun_sink import (
    DEFAULT_URL,
    component_names,
    has_display,
    port_open,
    time_column,
    viewer_executable,
)
from viz.scene import entity_part

TIMELINE = "finished"
LIVE_MODES = ("file", "memory", "spawn", "connect", "serve")
STATUSES = ("ok", "failed", "error")
CLAIM_STATUSES = ("reproduced", "not reproduced", "not evaluable")
ALL_LAWS = "all"
_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75))


def live_application_id(study: str) -> str:
    """The application id of a sweep's live view (its own blueprint: scatter, distributions, counts)."""
    return f"eqv-sweep-live:{study}"


def runs_application_id(study: str) -> str:
    """The application id of a sweep's run recordings: every run of one study shares one blueprint."""
    return f"eqv-sweep:{study}"


def law_metrics(columns: Sequence[str]) -> dict[str, dict[str, str]]:
    """Metric name -> {law: column} for the ``m.`` columns (see the module docstring).

    ``m.<law>.<name>`` columns whose ``<name>`` two or more laws share are grouped by law; every other
    metric column is its own metric with the one law ``all``.
    """
    by_rest: dict[str, dict[str, str]] = {}
    for c in columns:
        if not c.startswith("m."):
            continue
        head, dot, rest = c[2:].partition(".")
        if dot:
            by_rest.setdefault(rest, {})[head] = c
    out: dict[str, dict[str, str]] = {}
    grouped = {col for laws in by_rest.values() if len(laws) >= 2 for col in laws.values()}
    for c in columns:
        if not c.startswith("m."):
            continue
        if c in grouped:
            head, _, rest = c[2:].partition(".")
            out.setdefault(rest, {})[head] = c
        else:
            out.setdefault(c[2:], {})[ALL_LAWS] = c
    return out


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return math.nan
    return float(v)


def column_values(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray | None:
    """A column of rows as an (n, k) float array (NaN where a row has no number); None if no row has one.

    A list value (a vector parameter) gives k components; a scalar k = 1.
    """
    width = 0
    for r in rows:
        v = r.get(key)
        if isinstance(v, (list, tuple)) and v and all(isinstance(x, (int, float, type(None))) for x in v):
            width = max(width, len(v))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            width = max(width, 1)
    if width == 0:
        return None
    out = np.full((len(rows), width), math.nan)
    for i, r in enumerate(rows):
        v = r.get(key)
        if isinstance(v, (list, tuple)):
            vals = [_number(x) for x in v][:width]
            out[i, : len(vals)] = vals
        else:
            out[i, 0] = _number(v)
    return out


@dataclass
class _Bounds:
    lo: np.ndarray
    hi: np.ndarray


class SweepView:
    """The live view of one sweep: ``add(rows)`` as runs finish, ``close()`` at the end.

    Parameters
    ----------
    rec : rerun.RecordingStream
        The recording, its sinks set (see :func:`open_live_view`).
    params : sequence of str
        The swept parameters' columns (``p.K``): the scatter's x axes.
    metric : str, optional
        The view metric (a key of :func:`law_metrics`): scatter and distributions; default the first
        metric two laws share, else the first metric.
    interval : float
        Seconds between two flushes (rows are buffered in between); 0 logs every ``add``.
    clock : callable
        Monotonic seconds (tests).
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        *,
        params: Sequence[str] = (),
        metric: str | None = None,
        interval: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not interval >= 0:
            raise ValueError(f"interval must be >= 0 s, got {interval}")
        self.rec, self.params, self.metric = rec, list(params), metric
        self.interval, self._clock = float(interval), clock
        self._pending: list[Mapping[str, Any]] = []
        self.keep_open = False  # close() leaves the recording open (served, or in memory)
        self._warned = False
        self.memory: Any = None  # the memory sink of a "memory" view
        self._last = -math.inf
        self.finished = 0
        self.flushes = 0
        self._columns: list[str] = []  # numeric metric columns seen, in order
        self._styled: set[str] = set()
        self._status = dict.fromkeys(STATUSES, 0)
        self._claims: dict[str, dict[str, int]] = {}
        self._values: dict[str, list[float]] = {}  # law -> view metric values so far
        self._components: dict[str, int] = {}  # param -> components seen
        self._bounds: dict[str, _Bounds] = {}  # scatter entity root -> data bounds
        self._shown: tuple[Any, ...] | None = None  # what the last blueprint showed
        self._sent_bounds: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {}

    # ------------------------------------------------------------------ rows in
    def add(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """Buffer finished runs' rows; log them when ``interval`` s passed since the last flush."""
        self._pending.extend(rows)
        if self._pending and self._clock() - self._last >= self.interval:
            self.flush()

    def flush(self) -> None:
        """Log the buffered rows (one ``send_columns`` per entity) and update the blueprint."""
        if not self._pending:
            return
        rows, self._pending = self._pending, []
        self._last = self._clock()
        self.flushes += 1
        first = self.finished + 1
        self.finished += len(rows)
        seq = np.arange(first, self.finished + 1)
        self._scalars("/sweep/run_id", seq, np.array([[float(r["run_id"])] for r in rows]), ["run_id"])
        for p in self.params:
            vals = column_values(rows, p)
            if vals is not None:
                self._components[p] = max(self._components.get(p, 0), vals.shape[1])
                self._scalars(f"/sweep/params/{entity_part(p[2:])}", seq, vals, component_names(p[2:], vals.shape[1:]))
        for r in rows:
            self._columns += [k for k, v in r.items() if k.startswith("m.") and k not in self._columns and _is_num(v)]
        groups = law_metrics(self._columns)
        for name, laws in groups.items():
            for law, col in laws.items():
                vals = column_values(rows, col)
                if vals is not None:
                    ent = f"/sweep/metrics/{entity_part(law)}/{entity_part(name)}"
                    self._scalars(ent, seq, vals[:, :1], [f"{law} {name}" if law != ALL_LAWS else name], points=True)
        self._log_counts(rows, seq)
        metric = self._view_metric(groups)
        if metric is not None:
            for law, col in groups[metric].items():
                y = column_values(rows, col)
                if y is not None:
                    self._values.setdefault(law, []).extend(float(v) for v in y[:, 0] if math.isfinite(v))
            self._log_scatter(rows, seq, groups[metric])
            self._log_distributions(groups[metric])
        self._send_blueprint(groups)

    def close(self) -> None:
        """Log what is buffered; then close the recording (its file gets its footer), unless
        :attr:`keep_open` (a served or in-memory view: :meth:`shutdown` closes it)."""
        self.flush()
        self.rec.flush()
        if not self.keep_open:
            self.shutdown()

    def shutdown(self) -> None:
        """Close the recording: the file gets its footer, a served viewer's relay stops."""
        self.rec.disconnect()

    # ------------------------------------------------------------------ pieces
    def _scalars(self, ent: str, seq: np.ndarray, vals: np.ndarray, names: list[str], points: bool = False) -> None:
        if ent not in self._styled:
            style = (
                rr.SeriesPoints(names=names, marker_sizes=[2.0] * len(names)) if points else rr.SeriesLines(names=names)
            )
            self.rec.log(ent, style, static=True)
            self._styled.add(ent)
        self.rec.send_columns(
            ent, indexes=[rr.TimeColumn(TIMELINE, sequence=seq)], columns=rr.Scalars.columns(scalars=vals)
        )

    def _log_counts(self, rows: Sequence[Mapping[str, Any]], seq: np.ndarray) -> None:
        """Cumulative counts of run statuses and of each claim's statuses, one row per run."""
        status = np.zeros((len(rows), len(STATUSES)))
        claims: dict[str, np.ndarray] = {}
        for i, r in enumerate(rows):
            s = r.get("status")
            if s in self._status:
                self._status[s] += 1
            status[i] = [self._status[k] for k in STATUSES]
            for k, v in r.items():
                if k.startswith("c.") and v in CLAIM_STATUSES:
                    counts = self._claims.setdefault(k[2:], dict.fromkeys(CLAIM_STATUSES, 0))
                    counts[v] += 1
            for name, counts in self._claims.items():
                claims.setdefault(name, np.full((len(rows), len(CLAIM_STATUSES)), math.nan))[i] = [
                    counts[k] for k in CLAIM_STATUSES
                ]
        self._scalars("/sweep/status", seq, status, list(STATUSES))
        for name, vals in claims.items():
            keep = np.isfinite(vals[:, 0])
            self._scalars(f"/sweep/claims/{entity_part(name)}", seq[keep], vals[keep], list(CLAIM_STATUSES))

    def _view_metric(self, groups: Mapping[str, Mapping[str, str]]) -> str | None:
        if self.metric is not None:
            if self.metric not in groups and groups and not self._warned:
                self._warned = True  # once: the sweep goes on, without scatter and distributions
                print(
                    f"rerun: --view-metric {self.metric} is not a metric of the sweep; metrics: {', '.join(groups)}",
                    file=sys.stderr,
                )
            return self.metric if self.metric in groups else None
        shared = [m for m, laws in groups.items() if ALL_LAWS not in laws]
        first = shared or list(groups)
        return first[0] if first else None

    def _log_scatter(self, rows: Sequence[Mapping[str, Any]], seq: np.ndarray, laws: Mapping[str, str]) -> None:
        for p in self.params:
            x = column_values(rows, p)
            if x is None:
                continue
            for j in range(x.shape[1]):
                pk = p[2:] if x.shape[1] == 1 else f"{p[2:]}[{j}]"
                root = f"/sweep/scatter/{entity_part(pk)}"
                for li, (law, col) in enumerate(laws.items()):
                    y = column_values(rows, col)
                    if y is None:
                        continue
                    pts = np.column_stack([x[:, j], -y[:, 0]])
                    keep = np.all(np.isfinite(pts), axis=1)
                    if not keep.any():
                        continue
                    ent = f"{root}/{entity_part(law)}"
                    if ent not in self._styled:
                        self.rec.log(
                            ent, rr.Points2D.from_fields(colors=_COLORS[li % len(_COLORS)], radii=-2.0), static=True
                        )
                        self._styled.add(ent)
                    self.rec.send_columns(
                        ent,
                        indexes=[rr.TimeColumn(TIMELINE, sequence=seq[keep])],
                        columns=rr.Points2D.columns(positions=pts[keep]),
                    )
                    b = self._bounds.get(root)
                    lo, hi = pts[keep].min(axis=0), pts[keep].max(axis=0)
                    self._bounds[root] = (
                        _Bounds(lo, hi) if b is None else _Bounds(np.minimum(b.lo, lo), np.maximum(b.hi, hi))
                    )

    def _log_distributions(self, laws: Mapping[str, str]) -> None:
        """Histograms of the view metric per law over every run so far, on shared bins."""
        for law in laws:
            self._values.setdefault(law, [])
        every = np.array([v for vs in self._values.values() for v in vs], float)
        if every.size == 0:
            return
        edges = np.histogram_bin_edges(every, bins=min(30, max(5, every.size // 5)))
        centres, widths = 0.5 * (edges[1:] + edges[:-1]), np.diff(edges)
        self.rec.set_time(TIMELINE, sequence=self.finished)
        for li, law in enumerate(laws):
            counts, _ = np.histogram(np.array(self._values[law], float), bins=edges)
            self.rec.log(
                f"/sweep/dist/{entity_part(law)}",
                rr.BarChart(counts.astype(float), abscissa=centres, widths=widths, color=_COLORS[li % len(_COLORS)]),
            )

    def _send_blueprint(self, groups: Mapping[str, Mapping[str, str]]) -> None:
        metric = self._view_metric(groups)
        bounds = {k: (tuple(np.round(b.lo, 12)), tuple(np.round(b.hi, 12))) for k, b in self._bounds.items()}
        shown = (tuple(groups), tuple(self._claims), tuple(sorted(self._components.items())), metric, tuple(bounds))
        grown = self._shown is not None and self._shown[:5] == shown and self._outgrown(bounds)
        if shown == self._shown and not grown:
            return
        self._shown, self._sent_bounds = shown, {k: self._padded(b) for k, b in self._bounds.items()}
        self.rec.send_blueprint(
            live_blueprint(metric, groups, list(self._claims), self._sent_bounds), make_active=True, make_default=True
        )

    @staticmethod
    def _padded(b: _Bounds) -> tuple[tuple[float, float], tuple[float, float]]:
        span = np.maximum(b.hi - b.lo, 1e-12 + 1e-9 * np.abs(b.hi))
        lo, hi = b.lo - 0.1 * span, b.hi + 0.1 * span
        return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))

    def _outgrown(self, bounds: Mapping[str, Any]) -> bool:
        """Whether the data left the bounds the last blueprint showed (then it is sent again)."""
        for k, b in self._bounds.items():
            sent = self._sent_bounds.get(k)
            if sent is None:
                return True
            (x0, x1), (y0, y1) = sent
            if b.lo[0] < x0 or b.hi[0] > x1 or b.lo[1] < y0 or b.hi[1] > y1:
                return True
        return False


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def live_blueprint(
    metric: str | None,
    groups: Mapping[str, Mapping[str, str]],
    claims: Sequence[str],
    bounds: Mapping[str, tuple[tuple[float, float], tuple[float, float]]],
) -> rrb.Blueprint:
    """The live view's layout: the view metric against each swept parameter and its distribution per
    law (left); run and claim status counts, and every metric against the run count (tabs, right)."""
    every = rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
    )
    scatter = [
        rrb.Spatial2DView(
            origin=root,
            name=f"{metric} (up) vs {root.rsplit('/', 1)[-1].replace(chr(92), '')}",
            visual_bounds=rrb.VisualBounds2D(x_range=xr, y_range=yr, fit="stretch"),  # of (x, -metric)
            time_ranges=every,
        )
        for root, (xr, yr) in bounds.items()
    ]
    dist = [
        rrb.BarChartView(origin=f"/sweep/dist/{entity_part(law)}", name=f"{metric}: {law}")
        for law in (groups.get(metric, {}) if metric is not None else {})
    ]
    left = [rrb.Grid(*part) for part in (scatter, dist) if part]
    counts = [rrb.TimeSeriesView(origin="/sweep/status", name="runs by status")]
    counts += [rrb.TimeSeriesView(origin=f"/sweep/claims/{entity_part(c)}", name=f"claim: {c}") for c in claims]
    metric_views = [
        rrb.TimeSeriesView(
            origin="/sweep/metrics",
            contents=[f"/sweep/metrics/{entity_part(law)}/{entity_part(name)}" for law in laws],
            name=name,
        )
        for name, laws in groups.items()
    ]
    right = rrb.Tabs(
        rrb.Vertical(*counts, name="counts"), *([rrb.Grid(*metric_views, name="metrics")] if metric_views else [])
    )
    layout = rrb.Horizontal(rrb.Vertical(*left), right, column_shares=[3, 2]) if left else right
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
    )


def _host(bind: str) -> str:
    return socket.getfqdn() if bind in ("0.0.0.0", "::", "") else bind


def open_live_view(
    mode: str,
    *,
    study: str,
    name: str,
    path: str | Path | None = None,
    url: str | None = None,
    bind: str = "0.0.0.0",
    grpc_port: int = 9876,
    web_port: int = 9090,
    echo: Callable[[str], Any] = print,
    **view: Any,
) -> SweepView:
    """A :class:`SweepView` streaming to ``mode``, also writing ``path`` (an ``.rrd``) when given.

    ``"file"`` writes ``path`` alone; ``"memory"`` keeps the recording in memory (tests); ``"spawn"``
    starts a native viewer (without a display or the viewer binary: the file alone, with one line);
    ``"connect"`` streams to a viewer at ``url`` (none listening: the file alone, with one line);
    ``"serve"`` hosts a Rerun relay on ``bind:grpc_port`` and a web viewer on ``bind:web_port`` and
    prints the address to open from another machine (``echo``). ``view``: :class:`SweepView` options.
    """
    if mode not in LIVE_MODES:
        raise ValueError(f"mode must be one of {LIVE_MODES}, got {mode!r}")
    if mode != "memory" and path is None:
        raise ValueError(f"mode {mode!r} needs a path to write the recording to")
    rec = rr.RecordingStream(live_application_id(study), recording_id=name)
    url = url or DEFAULT_URL
    if mode == "spawn" and (not has_display() or viewer_executable() is None):
        why = "no display (DISPLAY/WAYLAND_DISPLAY unset)" if not has_display() else "viewer binary not found"
        print(f"rerun: {why}; writing {path} instead (open it later with `eqv view`)", file=sys.stderr)
        mode = "file"
    if mode == "connect" and not port_open(url):
        print(f"rerun: no viewer listening at {url}; writing {path} instead", file=sys.stderr)
        mode = "file"
    files = [rr.FileSink(str(path))] if path is not None else []
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    if mode == "memory":
        sv = SweepView(rec, **view)
        sv.memory, sv.keep_open = rec.memory_recording(), True
        return sv
    if mode == "file":
        rec.set_sinks(*files)
    elif mode == "spawn":
        port = int(url.rsplit(":", 1)[-1].split("/")[0])
        rr.spawn(port=port, connect=False, executable_path=viewer_executable(), recording=rec)
        rec.set_sinks(rr.GrpcSink(url), *files)
    elif mode == "connect":
        rec.set_sinks(rr.GrpcSink(url), *files)
    else:
        rec.set_sinks(rr.RelayServerSink(bind, grpc_port), *files)
        relay = f"rerun+http://{_host(bind)}:{grpc_port}/relay"  # as RecordingStream.serve_relay gives it
        rr.serve_web_viewer(bind_ip=bind, web_port=web_port, open_browser=False, connect_to=relay)
        echo(f"rerun: web viewer at http://{_host(bind)}:{web_port}/?url={quote(relay, safe='')}")
        echo(f"rerun: native viewer: rerun --connect {relay}")
        sv = SweepView(rec, **view)
        sv.keep_open = True
        return sv
    return SweepView(rec, **view)


# ----------------------------------------------------------------------------- runs side by side
@dataclass(frozen=True)
class RunSignals:
    """One run's recorded signals for :func:`write_run_recordings`.

    ``t`` (seconds) and ``signals`` (name -> array with ``len(t)`` rows); ``note``: why it was chosen.
    """

    run_id: int
    t: np.ndarray
    signals: Mapping[str, np.ndarray]
    note: str = ""


def run_label(run_id: int) -> str:
    """The entity label of a sweep run: ``run-7`` (its signals are ``/plots/run-7/<signal>``)."""
    return f"run-{int(run_id)}"


def _log_run(rec: rr.RecordingStream, run: RunSignals) -> list[str]:
    label, tc = run_label(run.run_id), [time_column(run.t)]
    names = []
    for name, values in run.signals.items():
        a = np.asarray(values, dtype=float)
        if a.shape[:1] != np.shape(run.t):
            raise ValueError(f"run {run.run_id}: signal {name!r} has {a.shape[:1]} rows, expected {len(run.t)}")
        path = f"/plots/{label}/{entity_part(name)}"
        rec.log(path, rr.SeriesLines(names=component_names(f"{label} {name}", a.shape[1:])), static=True)
        flat = a.reshape(a.shape[0], -1) if a.ndim > 1 else a
        rec.send_columns(path, indexes=tc, columns=rr.Scalars.columns(scalars=flat))
        names.append(name)
    return names


def write_run_recordings(
    out: str | Path,
    *,
    study: str,
    runs: Sequence[RunSignals],
    figures: Sequence[Any] = (),
    summary: str = "",
) -> list[Path]:
    """Write each run as ``out/run-<id>.rrd`` (recording id the run id) and all of them overlaid as
    ``out/compare.rrd`` (recording id ``compare``), application id :func:`runs_application_id`.

    Every file carries the same blueprint (recordings of one application id share it): one plot per
    panel of the study's ``figures`` (or per signal), each holding that signal of every run given, and
    ``summary`` (markdown: why each run was chosen) as a text view. Returns the paths, compare.rrd last.
    """
    from viz.blueprints import compare_blueprint

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    app = runs_application_id(study)
    signals = {run_label(r.run_id): list(r.signals) for r in runs}
    t_end = max((float(r.t[-1]) for r in runs if len(r.t)), default=None)
    bp = compare_blueprint(figures, signals, t_end)
    paths = []
    both = rr.RecordingStream(app, recording_id="compare")
    both.save(out / "compare.rrd", default_blueprint=bp)
    for r in runs:
        path = out / f"{run_label(r.run_id)}.rrd"
        one = rr.RecordingStream(app, recording_id=str(r.run_id))
        one.save(path, default_blueprint=bp)
        for rec in (one, both):
            _log_run(rec, r)
        one.log("/selection", rr.TextDocument(summary or r.note, media_type=rr.MediaType.MARKDOWN), static=True)
        one.disconnect()
        paths.append(path)
    both.log("/selection", rr.TextDocument(summary, media_type=rr.MediaType.MARKDOWN), static=True)
    both.disconnect()
    return [*paths, out / "compare.rrd"]
