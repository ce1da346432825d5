"""``eqv compare DIR``: COMPARE.md (and figures) from a sweep's run table.

Per group (``--by KEY ...``, parameters of the study): the number of runs by status, the median and
the 10 / 90 % quantiles of every numeric metric, the pass rate of every verification and the share
of every claim status; figures of the distributions and, for grid sweeps, of metric against
parameter; the worst runs (errors, failed verifications, extreme metrics) each with the command that
reruns it alone.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eqv.errors import InputError
from eqv.lab.format import fmt as _fmt
from eqv.lab.rundir import write_text_atomic
from eqv.lab.sweep import read_manifest, read_table, rerun_command


def _f(x: Any) -> str:
    return _fmt(x, markdown=True)


def _numeric_columns(rows: list[dict[str, Any]], prefix: str) -> list[str]:
    cols: list[str] = []
    for r in rows:
        for k, v in r.items():
            if k.startswith(prefix) and k not in cols and isinstance(v, (int, float)) and not isinstance(v, bool):
                cols.append(k)
    return cols


def _column(row: dict[str, Any], key: str) -> str:
    """A grouping key: a parameter (``p.KEY``), else a metric (``m.KEY``)."""
    return f"p.{key}" if f"p.{key}" in row else f"m.{key}"


def _share_table(grp: list[dict[str, Any]], cols: list[str], kind: str, statuses: tuple[str, ...]) -> list[str]:
    """Markdown rows: per check column, the share of the group's runs with each status."""
    if not cols:
        return []
    head = "pass rate" if statuses == ("passed",) else " | ".join(statuses)
    lines = [f"| {kind} | {head} |", "|---|" + "---|" * len(statuses)]
    for c in cols:
        seen = [r.get(c) for r in grp if r.get(c) is not None]
        if seen:
            lines.append(
                f"| {_f(c[2:])} | "
                + " | ".join(f"{sum(v == s for v in seen) / len(seen):.1%}" for s in statuses)
                + " |"
            )
    return lines + [""]


def _group_key(row: dict[str, Any], by: Sequence[str]) -> tuple[Any, ...]:
    return tuple(json.dumps(row.get(_column(row, k))) for k in by)


def compare(
    out_dir: str | Path,
    *,
    by: Sequence[str] = (),
    metrics: Sequence[str] = (),
    figures: bool = True,
    worst: int = 5,
    every_run: bool = False,
) -> Path:
    """Write ``out_dir/COMPARE.md`` (and ``compare_*.png`` with matplotlib) from the sweep in ``out_dir``.

    ``metrics``: only metrics whose names start with these (a prefix no metric has raises
    :class:`~eqv.errors.InputError` listing the metrics); ``every_run``: also one table row per run
    (its overrides, status, every claim's status and the first ``metrics``).
    """
    d = Path(out_dir)
    table = read_table(d)
    rows = table.to_pylist()
    meta = read_manifest(d / "sweep.json") if (d / "sweep.json").exists() else {}
    study = (meta.get("spec") or {}).get("study", "?")
    spec = meta.get("spec") or {}
    mcols = _chosen_metrics(d, rows, by, metrics)
    ccols = sorted({k for r in rows for k in r if k.startswith("c.")})
    lines = [f"# Sweep of `{study}`: {len(rows)} runs", ""] + _spec_lines(spec)
    status = {s: sum(r["status"] == s for r in rows) for s in ("ok", "failed", "error")}
    lines += [f"Runs: {status['ok']} ok, {status['failed']} with a failed verification, {status['error']} errors.", ""]
    lines += _group_lines(rows, by, mcols, ccols)
    if every_run:
        lines += _every_run_lines(rows, mcols, ccols)
    fig_names: list[str] = []
    if figures:
        fig_names = _figures(d, rows, mcols, spec)
    if fig_names:
        lines += ["## Figures", ""] + [f"![{n}]({n})" for n in fig_names] + [""]
    lines += _worst_lines(rows, study, mcols, worst)
    path = d / "COMPARE.md"
    write_text_atomic(path, "\n".join(lines).rstrip() + "\n")
    return path


def _chosen_metrics(d: Path, rows: list[dict[str, Any]], by: Sequence[str], metrics: Sequence[str]) -> list[str]:
    """The metric columns to show; InputError for no runs, an unknown ``--by`` key or ``--metric`` prefix."""
    if not rows:
        raise InputError(f"{str(d)!r}: the sweep has no finished runs")
    for k in by:
        if f"p.{k}" not in rows[0] and f"m.{k}" not in rows[0]:
            params = sorted(c[2:] for c in rows[0] if c.startswith("p."))
            raise InputError(f"--by {k}: not a parameter or metric of the sweep; parameters: {', '.join(params)}")
    all_metrics = _numeric_columns(rows, "m.")
    unknown = [m for m in metrics if not any(c[2:].startswith(m) for c in all_metrics)]
    if unknown:
        raise InputError(
            f"--metric {', '.join(unknown)}: no metric of the sweep starts with "
            f"{'it' if len(unknown) == 1 else 'them'}; metrics: {', '.join(c[2:] for c in all_metrics) or '(none)'}"
        )
    return [c for c in all_metrics if not metrics or any(c[2:].startswith(m) for m in metrics)]


def _spec_lines(spec: dict[str, Any]) -> list[str]:
    """The sweep's spec as a JSON block (a long list of parameter rows abbreviated)."""
    if not spec:
        return []
    shown = {k: v for k, v in spec.items() if v not in ({}, [], 0) or k == "seed"}
    if len(spec.get("rows") or []) > 5:
        shown["rows"] = f"{len(spec['rows'])} parameter rows"
    return ["```json", json.dumps(shown, indent=1), "```", ""]


