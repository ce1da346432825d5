"""Sweeps: a study run over a parameter space, in parallel, into a Parquet run table that survives faults.

A :class:`SweepSpec` names a study and its parameter space: fixed overrides (``--set``), a cartesian
grid (``--grid KEY=JSON_LIST``), Monte Carlo draws (``--random KEY=DIST`` with ``samples`` and
``seed``) and explicit rows (``--from FILE``: CSV, Parquet or JSON). Every run is the study's own run
with those parameters, so every row has the study's metrics, verifications and claims.

Runs are cut into chunks; each chunk is one task for an executor (:mod:`eqv.lab.executor`: local
worker processes by default, a Dask cluster with ``scheduler``). Each finished chunk is written as a
part file ``DIR/parts/part-NNNNNN.parquet`` (atomically), so a crash loses at most the chunks in
flight; ``resume`` skips the runs already in parts; SIGINT / SIGTERM stop submitting and reach the
workers, whose running chunks stop at their next step and return the runs they finished (kept; the
interrupted ones are left for ``resume``). Workers die with the sweep's process, however it dies, and
do not hold its lock (``DIR/.sweep.lock``; a lock left for a dead process is taken over). ``DIR/runs.parquet`` is the whole table, ``DIR/sweep.json``
the spec, package versions, git revision and host.

Distributions of ``--random``: ``uniform(a, b)``, ``normal(mu, sigma)``, ``loguniform(a, b)``
(vector parameters element-wise), ``mrp_uniform`` / ``quat_uniform`` (attitudes uniform on SO(3)
as short-set MRPs or scalar-first quaternions), ``inertia(lo, hi)`` (a physical rigid-body inertia:
principal moments in [lo, hi] meeting the triangle inequality, randomly rotated; a 3-vector
parameter gets the principal moments only). Their arguments are finite numbers (``uniform(a, b)``
and ``loguniform`` need a < b, ``loguniform`` and ``inertia`` 0 < a, ``normal`` sigma >= 0).

A spec file is a JSON object::

    {"study": "mrp-tumble",                     # required: a registered study
     "fixed": {"t_final": 400.0},               # --set: values for every run
     "grid": {"K": [5.0, 7.11]},                # --grid: non-empty lists, their cartesian product
     "random": {"omega0": "uniform(-1, 1)"},    # --random: distributions, drawn per run
     "samples": 100, "seed": 1,                 # draws per grid point (positive), their seed (>= 0)
     "rows": [{"sigma0": [0.1, 0, 0]}],         # explicit parameter sets (objects)
     "from": "rows.csv",                        # more rows, from a file beside the spec
     "chunk": 0,                                # runs per task (>= 0; 0: chosen)
     "description": "...", "question": "..."}

Every spec, read from a file or built from the options, is checked by one schema
(:mod:`eqv.lab.schema`) before anything runs or is written: unknown keys, a key given twice in one
JSON object, NaN / Infinity, fields of the wrong type (``samples: 2.7``, ``chunk: -1``, ``grid`` as
a list of pairs), a parameter both fixed and swept (or swept by two of grid, random and rows), a
value that is not what the parameter takes (its default's kind and shape, its range: positive
``dt``, ``t_final``, ``record_every``, ``rtol`` in (0, 1), ...) and a draw outside the parameter's range
are refused, naming the file (or the option) and the field. So are a run that would record fewer
than ``MIN_SAMPLES`` samples (:mod:`eqv.lab.studies.registry`) and a sweep of more than
:data:`MAX_RUNS` runs, before any run is expanded; a long expansion answers SIGINT. An output
directory is recognised by its manifest ``sweep.json`` before anything is written into it: a
directory holding a run table or parts without one, or a malformed manifest, is refused.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import platform
import signal
import socket
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eqv.errors import InputError, RunInterrupted
from eqv.lab import schema
from eqv.lab.flat import flat_arrays, flat_columns
from eqv.lab.rundir import DirectoryLock, OutputError, describe_os_error, write_text_atomic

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

#: Most runs a sweep may have. Its runs are expanded in memory before the first is submitted (about
#: 2.5 kB and 40-80 us each for mrp-tumble on the 2-core development machine: 2.5 GB and about a minute at
#: the cap, with a progress bar); a larger study is several sweeps.
MAX_RUNS = 1_000_000


# ----------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class SweepSpec:
    """A study and its parameter space (see the module docstring).

    ``rows`` are explicit parameter sets; ``grid`` their cartesian product; with ``random`` each grid
    point (or each row, or the defaults) is repeated ``samples`` times with fresh draws. ``source`` is
    the spec file it was read from ('' for a spec built from the CLI's options), for messages only.
    """

    study: str
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    random: dict[str, str] = field(default_factory=dict)
    samples: int = 1
    seed: int = 0
    rows: list[dict[str, Any]] = field(default_factory=list)
    chunk: int = 0  # runs per task; 0: chosen from the number of runs and workers
    source: str = field(default="", compare=False, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """The spec's fields (``source`` left out: the same spec read from another path is the same sweep)."""
        out = asdict(self)
        del out["source"]
        return out

    @classmethod
    def from_file(cls, path: str | os.PathLike[str]) -> SweepSpec:
        """A spec from a JSON file (keys as the dataclass fields; ``from`` names a rows file beside it),
        checked by :func:`eqv.lab.schema.check_spec_fields`: every error names the file and the key."""
        p = Path(path)
        doc = schema.load_file(p, "sweep spec")
        if not isinstance(doc, dict):
            raise InputError(
                f"sweep spec {str(p)!r} must be a JSON object with at least 'study', got {type(doc).__name__}"
            )
        schema.check_spec_fields(doc, str(p))
        rows = list(doc.get("rows", []))
        if "from" in doc:
            rows += read_rows(p.parent / doc["from"])
        return cls(
            study=doc["study"],
            fixed=doc.get("fixed", {}),
            grid=doc.get("grid", {}),
            random=doc.get("random", {}),
            samples=doc.get("samples", 1),
            seed=doc.get("seed", 0),
            rows=rows,
            chunk=doc.get("chunk", 0),
            source=str(p),
        )


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Parameter rows from a CSV, Parquet or JSON (a list of objects) file."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"--from {str(p)!r} does not exist")
    suffix = p.suffix.lower()
    try:
        if suffix == ".json":
            rows = schema.load_file(p, "--from")
            if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
                raise InputError(f"--from {str(p)!r}: expected a JSON list of objects")
            return rows
        if suffix == ".parquet":
            import pyarrow.parquet as pq

            return pq.read_table(p).to_pylist()
        if suffix == ".csv":
            import csv

            with open(p, newline="") as f:
                out = []
                for r in csv.DictReader(f):
                    out.append({k: _csv_value(v) for k, v in r.items()})
                return out
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"--from {str(p)!r} could not be read: {exc}") from None
    raise InputError(f"--from {str(p)!r}: expected a .csv, .parquet or .json file")


