"""``vscmg-pyramid-score``: every reading of the missing Fig 4.3 scored against the statements of 4.3.1-4.3.2.

For each reading of :mod:`eqv.vscmg.pyramid` the study makes the runs of the Chapter IV studies (velocity
law, CMG SRSL and acceleration law of 4.3.1; the six null motions of 4.3.2 and their dashed runs) with the
registered parameters, and measures every statement of :mod:`eqv.lab.studies.chapter4_text` on them: a
reading's score is the number of statements that hold. Readings whose spin axes and gimbal-axis lines
coincide at gamma0 of 4.3.1 make the same physical 4.3.1 runs (:func:`eqv.vscmg.pyramid.physical_key`),
which are run once and shared; the null motions, whose targets are angles, are run for every reading.

The metrics hold the whole table (``statements``: reading -> statement -> holds; ``scores``; ``misses``) and
its markdown (``table_md``, ``statements_md``), which docs/pyramid.md shows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from eqv.errors import InputError
from eqv.lab.format import fmt
from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.chapter4 import NUMERICS, TextRuns
from eqv.lab.studies.registry import Check, Context, Row, Study, StudyResult, param, register
from eqv.sim import Trajectory
from eqv.vscmg import gimbal_frames
from eqv.vscmg.pyramid import PyramidReading, all_readings, physical_key, reading
from viz.figures import FigureSpec, Panel, of_runs


@dataclass(frozen=True)
class Params:
    """vscmg-pyramid-score's parameters: which readings to score, and how long the Chapter IV runs last."""

    readings: str = param("all", "pyramid readings to score: all, or comma-separated names (eqv.vscmg.pyramid)")
    t_final_scale: float = param(1.0, "multiplies every run's registered t_final, in (0, 1] (1: as registered)")


#: The runs the statements need.
ALL_RUNS = tuple(sorted({k for st in text.STATEMENTS for k in st.needs}))
_RUNS_431 = ("vel", "cmg", "acc")


def _readings(spec: Any) -> list[PyramidReading]:
    if spec == "all":
        return list(all_readings())
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(f"parameter readings must be 'all' or comma-separated reading names, got {spec!r}")
    out = [reading(n.strip()) for n in spec.split(",")]
    if len(set(out)) != len(out):
        raise InputError(f"parameter readings names a reading twice: {spec!r}")
    return out


def _key_431(tr: TextRuns) -> tuple[float, ...]:
    p = tr.params("vscmg-velocity")
    gs, _, _ = gimbal_frames(tr.plant.params, np.radians(np.asarray(p["gamma0_deg"], float)))
    return physical_key(tr.plant.params.g_g, gs)


def _table_md(names: list[str], scores: dict[str, int], misses: dict[str, list[str]], default: str) -> str:
    total = len(text.STATEMENTS)
    lines = ["| reading | score | statements not met |", "|---|---|---|"]
    for n in sorted(names, key=lambda x: (-scores[x], names.index(x))):
        mark = " (default)" if n == default else ""
        lines.append(f"| `{n}`{mark} | {scores[n]}/{total} | {', '.join(misses[n]) or 'none'} |")
    return "\n".join(lines)


def _statements_md(holds: dict[str, dict[str, bool]], details: dict[str, dict[str, str]], default: str | None) -> str:
    n = len(holds)
    head = "| statement | where | the text | criterion | readings meeting it |"
    lines = [head + (" default: measured |" if default else ""), "|---|---|---|---|---|" + ("---|" if default else "")]
    for st in text.STATEMENTS:
        met = sum(h[st.key] for h in holds.values())
        quote, crit = (fmt(x, markdown=True) for x in (f'"{st.quote}"', st.criterion))
        row = f"| `{st.key}` | {st.ref} | {quote} | {crit} | {met}/{n} |"
        if default:
            mark = "yes" if holds[default][st.key] else "no"
            row += f" {mark}: {fmt(details[default][st.key], markdown=True)} |"
        lines.append(row)
    return "\n".join(lines)


