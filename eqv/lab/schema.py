"""One schema for what a user hands the lab: study parameters and sweep specs.

Every parameter value (``eqv run --set``, a sweep's ``fixed``, ``grid`` values, ``--from`` rows and
``--random`` draws) and every sweep spec (a ``--spec`` file, or the one the CLI builds from its options)
is checked here, before anything runs or is written. A refusal is an :class:`~eqv.errors.InputError`
naming where the value came from (``--set K``, ``sweep spec 'x.json': grid.K[2]``, ``--from 'rows.csv'
row 3: K``), the field, what was expected and what was given.

Parameters
----------
A value must have its default's kind: a boolean; an integer (an integral float such as ``1e8`` is that
integer; ``2.7`` is refused); a finite real number (integers accepted); a list of finite numbers of the
default's shape; a string. Some parameters have a range or a set of choices (:data:`RANGES`,
:data:`CHOICES`), and ``inertia`` accepts 3 positive principal moments or a symmetric positive-definite
3x3 matrix, whichever form its default has (a study may declare another kind for a parameter:
``Study.param_kinds``, e.g. any finite 3x3 matrix for a study that classifies readings of an inertia).
NaN and infinities are refused everywhere.

Sweep specs
-----------
A spec is a JSON object with the keys of :data:`SPEC_FIELDS`; unknown keys, a key given twice in one
object, NaN / Infinity, and values of the wrong type are refused (naming the file and the key). ``grid``
is an object of non-empty lists, ``random`` an object of distribution strings (:func:`parse_distribution`),
``fixed`` an object of values, ``rows`` a list of objects, ``samples`` a positive integer, ``seed`` and
``chunk`` non-negative integers (``chunk`` 0: chosen from the runs and workers). A parameter may be set
by one of ``fixed``, ``grid``, ``random`` and the rows only: a key both fixed and swept (or swept twice)
is refused.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from eqv import validate as V
from eqv.errors import InputError

# ----------------------------------------------------------------------------- strict JSON


class _Duplicate(ValueError):
    pass


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _Duplicate(f"the key {k!r} appears twice in one object")
        out[k] = v
    return out


def _no_constant(name: str) -> Any:
    raise _Duplicate(f"{name} is not a number JSON allows (no NaN or Infinity)")


def loads(text: str, source: str) -> Any:
    """``json.loads`` that refuses duplicate keys and NaN / Infinity; errors name ``source`` (a phrase such
    as ``"sweep spec 'x.json'"``) and, for a syntax error, the line and column."""
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates, parse_constant=_no_constant)
    except _Duplicate as exc:
        raise InputError(f"{source}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{source} is not valid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})") from None


def load_file(path: str | Path, what: str) -> Any:
    """The strict JSON (:func:`loads`) of the file ``path``; ``what`` names it in errors (``"sweep spec"``)."""
    p = Path(path)
    source = f"{what} {str(p)!r}"
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"{source} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{source} could not be read: {exc}") from None
    return loads(text, source)


# ----------------------------------------------------------------------------- parameter values
@dataclass(frozen=True)
class Range:
    """A condition every entry of a numeric parameter meets, and how a message says it."""

    test: Callable[[float], bool]
    expected: str


POSITIVE = Range(lambda x: x > 0, "positive")
NONNEGATIVE = Range(lambda x: x >= 0, "non-negative")
FRACTION = Range(lambda x: 0 < x < 1, "in (0, 1)")

#: Ranges of parameters by name (every study's parameter of that name).
RANGES: dict[str, Range] = {
    **{
        k: POSITIVE
        for k in (
            "dt",
            "t_final",
            "tf",
            "record_every",
            "samples",
            "n_out",
            "nodes",
            "direct_intervals",
            "gradient_directions",
            "gradient_eps",
            "independent_tolerance",
            "delta_tol",
            "u_max",
            "h_bar",
            "servo_gain",
            "wheel_speed_limit",
            "l",
            "m",
        )
    },
    **{k: NONNEGATIVE for k in ("late_from", "track_after", "a_RW", "a_CMG", "mu")},
    "rtol": FRACTION,
}

#: Parameters whose value is one of a few words.
CHOICES: dict[str, tuple[str, ...]] = {
    "delta": ("eigen", "direct"),
    "penalty": ("g", "G"),
}


def _pyramid_reading(where: str, value: str) -> None:
    """A reading of the missing Fig 4.3 (:func:`eqv.vscmg.pyramid.reading`: 64 names and their aliases)."""
    from eqv.vscmg.pyramid import reading  # lazily: the VSCMG package imports MuJoCo

    try:
        reading(value)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


#: Parameters whose string value a function checks (``check(where, value)`` raises InputError).
STRING_CHECKS: dict[str, Callable[[str, str], None]] = {"pyramid": _pyramid_reading}

#: Kinds of parameters not told by their default: weights given as 0 / 1 are real numbers; an inertia is
#: 3 principal moments or a 3x3 matrix whichever form the default has.
KINDS: dict[str, str] = {"a_RW": "real", "a_CMG": "real", "inertia": "inertia"}

#: The kinds :func:`check_value` knows (besides those inferred from a default).
KIND_NAMES = ("bool", "int", "real", "str", "array", "inertia", "matrix3")


def _kind(key: str, default: Any, kinds: Mapping[str, str]) -> str:
    if key in kinds:
        return kinds[key]
    if key in KINDS:
        return KINDS[key]
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "real"
    if isinstance(default, str):
        return "str"
    if isinstance(default, (list, tuple)):
        return "array"
    return "any"


def _show(value: Any) -> str:
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def check_value(where: str, key: str, value: Any, default: Any, kinds: Mapping[str, str] | None = None) -> Any:
    """``value`` for the parameter ``key`` (default ``default``) checked and normalised (reals as float,
    arrays as lists of float); :class:`InputError` naming ``where`` otherwise."""
    kind = _kind(key, default, kinds or {})

    def bad(what: str) -> InputError:
        return InputError(f"{where}: expected a value like {_show(default)} ({what}), got {_show(value)}")

    if kind == "bool":
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise bad("a string")
        if key in CHOICES and value not in CHOICES[key]:
            raise InputError(f"{where}: expected one of {', '.join(map(repr, CHOICES[key]))}, got {value!r}")
        if key in STRING_CHECKS:
            STRING_CHECKS[key](where, value)
        return value
    if kind in ("int", "real"):
        if not _is_number(value) or not math.isfinite(float(value)):
            raise bad("a finite number" if kind == "real" else "an integer")
        if kind == "int":
            if float(value) != math.floor(float(value)):
                raise bad("an integer")
            out: Any = int(value)
        else:
            out = float(value)
        _check_range(where, key, [float(out)], value)
        return out
    if kind in ("array", "inertia", "matrix3"):
        arr = _numbers(value)
        if arr is None:
            raise bad("finite numbers")
        if not np.all(np.isfinite(arr)):
            raise bad("finite numbers, no NaN or infinity")
        if kind == "array":
            shape = np.shape(default)
            if arr.shape != shape:
                raise bad(f"{_describe_shape(shape)} finite numbers")
            _check_range(where, key, arr.ravel().tolist(), value)
            return arr.tolist()
        return _inertia(where, kind, arr, np.shape(default), value)
    return value


def _numbers(value: Any) -> np.ndarray | None:
    """``value`` as a float array when it is a (nested) list of real numbers, else None."""
    if not isinstance(value, (list, tuple)):
        return None
    try:
        arr = np.asarray(value, dtype=object)
    except ValueError:  # ragged
        return None
    if arr.dtype != object or not all(_is_number(x) for x in arr.ravel()):
        return None
    return arr.astype(float)


def _describe_shape(shape: tuple[int, ...]) -> str:
    return " x ".join(str(n) for n in shape) if len(shape) > 1 else str(shape[0]) if shape else "a scalar of"


def _check_range(where: str, key: str, entries: list[float], value: Any) -> None:
    rule = RANGES.get(key)
    if rule is not None and not all(rule.test(x) for x in entries):
        what = "every entry " if isinstance(value, (list, tuple)) else ""
        raise InputError(f"{where}: {what}must be {rule.expected}, got {_show(value)}")


def _inertia(where: str, kind: str, arr: np.ndarray, shape: tuple[int, ...], value: Any) -> list[Any]:
    """An inertia: 3 principal moments (positive) or a 3x3 matrix (symmetric positive definite; any finite
    3x3 for the kind ``matrix3``), returned in the default's form where both are possible (3 moments for a
    3x3 default become the diagonal matrix; a 3x3 matrix for a 3-moment default stays a matrix)."""
    if arr.shape not in ((3,), (3, 3)):
        raise InputError(
            f"{where}: expected 3 principal moments or a 3x3 matrix (kg m^2), got shape {arr.shape}: {_show(value)}"
        )
    if kind == "matrix3":
        if arr.shape == (3,):
            arr = np.diag(arr)
        return arr.tolist()
    if arr.shape == (3,) and not np.all(arr > 0):
        raise InputError(f"{where}: the principal moments must be positive, got {_show(value)}")
    try:
        full = V.spd3(arr, where)
    except InputError as exc:
        raise InputError(f"{exc} (an inertia is a symmetric positive-definite 3x3 matrix)") from None
    return full.tolist() if (arr.shape == (3, 3) or shape == (3, 3)) else arr.tolist()


def parameter(where: str, study: Any, key: str, value: Any) -> Any:
    """The value of ``study``'s parameter ``key`` checked (:func:`check_value`); an unknown key is refused
    naming the study's parameters."""
    if key not in study.params:
        raise InputError(
            f"{where}: study {study.name!r} has no parameter {key!r}; expected one of: {', '.join(study.params)}"
        )
    return check_value(where, key, value, study.params[key], getattr(study, "param_kinds", {}))