def _csv_value(v: str) -> Any:
    try:
        return json.loads(v)
    except json.JSONDecodeError:
        return v


def parse_assignments(items: Sequence[str], option: str) -> dict[str, str]:
    """``KEY=VALUE`` strings to a dict (VALUE kept as text), with the option named in errors."""
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"{option} expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        if k.strip() in out:
            raise InputError(f"{option} {k.strip()} is given twice ({out[k.strip()]!r} and {v!r}); give it once")
        out[k.strip()] = v
    return out


def _draw(dist: schema.Distribution, rng: np.random.Generator, key: str) -> Any:
    """One draw of a checked distribution (:func:`eqv.lab.schema.parse_distribution`)."""
    shape = dist.shape
    if dist.name in ("mrp_uniform", "quat_uniform"):
        from scipy.spatial.transform import Rotation

        q = Rotation.random(random_state=rng).as_quat(scalar_first=True)
        q = q if q[0] >= 0 else -q  # the short set: |sigma| <= 1
        value = q[1:] / (1.0 + q[0]) if dist.name == "mrp_uniform" else q
        return value.tolist()
    a, b = dist.a, dist.b
    if dist.name == "inertia":
        return _random_inertia(a, b, shape, rng, key)
    if dist.name == "uniform":
        x = rng.uniform(a, b, size=shape)
    elif dist.name == "normal":
        x = rng.normal(a, b, size=shape)
    else:
        x = np.exp(rng.uniform(math.log(a), math.log(b), size=shape))
    if dist.integer:
        return int(round(float(x)))
    return x.tolist() if shape else float(x)