def _group_lines(rows: list[dict[str, Any]], by: Sequence[str], mcols: list[str], ccols: list[str]) -> list[str]:
    """Per group of runs: metric quantiles, verification pass rates, limit and claim status shares."""
    vcols = sorted({k for r in rows for k in r if k.startswith("v.")})
    lcols = sorted({k for r in rows for k in r if k.startswith("l.")})
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(_group_key(r, by), []).append(r)
    lines: list[str] = []
    for key, grp in sorted(groups.items()):
        title = ", ".join(f"{k} = {json.loads(v)}" for k, v in zip(by, key)) or "all runs"
        lines += [f"## {title} ({len(grp)} runs)", ""]
        if mcols:
            lines += ["| metric | median | 10 % | 90 % | n |", "|---|---|---|---|---|"]
            for c in mcols:
                vals = np.array(
                    [r[c] for r in grp if isinstance(r.get(c), (int, float)) and r.get(c) is not None], float
                )
                vals = vals[np.isfinite(vals)]
                if vals.size:
                    q10, q50, q90 = np.quantile(vals, [0.1, 0.5, 0.9])
                    lines.append(f"| {c[2:]} | {_f(float(q50))} | {_f(float(q10))} | {_f(float(q90))} | {vals.size} |")
            lines.append("")
        for cols, kind, statuses in (
            (vcols, "verification", ("passed",)),
            (lcols, "limit", ("within",)),
            (ccols, "claim", ("reproduced", "not reproduced", "not evaluable")),
        ):
            lines += _share_table(grp, cols, kind, statuses)
    return lines


def _every_run_lines(rows: list[dict[str, Any]], mcols: list[str], ccols: list[str]) -> list[str]:
    """One table row per run: overrides, status, every claim's status, the first six metrics."""
    show = mcols[:6]
    lines = [
        "## Every run",
        "",
        "| run | overrides | status | "
        + " | ".join(_f(c[2:]) for c in ccols)
        + "".join(f" | {_f(c[2:])}" for c in show)
        + " |",
        "|" + "---|" * (3 + len(ccols) + len(show)),
    ]
    for r in rows:
        cells = [str(r["run_id"]), f"`{r.get('overrides') or ''}`", r["status"]]
        cells += [str(r.get(c) or "—") for c in ccols] + [_f(r.get(c)) for c in show]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _worst_lines(rows: list[dict[str, Any]], study: str, mcols: list[str], worst: int) -> list[str]:
    """The runs to look at: the first ``worst`` not ok, then the largest of the first three metrics."""
    bad = [r for r in rows if r["status"] != "ok"]
    lines = ["## Runs to look at", "", "| run | status | why | rerun alone |", "|---|---|---|---|"]
    for r in bad[:worst]:
        why = r.get("error") or ", ".join(r.get("failed_checks") or [])
        lines.append(f"| {r['run_id']} | {r['status']} | {_f(why)} | `{rerun_command(study, r)}` |")
    for c in mcols[:3]:  # the extremes of the first metrics
        extremes = [(r[c], r) for r in rows if isinstance(r.get(c), (int, float))]
        if extremes:
            v, r = max(extremes, key=lambda x: x[0])
            lines.append(f"| {r['run_id']} | largest {c[2:]} = {_f(v)} | | `{rerun_command(study, r)}` |")
    return lines + [""]


def _figures(d: Path, rows: list[dict[str, Any]], mcols: list[str], spec: dict[str, Any]) -> list[str]:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return []
    names: list[str] = []
    show = mcols[:6]
    if show:
        n = len(show)
        fig = Figure(figsize=(10, 2.6 * math.ceil(n / 2)), dpi=100)
        FigureCanvasAgg(fig)
        for i, c in enumerate(show):
            ax = fig.add_subplot(math.ceil(n / 2), 2, i + 1)
            vals = np.array([r[c] for r in rows if isinstance(r.get(c), (int, float))], float)
            vals = vals[np.isfinite(vals)]
            ax.hist(vals, bins=min(30, max(5, vals.size // 5)))
            ax.set_title(c[2:], fontsize=8)
        fig.tight_layout()
        fig.savefig(d / "compare_distributions.png")
        names.append("compare_distributions.png")
    grid = list((spec.get("grid") or {}).keys())
    scalar_grid = [k for k in grid if all(isinstance(r.get(f"p.{k}"), (int, float)) for r in rows)]
    if scalar_grid and show:
        k = scalar_grid[0]
        fig = Figure(figsize=(10, 2.6 * math.ceil(len(show) / 2)), dpi=100)
        FigureCanvasAgg(fig)
        for i, c in enumerate(show):
            ax = fig.add_subplot(math.ceil(len(show) / 2), 2, i + 1)
            pts = [(r[f"p.{k}"], r[c]) for r in rows if isinstance(r.get(c), (int, float))]
            if pts:
                x, y = np.array(pts, float).T
                ax.plot(x, y, "o", ms=3)
                if np.all(x > 0) and np.ptp(np.log10(x)) > 2:
                    ax.set_xscale("log")
            ax.set_xlabel(k, fontsize=8)
            ax.set_title(c[2:], fontsize=8)
        fig.tight_layout()
        fig.savefig(d / f"compare_vs_{k}.png")
        names.append(f"compare_vs_{k}.png")
    return names
