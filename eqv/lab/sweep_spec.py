"""A sweep's spec: a study and its parameter space, checked, and its expansion into runs.

A :class:`SweepSpec` names a study and its parameter space: fixed overrides (``--set``), a cartesian
grid (``--grid KEY=JSON_LIST``), Monte Carlo draws (``--random KEY=DIST`` with ``samples`` and
``seed``) and explicit rows (``--from FILE``: CSV, Parquet or JSON). Every run is the study's own run
with those parameters, so every row has the study's metrics, verifications and claims.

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
import signal
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from eqv.errors import InputError, RunInterrupted
from eqv.lab import schema

#: Most runs a sweep may have. Its runs are expanded in memory before the first is submitted (about
#: 2.5 kB and 40-80 us each for mrp-tumble on the 2-core development machine: 2.5 GB and about a minute at
#: the cap, with a progress bar); a larger study is several sweeps.
MAX_RUNS = 1_000_000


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
