"""``eqv report DIR``: REPORT.md from every ``DIR/NAME/results.json`` the study runner wrote.

For each study: the dissertation's claim (its reference numbers), our measured numbers side by
side, each check's pass/fail with its detail, and links to the study's figures and recording.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from eqv.lab.format import fmt as _fmt
from eqv.lab.rundir import write_text_atomic

_REQUIRED = ("study", "checks")


def fmt(value: Any) -> str:
    """A Markdown table cell (:func:`eqv.lab.format.fmt` with Markdown escaping)."""
    return _fmt(value, markdown=True)


def _ref_key(res: dict[str, Any]) -> tuple:
    """Sort by the dissertation section number at the start of ``dissertation_ref`` (e.g. 2.3.4.1)."""
    m = re.match(r"\s*(\d+(?:\.\d+)*)", str(res.get("dissertation_ref", "")))
    nums = tuple(int(x) for x in m.group(1).split(".")) if m else (99,)
    return nums, str(res.get("study", ""))


def _validate(res: Any) -> None:
    """Raise ValueError naming what is malformed in one ``results.json`` document."""
    if not isinstance(res, dict) or any(k not in res for k in _REQUIRED):
        raise ValueError(f"expected an object with keys {list(_REQUIRED)}")
    checks = res.get("checks")
    if not isinstance(checks, list) or not all(isinstance(c, dict) and {"name", "passed"} <= set(c) for c in checks):
        raise ValueError("'checks' must be a list of objects with 'name' and 'passed'")
    rows = res.get("rows", [])
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "quantity" in r for r in rows):
        raise ValueError("'rows' must be a list of objects with 'quantity'")
    for key in ("reference", "metrics", "params"):
        if key in res and not isinstance(res[key], dict):
            raise ValueError(f"{key!r} must be an object")
    if "figures" in res and not isinstance(res["figures"], list):
        raise ValueError("'figures' must be a list of file names")


def load_results(runs_dir: Path) -> tuple[list[tuple[Path, dict[str, Any]]], list[str]]:
    """(directory, results) for every readable ``*/results.json``, plus one line per unreadable one."""
    found, errors = [], []
    for f in sorted(Path(runs_dir).glob("*/results.json")):
        try:
            res = json.loads(f.read_text())
            _validate(res)
            found.append((f.parent, res))
        except (OSError, ValueError) as exc:
            errors.append(f"{f.parent.name}/results.json could not be read: {exc}")
    found.sort(key=lambda item: _ref_key(item[1]))
    return found, errors


def _section(d: Path, res: dict[str, Any], runs_dir: Path) -> list[str]:
    name = res.get("study", d.name)
    rel = d.relative_to(runs_dir).as_posix()
    ok, n = _checks(res)
    out = [f"## {name}", ""]
    if res.get("summary"):
        out += [fmt(res["summary"]), ""]
    out += [
        f"Dissertation: {res.get('dissertation_ref', '—')}. "
        f"Checks passed: {ok}/{n}. Wall time: {fmt(res.get('wall_time_s'))} s.",
        "",
    ]
    if res.get("error"):
        reached = f" (reached t = {fmt(res['t_reached'])} s)" if res.get("t_reached") is not None else ""
        out += [f"**The run is {res.get('status', 'failed')}**{reached}: {fmt(res['error'])}", ""]
    for e in res.get("write_errors") or []:
        out += [f"- write problem: {fmt(e)}"]
    ref = res.get("reference") or {}
    if ref:
        out += ["**The dissertation's claim**", ""]
        out += [f"- {k}: {fmt(v)}" for k, v in ref.items()]
        out.append("")
    rows = res.get("rows") or []
    if rows:
        out += [
            "**Ours next to the dissertation's**",
            "",
            "| quantity | ours | dissertation | note |",
            "|---|---|---|---|",
        ]
        out += [
            f"| {fmt(r.get('quantity'))} | {fmt(r.get('ours'))} | {fmt(r.get('dissertation'))} | "
            f"{fmt(r.get('note') or '')} |"
            for r in rows
        ]
        out.append("")
    elif res.get("metrics"):
        out += ["**Measured**", ""] + [f"- {k}: {fmt(v)}" for k, v in res["metrics"].items()] + [""]
    checks = res.get("checks") or []
    ver = [c for c in checks if c.get("kind", "verification") == "verification"]
    cla = [c for c in checks if c.get("kind") == "claim"]
    lim = [c for c in checks if c.get("kind") == "limit"]
    if ver:
        out += ["**Verifications** (our implementation)", "", "| | verification | detail |", "|---|---|---|"]
        out += [
            f"| {'PASS' if c.get('passed') else '**FAIL**'} | {fmt(c.get('name'))} | {fmt(c.get('detail'))} |"
            for c in ver
        ]
        out.append("")
    if cla:
        out += [
            "**Claims** (the dissertation's statements, measured)",
            "",
            "| status | claim | reference | our measurement |",
            "|---|---|---|---|",
        ]
        out += [
            f"| {_claim_status(c)} | {fmt(c.get('name'))} | {fmt(c.get('ref'))} | {fmt(c.get('detail'))} |" for c in cla
        ]
        out.append("")
    if lim:
        out += [
            "**Limits** (physical limits we assume; reported, never a failure)",
            "",
            "| status | limit | detail |",
            "|---|---|---|",
        ]
        out += [f"| {fmt(c.get('status'))} | {fmt(c.get('name'))} | {fmt(c.get('detail'))} |" for c in lim]
        out.append("")
    listed = [d / f for f in res.get("figures") or [] if (d / f).is_file()]
    figs = listed or sorted(
        d.glob("fig*.png"), key=lambda p: [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", p.name)]
    )
    if figs:
        out += ["**Figures**", ""] + [f"![{p.stem}]({rel}/{p.name})" for p in figs] + [""]
    rrd = d / "recording.rrd"
    if rrd.is_file():
        out += [
            f"**Recording**: [{rel}/recording.rrd]({rel}/recording.rrd) "
            f"({rrd.stat().st_size / 1e6:.1f} MB; open with `eqv view {rel}/recording.rrd`)",
            "",
        ]
    params = res.get("params")
    if params:
        out += [
            "<details><summary>parameters</summary>",
            "",
            "```json",
            json.dumps(params, indent=1),
            "```",
            "",
            "</details>",
            "",
        ]
    return out


def _claim_status(c: dict[str, Any]) -> str:
    status, expected = c.get("status", "?"), c.get("expected", "reproduced")
    return str(status) if status == expected else f"**CHANGED: {status}** (expected {expected})"


def _is_ok(c: dict[str, Any]) -> bool:
    if c.get("kind") == "limit":
        return True
    if c.get("kind", "verification") == "verification":
        return bool(c.get("passed"))
    return c.get("status") == c.get("expected", "reproduced")


def _evidence(c: dict[str, Any]) -> str:
    """Links to the sweep (and its summary) behind a claim's verdict, relative to the repository."""
    links = [e.strip() for e in str(c.get("evidence") or "").split(",") if e.strip()]
    return " ".join(f"[{Path(e).name}]({e})" for e in links)


