"""Run registered studies: parameters in, ``results.json`` + ``trajectory.npz`` (+ figures, recording) out."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eqv.errors import PartialRunError
from eqv.lab.format import fmt as _fmt
from eqv.lab.studies.registry import Context, Study, StudyResult, get


def parse_overrides(study: Study, assignments: Sequence[str]) -> dict[str, Any]:
    """Parse ``KEY=VALUE`` strings against the study's parameters.

    VALUE is JSON (``0.5``, ``[1, 2, 3]``, ``true``) or a bare word for string parameters. The key
    must exist and the value must have the default's kind (number, list of the same length, ...).
    """
    params = dict(study.params)
    for item in assignments:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        if key not in params:
            raise ValueError(f"study {study.name!r} has no parameter {key!r}; expected one of: {', '.join(params)}")
        default = params[key]
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            if isinstance(default, str):
                value = raw
            else:
                raise ValueError(f"--set {key}: {raw!r} is not a valid value; expected JSON like {json.dumps(default)}") from None
        params[key] = _coerce(key, value, default)
    return params


def _coerce(key: str, value: Any, default: Any) -> Any:
    def bad() -> ValueError:
        return ValueError(f"--set {key}: expected a value like {json.dumps(default)}, got {json.dumps(value)}")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad()
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad()
        if isinstance(default, int) and not isinstance(value, int):
            raise bad()
        return value
    if isinstance(default, list):
        arr = np.asarray(value, dtype=object)
        if arr.shape != np.asarray(default, dtype=object).shape:
            raise bad()
        try:
            num = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise bad() from None
        if not np.all(np.isfinite(num)):
            raise bad()
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad()
        return value
    return value


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None  # JSON has no NaN/inf; None marks "not measured"
    return x


def table(result: StudyResult) -> str:
    """The side-by-side table: quantity | ours | dissertation | note, then the checks."""
    rows = [("quantity", "ours", "dissertation", "note")]
    rows += [(r.quantity, _fmt(r.ours), _fmt(r.dissertation), r.note) for r in result.rows]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for c in result.checks:
        lines.append(f"[{'PASS' if c.passed else 'FAIL'}] {c.name}: {c.detail}")
    return "\n".join(lines)


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    clean = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype == object:
            raise ValueError(f"trajectory signal {k!r} is not a numeric array")
        clean[k] = a
    np.savez_compressed(path, **clean)  # type: ignore[arg-type]  # numpy's stub types **kwds as allow_pickle


def run_study(name: str, out_dir: Path, *, overrides: Sequence[str] = (), rerun: str = "file",
              url: str | None = None, progress: bool = True, figures: bool = True,
              echo: Any = print) -> bool:
    """Run one study and write its outputs to ``out_dir/name``; returns True when every check passed.

    A run that fails part-way writes ``trajectory.partial.npz`` and a ``results.json`` with the
    error before the exception propagates.
    """
    study = get(name)
    params = parse_overrides(study, overrides)
    out = Path(out_dir) / name
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(out_dir=out, progress=progress)
    finish = None
    if rerun != "none":
        try:
            from viz.rerun_sink import make_sink_factory
        except ImportError as exc:
            echo(f"note: Rerun recording skipped ({exc})")
        else:
            ctx.sink_factory, finish = make_sink_factory(out, name, mode=rerun, url=url)
    header = {"study": study.name, "dissertation_ref": study.ref, "summary": study.summary, "params": params}
    t0 = time.perf_counter()

    def close_recording(trajectory: dict[str, np.ndarray] | None) -> None:
        if finish is not None:
            rrd = finish(trajectory)
            if rrd is not None:
                echo(f"recording: {rrd}")

    try:
        result = study.run(params, ctx)
    except PartialRunError as exc:
        close_recording(None)
        write_npz(out / "trajectory.partial.npz", exc.partial.arrays())
        (out / "results.json").write_text(json.dumps(_jsonable({**header, "error": str(exc), "metrics": {},
                                                                  "reference": {}, "checks": []}), indent=2))
        raise
    except BaseException:
        close_recording(None)
        raise
    wall = time.perf_counter() - t0
    close_recording(result.trajectory)  # also logs the study's signals that no simulation run streamed
    if "t" not in result.trajectory:
        raise ValueError(f"study {name!r} returned a trajectory without 't'")
    write_npz(out / "trajectory.npz", result.trajectory)
    fig_paths: list[str] = []
    if figures:
        try:
            from viz import figures as figs
        except ImportError:  # pragma: no cover - viz ships with the package
            figs = None  # type: ignore[assignment]
        if figs is not None and figs.available():
            fig_paths = [str(p.name) for p in figs.make_figures(name, result.trajectory, result.metrics, out)]
        elif figs is not None:
            echo("note: figures need matplotlib: pip install 'eqv-testbed[plots]'")
    doc = {**header, "metrics": result.metrics, "reference": result.reference,
           "checks": [c.as_dict() for c in result.checks],
           "rows": [{"quantity": r.quantity, "ours": r.ours, "dissertation": r.dissertation, "note": r.note}
                    for r in result.rows],
           "figures": fig_paths, "wall_time_s": wall}
    (out / "results.json").write_text(json.dumps(_jsonable(doc), indent=2))
    passed = all(c.passed for c in result.checks)
    echo(f"\n== {name} ({study.ref}) - {wall:.1f} s - {'all checks passed' if passed else 'CHECKS FAILED'}")
    echo(table(result))
    return passed
