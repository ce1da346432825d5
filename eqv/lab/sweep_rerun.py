"""A sweep in the Rerun viewer: the live view of ``eqv sweep --spawn | --connect | --serve | --record``,
and ``eqv compare DIR --recordings``, the selected runs as recordings side by side.

The live view (:mod:`viz.sweep_view`) is fed by the process that collects the runs' rows
(:func:`eqv.lab.sweep.run`), so it is the same with local workers and with a Dask cluster; it is
also written to ``DIR/sweep.rrd``.

The recordings of selected runs go to ``DIR/recordings/``: ``run-<id>.rrd`` per run (application id
``eqv-sweep:<study>``, recording id the run id) and ``compare.rrd`` with all of them overlaid. A run's
signals are its trajectory: read from ``DIR/trajectories/`` when the sweep kept them, else the run is
run again from the sweep's spec (the study's own run of its parameters, as ``eqv run --set``).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from eqv.errors import InputError
from eqv.lab.flat import flat_arrays, flat_columns
from eqv.lab.sweep import SweepSpec, expand, read_manifest, read_table, rerun_command

VIEW_FILE = "sweep.rrd"
RECORDINGS = "recordings"
_COMPONENT = re.compile(r"^(.*)\[(\d+)\]$")


def swept_params(spec: SweepSpec) -> list[str]:
    """The run-table columns (``p.KEY``) of the parameters a spec sweeps (grid, random, rows)."""
    keys: list[str] = []
    for k in [*spec.grid, *spec.random, *(k for row in spec.rows for k in row)]:
        if k not in keys:
            keys.append(k)
    return [f"p.{k}" for k in keys]


def live_view(
    spec: SweepSpec,
    out_dir: str | Path,
    mode: str,
    *,
    url: str | None = None,
    metric: str | None = None,
    interval: float = 1.0,
    echo: Callable[[str], Any] = print,
    **where: Any,
) -> Callable[[], Any]:
    """The ``view`` argument of :func:`eqv.lab.sweep.run` for a live view in ``mode`` (``file``,
    ``spawn``, ``connect``, ``serve``, ``memory``), written to ``out_dir/sweep.rrd`` too; ``where``:
    ``bind``, ``grpc_port``, ``web_port`` of ``serve``."""
    from viz.sweep_view import LIVE_MODES, open_live_view

    if mode not in LIVE_MODES:
        raise InputError(f"the live view's mode must be one of {', '.join(LIVE_MODES)}, got {mode!r}")
    d = Path(out_dir)

    def make() -> Any:
        return open_live_view(
            mode,
            study=spec.study,
            name=d.resolve().name,
            path=None if mode == "memory" else d / VIEW_FILE,
            url=url,
            echo=echo,
            params=swept_params(spec),
            metric=metric,
            interval=interval,
            **where,
        )

    return make


# ----------------------------------------------------------------------------- choosing runs
PICKS = ("best", "median", "worst")


def select_runs(
    rows: list[dict[str, Any]],
    *,
    metric: str | None = None,
    run_ids: Sequence[int] = (),
    better: str = "lower",
    picks: Sequence[str] = PICKS,
) -> list[tuple[dict[str, Any], str]]:
    """The runs to show: ``run_ids`` if given, else the best, the median and the worst run (``picks``)
    of each law for ``metric`` (``better``: ``lower`` or ``higher`` values are better). Returns (row,
    why) pairs.

    ``metric`` is a name of :func:`viz.sweep_view.law_metrics` (``s_per_decade_final``, shared by the
    laws ``eqv`` and ``xdot``), or a whole column without ``m.``; default the first metric the laws share.
    The median run is the one whose value is the lower median (an actual run, never an average).
    """
    from viz.sweep_view import law_metrics

    by_id = {int(r["run_id"]): r for r in rows}
    if run_ids:
        missing = [i for i in run_ids if i not in by_id]
        if missing:
            raise InputError(
                f"--runs {', '.join(map(str, missing))}: no such run in the sweep (run ids 0..{max(by_id)})"
            )
        return [(by_id[i], f"run {i}, named") for i in dict.fromkeys(run_ids)]
    if better not in ("lower", "higher"):
        raise InputError(f"--better must be 'lower' or 'higher', got {better!r}")
    bad = [p for p in picks if p not in PICKS]
    if bad or not picks:
        raise InputError(f"--pick expects some of {', '.join(PICKS)} (comma-separated), got {', '.join(picks)!r}")
    cols = [k for r in rows for k, v in r.items() if k.startswith("m.") and _num(v)]
    groups = law_metrics(list(dict.fromkeys(cols)))
    if not groups:
        raise InputError("the sweep has no numeric metric to choose runs by (every run failed?)")
    if metric is None:
        metric = next((m for m, laws in groups.items() if "all" not in laws), next(iter(groups)))
    laws = groups.get(metric) or ({"all": f"m.{metric}"} if f"m.{metric}" in cols else None)
    if laws is None:
        raise InputError(f"--metric {metric}: not a metric of the sweep; metrics: {', '.join(groups)}")
    chosen: dict[int, list[str]] = {}
    for law, col in laws.items():
        vals = sorted(((float(r[col]), int(r["run_id"])) for r in rows if _num(r.get(col)) and math.isfinite(r[col])))
        if not vals:
            continue
        best, worst = (vals[0], vals[-1]) if better == "lower" else (vals[-1], vals[0])
        median = vals[(len(vals) - 1) // 2]
        for what, (v, i) in (("best", best), ("median", median), ("worst", worst)):
            if what not in picks:
                continue
            chosen.setdefault(i, []).append(
                f"{what} {law} {metric} = {v:.4g}" if law != "all" else f"{what} {metric} = {v:.4g}"
            )
    return [(by_id[i], "; ".join(why)) for i, why in chosen.items()]


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# ----------------------------------------------------------------------------- a run's signals
def signal_arrays(columns: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(t, signals) from a flat trajectory table (``t``, ``name`` and ``name[j]`` columns, as
    :func:`eqv.lab.flat.flat_columns`): ``name[j]`` columns become one (n, k) signal."""
    t = np.asarray(columns["t"], float)
    parts: dict[str, dict[int, np.ndarray]] = {}
    for k, v in columns.items():
        if k == "t":
            continue
        m = _COMPONENT.match(k)
        name, j = (m.group(1), int(m.group(2))) if m else (k, -1)
        parts.setdefault(name, {})[j] = np.asarray(v, float)
    out: dict[str, np.ndarray] = {}
    for name, comps in parts.items():
        out[name] = comps[-1] if -1 in comps else np.column_stack([comps[j] for j in sorted(comps)])
    return t, out