def _random_inertia(lo: float, hi: float, shape: tuple[int, ...], rng: np.random.Generator, key: str) -> Any:
    """Principal moments uniform in [lo, hi] meeting the triangle inequality, randomly rotated."""
    for _ in range(1000):
        J = np.sort(rng.uniform(lo, hi, 3))
        if J[0] + J[1] >= J[2]:  # a rigid body's principal moments
            break
    else:  # pragma: no cover - lo/hi > 1/2 always works; narrow bands are found quickly
        raise InputError(f"--random {key}: no physical inertia found in [{lo}, {hi}]")
    if shape == (3,):
        return J.tolist()
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=rng).as_matrix()
    I = R @ np.diag(J) @ R.T
    return (0.5 * (I + I.T)).tolist()


def count_runs(spec: SweepSpec) -> int:
    """The number of runs of ``spec`` (rows times grid points times samples), without expanding them."""
    reps = spec.samples if spec.random else 1
    return max(len(spec.rows), 1) * math.prod(len(v) for v in spec.grid.values()) * reps


def expand(spec: SweepSpec, *, progress: bool = False) -> list[dict[str, Any]]:
    """The runs of ``spec``: ``[{"run_id", "seed", "params", "set"}]``, every value checked by the schema.

    The spec's fields, its keys (unknown, or both fixed and swept), every fixed, grid and row value,
    the distributions and every draw are checked (:mod:`eqv.lab.schema`), and the study's requirements
    for each run (``Study.check_params``), before anything runs: an :class:`~eqv.errors.InputError`
    naming the spec file (or the CLI option) and the field. A spec of more than :data:`MAX_RUNS` runs
    is refused before any is expanded; a stop request (SIGINT, SIGTERM) ends a long expansion with
    :class:`~eqv.errors.RunInterrupted` (nothing has been written then).
    """
    from eqv.lab.studies import get

    src = spec.source
    schema.check_spec_fields(spec.as_dict(), src)
    study = get(spec.study)
    schema.check_conflicts(spec.fixed, spec.grid, spec.random, spec.rows, src)
    name = schema.field_name
    fixed = {k: schema.parameter(name(src, "fixed", k), study, k, v) for k, v in spec.fixed.items()}
    grid = {
        k: [schema.parameter(f"{name(src, 'grid', k)}[{i}]", study, k, v) for i, v in enumerate(values)]
        for k, values in spec.grid.items()
    }
    for k in spec.random:
        schema.parameter(name(src, "random", k), study, k, study.params.get(k))  # an unknown key
    dists = {
        k: schema.parse_distribution(name(src, "random", k), d, k, study.params[k]) for k, d in spec.random.items()
    }
    bases = [
        {k: schema.parameter(f"{name(src, 'rows', i)}: {k}", study, k, v) for k, v in row.items()}
        for i, row in enumerate(spec.rows)
    ] or [{}]
    total = _check_count(spec)
    bar = None
    if progress and total >= 20_000:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=f"expanding {spec.study}", unit="run", leave=False, mininterval=0.5)
    try:
        return _expand_runs(spec, study, bases, fixed, grid, dists, total, bar)
    finally:
        if bar is not None:
            bar.close()


def _check_count(spec: SweepSpec) -> int:
    """The number of runs of ``spec``; InputError when it is more than :data:`MAX_RUNS`."""
    total = count_runs(spec)
    if total > MAX_RUNS:
        sizes = " x ".join(
            [
                *(f"{len(v)} {k}" for k, v in spec.grid.items()),
                *([f"{len(spec.rows)} rows"] if spec.rows else []),
                *([f"{spec.samples} samples"] if spec.random else []),
            ]
        )
        raise InputError(
            f"the sweep would have {total:,} runs ({sizes}), more than the {MAX_RUNS:,} a sweep may have "
            f"(its runs are expanded in memory first); lower --samples or the grid, or split it into several sweeps"
        )
    return total