def parse_overrides(study: Any, assignments: Sequence[str], option: str = "--set") -> dict[str, Any]:
    """The study's parameters with ``KEY=VALUE`` overrides applied, each checked (:func:`parameter`).

    VALUE is JSON (``0.5``, ``[1, 2, 3]``, ``true``, ``1e8``) or a bare word for a string parameter.
    """
    params = dict(study.params)
    seen: set[str] = set()
    for item in assignments:
        if "=" not in item:
            raise InputError(f"{option} expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        where = f"{option} {key}"
        if key in seen:
            raise InputError(f"{where} is given twice; give each parameter once")
        seen.add(key)
        if key not in params:
            parameter(where, study, key, None)  # the unknown-key message
        try:
            value = loads(raw, where)
        except InputError:
            if not isinstance(params[key], str):
                raise InputError(
                    f"{where}: {raw!r} is not a valid value; expected JSON like {_show(params[key])}"
                ) from None
            value = raw
        params[key] = parameter(where, study, key, value)
    return params


# ----------------------------------------------------------------------------- distributions
_DIST = re.compile(
    r"^\s*(uniform|normal|loguniform|inertia)\s*\(\s*([^,]+)\s*,\s*([^)]+)\s*\)\s*$|^\s*(mrp_uniform|quat_uniform)\s*$"
)

DISTRIBUTIONS = "uniform(a, b), normal(mu, sigma), loguniform(a, b), inertia(lo, hi), mrp_uniform or quat_uniform"


@dataclass(frozen=True)
class Distribution:
    """A parsed ``--random`` distribution: its name, arguments (finite) and the parameter's shape."""

    name: str
    a: float = 0.0
    b: float = 0.0
    shape: tuple[int, ...] = ()
    integer: bool = False


def parse_distribution(where: str, dist: Any, key: str, default: Any) -> Distribution:
    """``dist`` (``"uniform(0, 1)"`` ...) for the parameter ``key`` checked: a known distribution with finite
    arguments that meet its conditions, drawing values of the parameter's shape."""
    if not isinstance(dist, str) or not (m := _DIST.match(dist)):
        raise InputError(f"{where}: {_show(dist)} is not a distribution; expected {DISTRIBUTIONS}")
    shape = np.shape(default)
    kind = _kind(key, default, {})
    if kind in ("bool", "str", "any"):
        raise InputError(f"{where}: {key} is not a numeric parameter (default {_show(default)}); it cannot be drawn")
    if m.group(4):
        if shape != (3 if m.group(4) == "mrp_uniform" else 4,):
            n = 3 if m.group(4) == "mrp_uniform" else 4
            raise InputError(f"{where}={dist}: the parameter has shape {shape}, the draw ({n},)")
        return Distribution(m.group(4), shape=shape)
    name = m.group(1)
    try:
        a, b = float(m.group(2)), float(m.group(3))
    except ValueError:
        raise InputError(f"{where}: the arguments of {dist!r} must be numbers") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise InputError(f"{where}: the arguments of {dist!r} must be finite numbers")
    if name in ("uniform", "loguniform", "inertia") and not a < b:
        raise InputError(f"{where}: {name}(a, b) needs a < b, got {dist!r}")
    if name == "uniform" and not math.isfinite(b - a):
        raise InputError(f"{where}: uniform(a, b) needs b - a to be a finite number, got {dist!r}")
    if name in ("loguniform", "inertia") and a <= 0:
        raise InputError(f"{where}: {name}(a, b) needs 0 < a, got {dist!r}")
    if name == "normal" and b < 0:
        raise InputError(f"{where}: normal(mu, sigma) needs sigma >= 0, got {dist!r}")
    if name == "inertia" and shape not in ((3,), (3, 3)):
        raise InputError(f"{where}=inertia(...) needs a 3-vector or 3x3 parameter, the default has shape {shape}")
    return Distribution(name, a, b, shape, integer=kind == "int")


# ----------------------------------------------------------------------------- sweep specs
#: The keys of a sweep spec file and the type each must have.
SPEC_FIELDS: dict[str, str] = {
    "study": "a study name (string)",
    "fixed": "an object {KEY: value}",
    "grid": "an object {KEY: [values]}",
    "random": "an object {KEY: distribution}",
    "samples": "a positive integer",
    "seed": "a non-negative integer",
    "rows": "a list of objects {KEY: value}",
    "chunk": "a non-negative integer (0: chosen from the runs and workers)",
    "from": "a rows file beside the spec (.csv, .parquet or .json)",
    "description": "a string",
    "question": "a string",
}

#: How each field is named when the spec was built from the CLI's options.
_OPTIONS = {
    "study": "STUDY",
    "fixed": "--set",
    "grid": "--grid",
    "random": "--random",
    "samples": "--samples",
    "seed": "--seed",
    "rows": "--from",
    "chunk": "chunk",
}


def field_name(source: str, field: str, key: str | int | None = None) -> str:
    """How a message names a spec field: ``sweep spec 'x.json': grid.K`` for a file, ``--grid K`` else."""
    if source:
        tail = "" if key is None else (f"[{key}]" if isinstance(key, int) else f".{key}")
        return f"sweep spec {source!r}: {field}{tail}"
    return _OPTIONS.get(field, field) + ("" if key is None else (f" row {key}" if isinstance(key, int) else f" {key}"))


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def check_spec_fields(fields: Mapping[str, Any], source: str = "") -> None:
    """The type of every field of a sweep spec (a file's object, or a :class:`~eqv.lab.sweep.SweepSpec`'s
    fields): unknown keys and wrongly typed values refused, naming ``source`` (the file) and the field."""
    where = f"sweep spec {source!r}" if source else "the sweep"
    unknown = sorted(set(fields) - set(SPEC_FIELDS))
    if unknown:
        raise InputError(f"{where} has unknown keys {unknown}; expected keys among: {', '.join(SPEC_FIELDS)}")
    if source and "study" not in fields:
        raise InputError(f"{where} must name its 'study'")

    def bad(field: str, value: Any) -> InputError:
        return InputError(f"{field_name(source, field)}: expected {SPEC_FIELDS[field]}, got {_show(value)}")

    for field, value in fields.items():
        if field in ("study", "description", "question", "from"):
            if not isinstance(value, str) or (field in ("study", "from") and not value):
                raise bad(field, value)
        elif field in ("fixed", "grid", "random"):
            if not isinstance(value, dict):
                raise bad(field, value)
            for k, v in value.items():
                if field == "grid" and (not isinstance(v, list) or not v):
                    raise InputError(f"{field_name(source, field, k)}: expected a non-empty JSON list, got {_show(v)}")
                if field == "random" and not isinstance(v, str):
                    raise InputError(f"{field_name(source, field, k)}: expected a distribution: {DISTRIBUTIONS}")
        elif field == "rows":
            if not isinstance(value, list):
                raise bad(field, value)
            for i, r in enumerate(value):
                if not isinstance(r, dict):
                    raise InputError(
                        f"{field_name(source, field, i)}: expected an object {{KEY: value}}, got {_show(r)}"
                    )
        elif field == "samples":
            if not _integer(value) or value < 1:
                raise bad(field, value)
        elif field in ("seed", "chunk"):
            if not _integer(value) or value < 0:
                raise bad(field, value)


def check_conflicts(
    fixed: Mapping[str, Any],
    grid: Mapping[str, Any],
    random: Mapping[str, Any],
    rows: Sequence[Mapping[str, Any]],
    source: str = "",
) -> None:
    """A parameter is set by one of fixed, grid, random and the rows only."""
    owners: dict[str, str] = {}
    for field, keys in (
        ("fixed", fixed),
        ("grid", grid),
        ("random", random),
        ("rows", {k: 0 for r in rows for k in r}),
    ):
        for k in keys:
            if k in owners:
                other = f"{owners[k]}.{k}" if source else field_name("", owners[k], k)
                raise InputError(
                    f"{field_name(source, field, k)}: {k!r} is also set by {other}; "
                    "a parameter is either fixed or swept (by one of grid, random and rows)"
                )
            owners[k] = field
