"""A sweep's run table: one row per run (its ids, parameters ``p.<key>``, metrics ``m.<path>`` and
check statuses), written as Parquet part files as chunks finish (``DIR/parts/part-NNNNNN.parquet``,
atomically), joined into ``DIR/runs.parquet``; ``DIR/sweep.json`` is the manifest (spec, package
versions, git revision, host), ``DIR/trajectories/run_id=N/part.parquet`` the kept trajectories."""

from __future__ import annotations

import json
import math
import os
import platform
import socket
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from eqv.errors import InputError
from eqv.lab import schema
from eqv.lab.flat import flat_arrays, flat_columns
from eqv.lab.rundir import OutputError, describe_os_error

#: Columns every run row has, before the parameters (``p.<key>``) and metrics (``m.<path>``).
BASE_COLUMNS = (
    "run_id",
    "seed",
    "overrides",
    "status",
    "error",
    "wall_time_s",
    "verifications_failed",
    "failed_checks",
    "claims_changed",
)


def flatten(x: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(x, dict):
        for k, v in x.items():
            flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(x, (list, tuple)) and not x:
        out[prefix] = None  # an empty list: nothing measured (its element type is unknown)
    elif isinstance(x, (list, tuple)) and all(isinstance(v, (int, float, bool, type(None))) for v in x):
        out[prefix] = [None if v is None else float(v) for v in x]
    elif isinstance(x, (list, tuple)):
        out[prefix] = json.dumps(x)
    elif isinstance(x, bool) or x is None or isinstance(x, str):
        out[prefix] = x
    elif isinstance(x, (int, float, np.integer, np.floating)):
        v = float(x)
        out[prefix] = v if math.isfinite(v) else None
    else:
        out[prefix] = str(x)


def row_of(r: dict[str, Any]) -> dict[str, Any]:
    """A run's row before it runs: ids, status ok, its parameters as ``p.`` columns."""
    row: dict[str, Any] = {
        "run_id": r["run_id"],
        "seed": r["seed"],
        "status": "ok",
        "error": None,
        "verifications_failed": 0,
        "failed_checks": [],
        "claims_changed": [],
    }
    row["overrides"] = json.dumps(r.get("set", {}), separators=(",", ":"))  # what differs from the defaults
    for k, v in r["params"].items():
        flatten(v, f"p.{k}", row)
    return row


def finish_row(row: dict[str, Any], res: Any, run_id: int, traj_dir: str | None) -> None:
    """Fill ``row`` from a run's StudyResult, or from the exception that ended it (status error)."""
    from eqv.lab.studies.registry import CHECK_KINDS

    if isinstance(res, Exception):  # a run that raises is a row with status error, never the end of the sweep
        row.update(status="error", error=f"{type(res).__name__}: {res}")
        return
    for k, v in res.metrics.items():
        flatten(v, f"m.{k}", row)
    failed = [c.name for c in res.checks if c.kind == "verification" and not c.passed]
    row["verifications_failed"] = len(failed)
    row["failed_checks"] = failed
    row["claims_changed"] = [c.name for c in res.checks if c.kind == "claim" and not c.ok]
    for c in res.checks:
        row[f"{CHECK_KINDS[c.kind]}.{c.name}"] = c.status
    row["status"] = "failed" if failed else "ok"
    if traj_dir is not None:
        write_trajectory(Path(traj_dir), run_id, flat_arrays(res.runs, res.main))


def write_trajectory(root: Path, run_id: int, traj: dict[str, np.ndarray]) -> None:
    """One run's flat trajectory (:func:`eqv.lab.flat.flat_arrays`) as ``root/run_id=N/part.parquet`` (Hive-partitioned; wide, components flattened)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = flat_columns(traj)
    d = root / f"run_id={run_id}"
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".part.parquet.tmp-{os.getpid()}"
    pq.write_table(pa.table(cols), tmp, compression="zstd")
    os.replace(tmp, d / "part.parquet")


def write_part(parts: Path, rows: list[dict[str, Any]]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    first = min(r["run_id"] for r in rows)
    path = parts / f"part-{first:06d}.parquet"
    tmp = parts / f".{path.name}.tmp-{os.getpid()}"
    try:
        pq.write_table(pa.Table.from_pylist(_uniform(rows)), tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(describe_os_error(exc, path)) from None
    return path


def _uniform(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    return [{k: r.get(k) for k in keys} for r in rows]


def read_table(out_dir: str | os.PathLike[str]) -> Any:
    """The run table of a sweep directory (``runs.parquet``, or the part files of an unfinished sweep)."""
    import pyarrow.parquet as pq

    d = Path(out_dir)
    if (d / "runs.parquet").exists():
        return pq.read_table(d / "runs.parquet")
    if not any((d / "parts").glob("part-*.parquet")):
        raise InputError(f"{str(d)!r} holds no sweep results (expected runs.parquet or parts/part-*.parquet)")
    return read_table_parts(d / "parts")


def _concat(tables: list[Any], pa: Any) -> Any:
    """One table from part tables; a column whose type differs between parts becomes JSON text."""
    if not tables:
        return pa.table({})
    types: dict[str, set[Any]] = {}
    for t in tables:
        for f in t.schema:
            empty = pa.types.is_null(f.type) or (pa.types.is_list(f.type) and pa.types.is_null(f.type.value_type))
            if not empty:  # a column that is all null (or lists of nothing) takes any type
                types.setdefault(f.name, set()).add(f.type)
    mixed = {name for name, ts in types.items() if len(ts) > 1}
    if mixed:
        fixed = []
        for t in tables:
            for name in mixed & set(t.column_names):
                col = t.column(name).to_pylist()
                text = [None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in col]
                t = t.set_column(t.column_names.index(name), name, pa.array(text, type=pa.string()))
            fixed.append(t)
        tables = fixed
    return pa.concat_tables(tables, promote_options="permissive").sort_by("run_id")


def done_ids(parts: Path) -> set[int]:
    import pyarrow.parquet as pq

    done: set[int] = set()
    for p in sorted(parts.glob("part-*.parquet")):
        try:
            done.update(int(i) for i in pq.read_table(p, columns=["run_id"]).column("run_id").to_pylist())
        except Exception:  # a part that cannot be read is redone
            p.unlink(missing_ok=True)
    return done


def read_table_parts(parts: Path) -> Any:
    """One table from the part files in ``parts`` (sorted by run_id)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    return _concat([pq.read_table(p) for p in sorted(parts.glob("part-*.parquet"))], pa)


def write_table(path: Path, table: Any) -> None:
    import pyarrow.parquet as pq

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(describe_os_error(exc, path)) from None


def read_manifest(path: Path) -> dict[str, Any]:
    """A sweep's ``sweep.json``: a JSON object with its ``spec`` (an object); an unreadable or malformed
    manifest is an :class:`~eqv.errors.InputError` naming the file."""
    doc = schema.load_file(path, "the sweep manifest")
    if not isinstance(doc, dict) or not isinstance(doc.get("spec"), dict):
        raise InputError(f"the sweep manifest {str(path)!r} must be a JSON object with the sweep's 'spec'")
    return doc


def environment() -> dict[str, Any]:
    """Package versions, git revision (when there is one) and host, for ``sweep.json``."""
    from importlib import metadata

    versions: dict[str, str | None] = {}
    for pkg in ("eqv-testbed", "mujoco", "numpy", "scipy", "pyarrow", "distributed"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    rev = None
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=Path(__file__).resolve().parent
        )
        rev = out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "versions": versions,
        "git_revision": rev,
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