def _expand_runs(
    spec: SweepSpec,
    study: Any,
    bases: list[dict[str, Any]],
    fixed: dict[str, Any],
    grid: dict[str, list[Any]],
    dists: dict[str, Any],
    total: int,
    bar: Any,
) -> list[dict[str, Any]]:
    """The runs: rows x grid points x samples, each with its seed, its draws and its checked parameters."""
    from eqv.sim import STOP

    src, name = spec.source, schema.field_name
    reps = spec.samples if spec.random else 1
    keys = list(grid)
    runs = []
    points = [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    for i, (base, point, _) in enumerate(itertools.product(bases, points, range(reps))):
        if i % 1024 == 0:
            if STOP.is_set():
                raise RunInterrupted(
                    f"interrupted by {signal.Signals(STOP.signum).name} while expanding the sweep's runs "
                    f"({i:,} of {total:,}); nothing was run or written",
                    None,
                    STOP.signum,
                )
            if bar is not None:
                bar.update(i - bar.n)
        # SeedSequence(seed).spawn(n)[i], without making the n children first
        seed = int(np.random.SeedSequence(spec.seed, spawn_key=(i,)).generate_state(1)[0])
        values: dict[str, Any] = {**base, **fixed, **point}
        if dists:
            rng = np.random.default_rng(seed)
            for k, dist in dists.items():
                values[k] = schema.parameter(f"{name(src, 'random', k)} (run {i})", study, k, _draw(dist, rng, k))
        params = {**study.params, **values}
        try:
            study.check_params(params)
        except InputError as exc:
            shown = json.dumps(values, separators=(",", ":"))
            shown = shown if len(shown) <= 160 else shown[:157] + "..."
            raise InputError(f"{f'sweep spec {src!r}' if src else 'the sweep'}: run {i} {shown}: {exc}") from None
        runs.append({"run_id": i, "seed": seed, "params": params, "set": values})
    return runs


# ----------------------------------------------------------------------------- one chunk (runs in a worker)
def _flatten(x: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(x, dict):
        for k, v in x.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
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


def _row(r: dict[str, Any]) -> dict[str, Any]:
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
        _flatten(v, f"p.{k}", row)
    return row


def _finish(row: dict[str, Any], res: Any, run_id: int, traj_dir: str | None) -> None:
    """Fill ``row`` from a run's StudyResult, or from the exception that ended it (status error)."""
    from eqv.lab.studies.registry import CHECK_KINDS

    if isinstance(res, Exception):  # a run that raises is a row with status error, never the end of the sweep
        row.update(status="error", error=f"{type(res).__name__}: {res}")
        return
    for k, v in res.metrics.items():
        _flatten(v, f"m.{k}", row)
    failed = [c.name for c in res.checks if c.kind == "verification" and not c.passed]
    row["verifications_failed"] = len(failed)
    row["failed_checks"] = failed
    row["claims_changed"] = [c.name for c in res.checks if c.kind == "claim" and not c.ok]
    for c in res.checks:
        row[f"{CHECK_KINDS[c.kind]}.{c.name}"] = c.status
    row["status"] = "failed" if failed else "ok"
    if traj_dir is not None:
        write_trajectory(Path(traj_dir), run_id, flat_arrays(res.runs, res.main))


def run_chunk(study_name: str, runs: list[dict[str, Any]], traj_dir: str | None = None) -> list[dict[str, Any]]:
    """Run ``runs`` of ``study_name``; one row per finished run (an exception is a row too).

    A study with a batched run function (``Study.run_batch``) runs the chunk's runs that share their
    other parameters in one batch (its ``batch_over`` parameters differ); each row's wall time is then
    the batch's divided by its runs. Other studies run one run after another. A stop request in this
    process (SIGINT when the sweep runs here, ``workers=1``) interrupts the running run: the runs
    finished before it are returned, the interrupted and the unstarted ones are left for ``--resume``
    (an interrupted run is never a row).
    """
    from eqv.lab.studies import Context, get

    study = get(study_name)
    rows = {r["run_id"]: _row(r) for r in runs}
    finished: list[int] = []
    try:
        if study.run_batch is not None:
            groups: dict[str, list[dict[str, Any]]] = {}
            for r in runs:
                groups.setdefault(study.batch_key(r["params"]), []).append(r)
            for group in groups.values():
                t0 = time.perf_counter()
                try:
                    results: list[Any] = list(study.run_batch([r["params"] for r in group], Context(progress=False)))
                except RunInterrupted:
                    raise
                except Exception as exc:  # the batch as a whole raised: every run of it is an error row
                    results = [exc] * len(group)
                wall = (time.perf_counter() - t0) / len(group)
                for r, res in zip(group, results):
                    _finish(rows[r["run_id"]], res, r["run_id"], traj_dir)
                    rows[r["run_id"]]["wall_time_s"] = wall
                    finished.append(r["run_id"])
        else:
            for r in runs:
                t0 = time.perf_counter()
                try:
                    res = study.run(r["params"], Context(progress=False))
                except RunInterrupted:
                    raise
                except Exception as exc:
                    res = exc
                _finish(rows[r["run_id"]], res, r["run_id"], traj_dir)
                rows[r["run_id"]]["wall_time_s"] = time.perf_counter() - t0
                finished.append(r["run_id"])
    except RunInterrupted:
        pass  # a stop request: keep what finished; the sweep loop stops submitting (STOP is set)
    return [rows[i] for i in finished]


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


# ----------------------------------------------------------------------------- the table
def _write_part(parts: Path, rows: list[dict[str, Any]]) -> Path:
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


def _done_ids(parts: Path) -> set[int]:
    import pyarrow.parquet as pq

    done: set[int] = set()
    for p in sorted(parts.glob("part-*.parquet")):
        try:
            done.update(int(i) for i in pq.read_table(p, columns=["run_id"]).column("run_id").to_pylist())
        except Exception:  # a part that cannot be read is redone
            p.unlink(missing_ok=True)
    return done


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


# ----------------------------------------------------------------------------- running a sweep
def _chunk_size(n: int, workers: int, batched: bool) -> int:
    """Runs per task: a few tasks per worker (balance, little lost to a crash); for a batched study
    up to 128 runs a task, so one batch amortises the loop's per-step work over many runs."""
    if n == 0:
        return 1
    return max(1, min(128 if batched else 32, math.ceil(n / ((2 if batched else 4) * workers))))


def run(
    spec: SweepSpec,
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    keep_trajectories: bool = False,
    progress: bool = True,
    echo: Any = print,
    view: Any = None,
) -> Any:
    """Run a sweep into ``out_dir`` and return its run table (a ``pyarrow.Table``, one row per run).

    Parameters
    ----------
    spec : SweepSpec
        The study and its parameter space.
    out_dir : path
        ``runs.parquet``, ``parts/``, ``sweep.json`` (and ``trajectories/`` with ``keep_trajectories``).
    workers : int, optional
        Local worker processes (default: all cores).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``): the same sweep on a cluster; failed
        tasks are retried and a lost worker's tasks rerun elsewhere.
    resume : bool
        Finish an interrupted sweep of the same spec: runs already in ``parts/`` are not redone.
    view : callable, optional
        ``view() -> v`` with ``v.add(rows)`` and ``v.close()``: a live view of the rows as they are
        collected here (:mod:`eqv.lab.sweep_rerun`); made once the directory is this sweep's (locked,
        manifest written), handed the rows of a resumed sweep's earlier runs first, closed at the end.
    """
    from eqv.lab.executor import check_workers

    check_workers(workers)  # before anything is expanded or written
    runs = expand(spec, progress=progress)
    d = Path(out_dir)
    _recognise(d, spec, resume)  # before anything is written into d (the lock file included)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(describe_os_error(exc, d)) from None
    lock = DirectoryLock(d / ".sweep.lock")
    lock.acquire(what=str(d))
    try:
        return _run_locked(spec, d, runs, workers, scheduler, resume, keep_trajectories, progress, echo, view)
    finally:
        lock.release()


def _run_locked(
    spec: SweepSpec,
    d: Path,
    runs: list[dict[str, Any]],
    workers: int | None,
    scheduler: str | None,
    resume: bool,
    keep_trajectories: bool,
    progress: bool,
    echo: Any,
    view: Any,
) -> Any:
    """:func:`run` once ``d`` is locked: the manifest, the runs not yet done, the run table."""
    from eqv.lab.executor import Executor
    from eqv.lab.studies import get
    from eqv.sim import STOP

    meta_path, parts = d / "sweep.json", d / "parts"
    doc = {
        "spec": spec.as_dict(),
        "runs": len(runs),
        "environment": environment(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    _recognise(d, spec, resume)  # again under the lock: another sweep may have started meanwhile
    write_text_atomic(meta_path, json.dumps(doc, indent=2, default=str))  # the manifest first: it names the dir
    parts.mkdir(exist_ok=True)
    done = _done_ids(parts) if resume else set()
    todo = [r for r in runs if r["run_id"] not in done]
    if done:
        echo(f"resuming: {len(done)} of {len(runs)} runs already done")
    traj_dir = str(d / "trajectories") if keep_trajectories else None
    live = view() if view is not None else None
    if live is not None and done:
        live.add(read_table_parts(parts).to_pylist())
    with Executor(workers=workers, scheduler=scheduler, on_signal="stop") as ex:
        size = spec.chunk or _chunk_size(len(todo), ex.workers, get(spec.study).run_batch is not None)
        chunks = [todo[i : i + size] for i in range(0, len(todo), size)]
        tasks = [(run_chunk, (spec.study, [_plain(r) for r in c], traj_dir)) for c in chunks]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(runs), initial=len(done), desc=f"sweep {spec.study}", unit="run")
        _collect(ex.map_unordered(tasks, stop=STOP), parts, live, bar)
    if live is not None:
        live.close()
    table = read_table_parts(parts)
    if STOP.is_set():
        echo(
            f"sweep stopped by {signal.Signals(STOP.signum).name}: {table.num_rows} of {len(runs)} runs kept in "
            f"{parts}; finish with --resume"
        )
        return table
    _write_table(d / "runs.parquet", table)
    return table


def _collect(results: Any, parts: Path, live: Any, bar: Any) -> None:
    """Each finished chunk's rows (as they come, from local workers or a cluster) into a part file,
    then to the live view and the progress bar."""
    n_ok = n_bad = 0
    for rows in results:
        if not rows:  # a chunk interrupted before its first run finished
            continue
        _write_part(parts, rows)
        if live is not None:
            live.add(rows)
        n_ok += sum(r["status"] == "ok" for r in rows)
        n_bad += sum(r["status"] != "ok" for r in rows)
        if bar is not None:
            bar.update(len(rows))
            bar.set_postfix(ok=n_ok, failed=n_bad)
    if bar is not None:
        bar.close()


def _recognise(d: Path, spec: SweepSpec, resume: bool) -> None:
    """Refuse an output directory that is not this sweep's: one holding another sweep (unless resuming
    the same spec), a malformed manifest, or a run table or parts without a manifest (``sweep.json``)."""
    meta_path, parts = d / "sweep.json", d / "parts"
    if meta_path.exists():
        old = read_manifest(meta_path)
        if not resume:
            raise InputError(f"{str(d)!r} already holds a sweep; use --resume to finish it or choose another --out")
        if old["spec"] != spec.as_dict():
            raise InputError(f"--resume: the spec differs from the one in {str(meta_path)!r}")
    elif (d / "runs.parquet").exists() or any(parts.glob("part-*.parquet")) or (d / "trajectories").exists():
        found = next(
            n for n, there in (
                ("runs.parquet", (d / "runs.parquet").exists()),
                ("parts/part-*.parquet", any(parts.glob("part-*.parquet"))),
                ("trajectories/", True),
            ) if there
        )  # fmt: skip
        raise InputError(
            f"{str(d)!r} holds {found} but no sweep.json: not a sweep this command can "
            f"{'resume' if resume else 'write into'} (its manifest is missing); choose another --out"
        )


def read_manifest(path: Path) -> dict[str, Any]:
    """A sweep's ``sweep.json``: a JSON object with its ``spec`` (an object); an unreadable or malformed
    manifest is an :class:`~eqv.errors.InputError` naming the file."""
    doc = schema.load_file(path, "the sweep manifest")
    if not isinstance(doc, dict) or not isinstance(doc.get("spec"), dict):
        raise InputError(f"the sweep manifest {str(path)!r} must be a JSON object with the sweep's 'spec'")
    return doc


def read_table_parts(parts: Path) -> Any:
    """One table from the part files in ``parts`` (sorted by run_id)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    return _concat([pq.read_table(p) for p in sorted(parts.glob("part-*.parquet"))], pa)


def _write_table(path: Path, table: Any) -> None:
    import pyarrow.parquet as pq

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(describe_os_error(exc, path)) from None


def _plain(r: dict[str, Any]) -> dict[str, Any]:
    return {"run_id": r["run_id"], "seed": r["seed"], "params": r["params"], "set": r["set"]}


def rerun_command(study: str, row: dict[str, Any]) -> str:
    """The ``eqv run`` command that reruns one sweep row alone (its overrides of the defaults)."""
    import shlex

    sets = json.loads(row.get("overrides") or "{}")
    args = " ".join(
        f"--set {shlex.quote(f'{k}={json.dumps(v, separators=(chr(44), chr(58)))}')}" for k, v in sets.items()
    )
    return f"eqv run {study} {args}".rstrip()