def run_trajectory(
    d: Path, spec: SweepSpec, run_id: int, runs: list[dict[str, Any]] | None = None
) -> dict[str, np.ndarray]:
    """One run's flat trajectory: kept (``d/trajectories/run_id=N``), else the run run again from the spec."""
    kept = d / "trajectories" / f"run_id={run_id}" / "part.parquet"
    if kept.is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(kept)
        return {k: table.column(k).to_numpy() for k in table.column_names}
    from eqv.lab.studies import Context, get

    runs = runs if runs is not None else expand(spec)
    params = next((r["params"] for r in runs if r["run_id"] == run_id), None)
    if params is None:
        raise InputError(f"run {run_id} is not a run of the sweep's spec ({len(runs)} runs)")
    res = get(spec.study).run(params, Context(progress=False))
    return flat_columns(flat_arrays(res.runs, res.main))


def write_recordings(
    out_dir: str | Path,
    *,
    metric: str | None = None,
    run_ids: Sequence[int] = (),
    better: str = "lower",
    picks: Sequence[str] = PICKS,
    echo: Callable[[str], Any] = print,
) -> list[Path]:
    """``eqv compare DIR --recordings``: the selected runs (:func:`select_runs`) as recordings in
    ``DIR/recordings/`` (see the module docstring); returns their paths, ``compare.rrd`` last."""
    from eqv.lab.studies import get
    from viz.sweep_view import RunSignals, write_run_recordings

    d = Path(out_dir)
    if not (d / "sweep.json").is_file():
        raise InputError(f"{str(d)!r} is not a sweep folder (no sweep.json)")
    spec = SweepSpec(**{k: v for k, v in read_manifest(d / "sweep.json")["spec"].items() if k != "source"})
    rows = read_table(d).to_pylist()
    chosen = select_runs(rows, metric=metric, run_ids=run_ids, better=better, picks=picks)
    for row, _ in chosen:
        if row["status"] == "error":
            raise InputError(
                f"run {row['run_id']} ended with an error ({row.get('error')}): it has no trajectory to show; "
                f"run it alone with `{rerun_command(spec.study, row)}`"
            )
    for old in (d / RECORDINGS).glob("*.rrd"):  # an earlier selection's: `eqv view DIR` opens them all
        old.unlink()
    runs = None if all((d / "trajectories" / f"run_id={r['run_id']}").is_dir() for r, _ in chosen) else expand(spec)
    signals, lines = [], ["| run | why | rerun alone |", "|---|---|---|"]
    for row, why in chosen:
        rid = int(row["run_id"])
        echo(f"run {rid}: {why}")
        t, sig = signal_arrays(run_trajectory(d, spec, rid, runs))
        signals.append(RunSignals(rid, t, sig, why))
        lines.append(f"| {rid} | {why} | `{rerun_command(spec.study, row)}` |")
    summary = f"# `{spec.study}`: {len(chosen)} runs of {len(rows)}\n\n" + "\n".join(lines)
    return write_run_recordings(
        d / RECORDINGS, study=spec.study, runs=signals, figures=get(spec.study).figures, summary=summary
    )


def recording_paths(d: Path) -> list[Path]:
    """The recordings ``eqv view DIR`` opens for a sweep folder: the live view, the runs, compare.rrd last."""
    rec = d / RECORDINGS
    runs = sorted(rec.glob("run-*.rrd"), key=lambda p: int(p.stem.split("-")[1])) if rec.is_dir() else []
    out = [p for p in [d / VIEW_FILE] if p.is_file()] + runs
    return out + [p for p in [rec / "compare.rrd"] if p.is_file()]


def parse_run_ids(items: Sequence[str]) -> list[int]:
    """``--runs 3,7 --runs 9`` -> [3, 7, 9]."""
    out = []
    for item in items:
        for part in str(item).split(","):
            try:
                out.append(int(json.loads(part.strip())))
            except (ValueError, TypeError):
                raise InputError(f"--runs expects run ids (integers, comma-separated), got {part!r}") from None
    return out