def run_score(params: dict[str, Any], ctx: Context) -> StudyResult:
    readings = _readings(params["readings"])
    scale = float(params["t_final_scale"])
    if not (np.isfinite(scale) and 0 < scale <= 1):
        raise InputError(f"parameter t_final_scale must be in (0, 1], got {params['t_final_scale']!r}")
    quiet = Context(progress=False)
    holds: dict[str, dict[str, bool]] = {}
    details: dict[str, dict[str, str]] = {}
    shared: dict[tuple[float, ...], dict[str, dict[str, np.ndarray]]] = {}
    keys: dict[str, tuple[float, ...]] = {}
    default = reading(NUMERICS["pyramid"]).name
    shown = next((r for r in readings if r.name == default), readings[0])
    shown_runs: dict[str, Trajectory] = {}
    for rd in readings:
        tr = TextRuns(rd.name, quiet, t_final_scale=scale)
        key = keys[rd.name] = _key_431(tr)
        if key in shared:
            tr.done.update(shared[key])
        R = tr.bundle(ALL_RUNS)
        shared.setdefault(key, {k: tr.done[k] for k in _RUNS_431})
        holds[rd.name], details[rd.name] = {}, {}
        for st in text.STATEMENTS:
            res = text.evaluate(st, R)
            assert res is not None  # every run was made
            holds[rd.name][st.key], details[rd.name][st.key] = res
        if rd is shown:
            r1 = R.runs["null1"]
            shown_runs = {
                "vscmg": Trajectory.of("vscmg", r1["t"], gamma=r1["gamma"], delta=r1["delta"]),
                "cmg": Trajectory.of("cmg", r1["t"], delta=R.runs["null1_cmg"]["delta"]),
            }
    names = [r.name for r in readings]
    scores = {n: int(sum(holds[n].values())) for n in names}
    misses = {n: [k for k, v in holds[n].items() if not v] for n in names}
    best = max(scores.values())
    best_names = [n for n in names if scores[n] == best]
    physical = len(set(keys.values()))
    m: dict[str, Any] = {
        "statements_total": len(text.STATEMENTS),
        "readings_scored": len(names),
        "distinct_431_configurations": physical,
        "t_final_scale": scale,
        "scores": scores,
        "best_score": best,
        "best_readings": best_names,
        "default_reading": default,
        "misses": misses,
        "statements": holds,
        "details": details,
        "table_md": _table_md(names, scores, misses, default),
        "statements_md": _statements_md(holds, details, default if default in holds else None),
    }
    checks = [
        Check(
            "every statement measured for every reading",
            all(len(h) == len(text.STATEMENTS) for h in holds.values()),
            f"{len(text.STATEMENTS)} statements x {len(names)} readings ({physical} distinct physical 4.3.1 starts)",
        )
    ]
    if default in scores:
        checks.append(
            Check(
                "the default pyramid is the best-scoring reading",
                scores[default] == best,
                f"default {default}: {scores[default]}/{len(text.STATEMENTS)}; best {best} by {best_names}",
            )
        )
    rows = [
        Row(
            f"`{n}`" + (" (default)" if n == default else ""),
            f"{scores[n]}/{len(text.STATEMENTS)}",
            None,
            ", ".join(misses[n]) or "all met",
        )
        for n in sorted(names, key=lambda x: (-scores[x], names.index(x)))
    ]
    return StudyResult(
        metrics=m, reference={"fig_4_3": "missing"}, checks=checks, runs=shown_runs, rows=rows, main="vscmg"
    )


register(
    Study(
        name="vscmg-pyramid-score",
        cost=600.0,  # s on the 2-core development machine (scheduling only): 504-671 s measured
        on_demand=True,  # 64 readings x the Chapter IV runs: eqv run vscmg-pyramid-score
        quick={"readings": "reference,axis-lh-++++", "t_final_scale": 0.1},
        ref="4.3.1, 4.3.2, Fig 4.3 (missing), Table 4.1",
        summary="every reading of the missing pyramid figure scored against the statements of 4.3.1-4.3.2",
        params=Params(),
        run=run_score,
        figures=(
            FigureSpec(
                "4.7",
                "VSCMG Null Motion Simulation No. 1 (default reading)",
                (
                    Panel("gimbal angles gamma", (("vscmg", "gamma"),), "gamma (deg)", "deg"),
                    Panel("determinant delta", of_runs("delta", "vscmg", "cmg"), "delta"),
                ),
            ),
        ),
    )
)