def _claims_table(found: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    """One table of every claim of every study: claim, reference, our measurement, status, why."""
    lines = [
        "## Claims of the dissertation",
        "",
        "Each claim is a statement of the dissertation measured by our program: *reproduced*, *not "
        "reproduced* or *not evaluable*; each study declares the status it expects, with the reason when "
        "that is not *reproduced*. A claim whose status changes is marked CHANGED (and `eqv run` exits 1).",
        "",
        "| study | claim | reference | our measurement | status | why | evidence |",
        "|---|---|---|---|---|---|---|",
    ]
    n = 0
    for _, res in found:
        for c in res.get("checks") or []:
            if c.get("kind") == "claim":
                n += 1
                lines.append(
                    f"| {fmt(res.get('study'))} | {fmt(c.get('name'))} | {fmt(c.get('ref'))} | "
                    f"{fmt(c.get('detail'))} | {_claim_status(c)} | {fmt(c.get('why') or '')} | {_evidence(c)} |"
                )
    return lines + [""] if n else []


def _status(res: dict[str, Any]) -> str:
    ok, n = _checks(res)
    status = res.get("status", "complete")
    if status != "complete" or res.get("error"):
        return f"**{str(status).upper()}**"
    return "no checks" if n == 0 else "PASS" if ok == n else "**FAIL**"


def _checks(res: dict[str, Any]) -> tuple[int, int]:
    checks = res.get("checks") or []
    return sum(_is_ok(c) for c in checks), len(checks)


def write_report(runs_dir: str | Path) -> tuple[Path, list[str]]:
    """Write ``runs_dir/REPORT.md`` from the ``results.json`` of each study directory.

    Returns its path and one line per ``results.json`` that could not be read or is malformed
    (the report lists them too; the CLI exits 1 when there is any).
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ValueError(f"expected a directory of study runs (DIR/NAME/results.json), got {str(runs_dir)!r}")
    found, errors = load_results(runs_dir)
    if not found and not errors:
        raise ValueError(f"no study results in {str(runs_dir)!r}: expected DIR/NAME/results.json (run `eqv run`)")
    lines = [
        "# Reproduction report",
        "",
        "Schaub (1998), *Novel Coordinates for Nonlinear Multibody Motion with Applications to Spacecraft "
        "Dynamics and Control*, reproduced on MuJoCo. First every claim of the dissertation with our "
        "measurement and its status; then one section per study: the dissertation's numbers next to ours, "
        "the verifications of our implementation, the claims, figures and the Rerun recording.",
        "",
    ]
    lines += _claims_table(found)
    lines += [
        "## Studies",
        "",
        "| study | dissertation | verifications and claims as expected | status | wall time (s) |",
        "|---|---|---|---|---|",
    ]
    for d, res in found:
        ok, n = _checks(res)
        anchor = re.sub(r"[^a-z0-9 -]", "", str(res["study"]).lower()).replace(" ", "-")
        lines.append(
            f"| [{res['study']}](#{anchor}) | {fmt(res.get('dissertation_ref'))} | {ok}/{n} | "
            f"{_status(res)} | {fmt(res.get('wall_time_s'))} |"
        )
    lines.append("")
    if errors:
        lines += ["**Unreadable results**", ""] + [f"- {e}" for e in errors] + [""]
    for d, res in found:
        lines += _section(d, res, runs_dir)
    path = runs_dir / "REPORT.md"
    write_text_atomic(path, "\n".join(lines).rstrip() + "\n")
    return path, errors


__all__ = ["write_report", "load_results", "fmt"]
