"""``eqv report DIR``: REPORT.md from every ``DIR/NAME/results.json`` the study runner wrote.

For each study: the dissertation's claim (its reference numbers), our measured numbers side by
side, each check's pass/fail with its detail, and links to the study's figures and recording.

Nothing is shown that was not checked. Each run directory is verified against its
``manifest.json`` (every file present with the SHA-256 written at commit; ``results.json``, the
manifest and the trajectory with one ``run_id``; :func:`eqv.lab.manifest.verify`): a run whose files
are missing, changed or from another run is listed with those problems and none of its numbers,
checks or figures (status FILES CHANGED); a run written before manifests is shown, marked
*unverified (no manifest)*. Hidden directories (a writer's ``.NAME.tmp-*``) are not studies; a run
that did not complete kept beside a complete one (``NAME.STATUS-RUNID``) is listed under that
study. A ``results.json`` that cannot be read (malformed, nested too deeply) is named and the other
studies are reported. Names and text are escaped for Markdown.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any
from urllib.parse import quote

from eqv.errors import InputError
from eqv.lab import manifest
from eqv.lab.format import fmt as _fmt
from eqv.lab.rundir import ATTEMPT, write_text_atomic

_REQUIRED = ("study", "checks")


def fmt(value: Any) -> str:
    """A Markdown table cell (:func:`eqv.lab.format.fmt` with Markdown escaping)."""
    return _fmt(value, markdown=True)


def md_name(value: Any) -> str:
    """A name (a study, a file) for a heading, a link text or a cell: one line, every Markdown
    metacharacter escaped, so that it reads as the name and adds no structure."""
    text = " ".join(str(value).split())
    return re.sub(r"([\\`*{}\[\]<>()#+!|~])", r"\\\1", text)  # not "_": intraword, it is no emphasis


def _code(value: Any) -> str:
    """Text for inside a code span: one line, no backtick (which would end it)."""
    return " ".join(str(value).split()).replace("`", "'")


def _link(path: str) -> str:
    """A relative link target (percent-encoded: spaces and parentheses cannot end it early)."""
    return quote(path)


def _ref_key(res: dict[str, Any]) -> tuple:
    """Sort by the dissertation section number at the start of ``dissertation_ref`` (e.g. 2.3.4.1)."""
    m = re.match(r"\s*(\d+(?:\.\d+)*)", str(res.get("dissertation_ref", "")))
    nums = tuple(int(x) for x in m.group(1).split(".")) if m else (99,)
    return nums, str(res.get("study", ""))


def _validate(res: Any) -> None:
    """Raise ValueError naming what is malformed in one ``results.json`` document."""
    if not isinstance(res, dict) or any(k not in res for k in _REQUIRED):
        raise InputError(f"expected an object with keys {list(_REQUIRED)}")
    if not isinstance(res["study"], str):
        raise InputError("'study' must be a string")
    checks = res.get("checks")
    if not isinstance(checks, list) or not all(isinstance(c, dict) and {"name", "passed"} <= set(c) for c in checks):
        raise InputError("'checks' must be a list of objects with 'name' and 'passed'")
    rows = res.get("rows", [])
    if not isinstance(rows, list) or not all(isinstance(r, dict) and "quantity" in r for r in rows):
        raise InputError("'rows' must be a list of objects with 'quantity'")
    for key in ("reference", "metrics", "params"):
        if key in res and not isinstance(res[key], dict):
            raise InputError(f"{key!r} must be an object")
    if "figures" in res and not (isinstance(res["figures"], list) and all(isinstance(f, str) for f in res["figures"])):
        raise InputError("'figures' must be a list of file names")
    if "write_errors" in res and not isinstance(res["write_errors"], list):
        raise InputError("'write_errors' must be a list")


def _read(f: Path) -> dict[str, Any]:
    """One ``results.json``, checked; ``ValueError`` / ``OSError`` naming what is wrong."""
    try:
        res = json.loads(f.read_text())
    except RecursionError:
        raise InputError("nested too deeply to be a study's results") from None
    _validate(res)
    return res


def _is_study_dir(d: Path) -> bool:
    """A study's run directory: not hidden (a writer's temporary), not a run kept beside one."""
    return d.is_dir() and not d.name.startswith(".") and ATTEMPT.match(d.name) is None


def load_results(runs_dir: Path) -> tuple[list[tuple[Path, dict[str, Any]]], list[str]]:
    """(directory, results) for every readable ``NAME/results.json`` of a study directory (not a hidden
    one, not a run kept beside one), plus one line per unreadable one."""
    found, errors = [], []
    for f in sorted(Path(runs_dir).glob("*/results.json")):
        if not _is_study_dir(f.parent):
            continue
        try:
            found.append((f.parent, _read(f)))
        except (OSError, ValueError) as exc:
            errors.append(f"{f.parent.name}/results.json could not be read: {exc}")
    found.sort(key=lambda item: _ref_key(item[1]))
    return found, errors


def _attempts(runs_dir: Path) -> dict[str, list[str]]:
    """Per study directory name, one Markdown line per run kept beside it (``NAME.STATUS-RUNID``)."""
    out: dict[str, list[str]] = {}
    for d in sorted(p for p in Path(runs_dir).iterdir() if p.is_dir()):
        m = ATTEMPT.match(d.name)
        if m is None:
            continue
        try:
            res = _read(d / "results.json")
            error = res.get("error") or "; ".join(str(e) for e in res.get("write_errors") or [])
        except (OSError, ValueError) as exc:
            error = f"results.json could not be read: {exc}"
        why = f": {fmt(str(error)[:200])}" if error else ""
        out.setdefault(m.group("name"), []).append(
            f"- [{md_name(d.name)}]({_link(d.name)}/) ({m.group('status')}{why})"
        )
    return out


def _section(d: Path, res: dict[str, Any], runs_dir: Path, v: manifest.Verification, attempts: list[str]) -> list[str]:
    """The Markdown lines of one study's section of REPORT.md."""
    out = [f"## {md_name(res['study'])}", ""]
    if attempts:
        out += ["Runs that did not complete, kept beside this one:", ""] + attempts + [""]
    if not v.trusted:
        out += [
            "**The files of this run do not match what was committed**, so none of its numbers, checks or "
            f"figures are shown; rerun it (`eqv run {_code(res['study'])}`):",
            "",
        ]
        return out + [f"- {fmt(p)}" for p in v.problems] + [""]
    out += _section_head(res, v) + _section_numbers(res) + _section_checks(res)
    return out + _section_files(d, res, d.relative_to(runs_dir).as_posix(), v) + _section_params(res)


def _section_head(res: dict[str, Any], v: manifest.Verification) -> list[str]:
    """Summary, reference, checks passed, wall time, file notes, the run's error and write problems."""
    ok, n = _checks(res)
    out = [fmt(res["summary"]), ""] if res.get("summary") else []
    out += [
        f"Dissertation: {fmt(res.get('dissertation_ref', '—'))}. "
        f"Checks passed: {ok}/{n}. Wall time: {fmt(res.get('wall_time_s'))} s. Files: {v.summary()}.",
        "",
    ]
    out += [f"- note: {fmt(note)}" for note in v.notes] + ([""] if v.notes else [])
    if res.get("error"):
        reached = f" (reached t = {fmt(res['t_reached'])} s)" if res.get("t_reached") is not None else ""
        out += [f"**The run is {res.get('status', 'failed')}**{reached}: {fmt(res['error'])}", ""]
    for e in res.get("write_errors") or []:
        out += [f"- write problem: {fmt(e)}"]
    return out


def _section_numbers(res: dict[str, Any]) -> list[str]:
    """The dissertation's reference numbers, then ours beside them (or the bare metrics)."""
    out: list[str] = []
    ref = res.get("reference") or {}
    if ref:
        out += ["**The dissertation's claim**", ""]
        out += [f"- {fmt(k)}: {fmt(value)}" for k, value in ref.items()]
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
        out += ["**Measured**", ""] + [f"- {fmt(k)}: {fmt(value)}" for k, value in res["metrics"].items()] + [""]
    return out


def _section_checks(res: dict[str, Any]) -> list[str]:
    """The tables of verifications, claims and limits."""
    out: list[str] = []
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
    return out


def _section_files(d: Path, res: dict[str, Any], rel: str, v: manifest.Verification) -> list[str]:
    """Links to the run's figures and recording (only files committed with the run)."""

    def checked(f: str) -> bool:  # a file of the run: committed with it (or no manifest to say)
        return (d / f).is_file() and (not v.manifest or f in v.listed)

    out: list[str] = []
    listed = [d / f for f in res.get("figures") or [] if checked(f)]
    figs = listed or sorted(
        (p for p in d.glob("fig*.png") if checked(p.name)),
        key=lambda p: [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", p.name)],
    )
    if figs:
        out += ["**Figures**", ""] + [f"![{md_name(p.stem)}]({_link(f'{rel}/{p.name}')})" for p in figs] + [""]
    rrd = d / "recording.rrd"
    if checked(rrd.name):
        out += [
            f"**Recording**: [{md_name(rel)}/recording.rrd]({_link(rel)}/recording.rrd) "
            f"({rrd.stat().st_size / 1e6:.1f} MB; open with `eqv view {_code(rel)}/recording.rrd`)",
            "",
        ]
    return out


def _section_params(res: dict[str, Any]) -> list[str]:
    """The run's parameters, folded."""
    params = res.get("params")
    if not params:
        return []
    return [
        "<details><summary>parameters</summary>",
        "",
        "```json",
        json.dumps(params, indent=1),
        "```",
        "",
        "</details>",
        "",
    ]


def _claim_status(c: dict[str, Any]) -> str:
    status, expected = c.get("status", "?"), c.get("expected", "reproduced")
    return str(status) if status == expected else f"**CHANGED: {status}** (expected {expected})"


def _is_ok(c: dict[str, Any]) -> bool:
    if c.get("kind") == "limit":
        return True
    if c.get("kind", "verification") == "verification":
        return bool(c.get("passed"))
    return c.get("status") == c.get("expected", "reproduced")


REPOSITORY = Path(__file__).resolve().parents[2]
"""The repository root: a claim's ``evidence`` (e.g. ``sweeps/x.json``) is a path relative to it."""


def _evidence(c: dict[str, Any], runs_dir: Path) -> str:
    """Links to the sweep (and its summary) behind a claim's verdict: the ``evidence`` paths are relative to
    the repository, the links relative to the report in ``runs_dir`` (wherever that is)."""
    links = [e.strip() for e in str(c.get("evidence") or "").split(",") if e.strip()]
    base = Path(os.path.relpath(REPOSITORY, Path(runs_dir).resolve()))
    return " ".join(f"[{md_name(Path(e).name)}]({_link((base / e).as_posix())})" for e in links)


def _claims_table(found: list[tuple[Path, dict[str, Any]]], untrusted: list[str], runs_dir: Path) -> list[str]:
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
                    f"| {md_name(res['study'])} | {fmt(c.get('name'))} | {fmt(c.get('ref'))} | "
                    f"{fmt(c.get('detail'))} | {_claim_status(c)} | {fmt(c.get('why') or '')} | {_evidence(c, runs_dir)} |"
                )
    if untrusted:
        lines += [
            "",
            f"Not shown: the claims of {', '.join(md_name(u) for u in untrusted)} (files changed after the run).",
        ]
        n += 1
    return lines + [""] if n else []


def _status(res: dict[str, Any], v: manifest.Verification) -> str:
    if not v.trusted:
        return "**FILES CHANGED**"
    ok, n = _checks(res)
    status = res.get("status", "complete")
    if status != "complete" or res.get("error"):
        return f"**{str(status).upper()}**"
    verdict = "no checks" if n == 0 else "PASS" if ok == n else "**FAIL**"
    return f"{verdict} (**INCOMPLETE**: a file was not written)" if res.get("write_errors") else verdict


def _checks(res: dict[str, Any]) -> tuple[int, int]:
    checks = res.get("checks") or []
    return sum(_is_ok(c) for c in checks), len(checks)


def write_report(runs_dir: str | Path) -> tuple[Path, list[str]]:
    """Write ``runs_dir/REPORT.md`` from the ``results.json`` of each study directory.

    Returns its path and one line per problem: a ``results.json`` that could not be read or is
    malformed, a run whose files do not match its manifest (the report lists them too; the CLI exits
    1 when there is any).
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise InputError(f"expected a directory of study runs (DIR/NAME/results.json), got {str(runs_dir)!r}")
    loaded, errors = load_results(runs_dir)
    attempts = _attempts(runs_dir)
    if not loaded and not errors and not attempts:
        raise InputError(f"no study results in {str(runs_dir)!r}: expected DIR/NAME/results.json (run `eqv run`)")
    found: list[tuple[Path, dict[str, Any], manifest.Verification]] = []
    for d, res in loaded:
        try:
            v = manifest.verify(d, res)
        except OSError as exc:
            v = manifest.Verification(manifest=True, problems=[f"its files cannot be read: {exc}"])
        found.append((d, res, v))
        errors += [f"{d.name}: {p}" for p in v.problems]
    trusted = [(d, res) for d, res, v in found if v.trusted]
    lines = [
        "# Reproduction report",
        "",
        "Schaub (1998), *Novel Coordinates for Nonlinear Multibody Motion with Applications to Spacecraft "
        "Dynamics and Control*, reproduced on MuJoCo. First every claim of the dissertation with our "
        "measurement and its status; then one section per study: the dissertation's numbers next to ours, "
        "the verifications of our implementation, the claims, figures and the Rerun recording. Each run's "
        "files are checked against the SHA-256 written when it was committed (column *files*).",
        "",
    ]
    lines += _claims_table(trusted, [str(res["study"]) for _, res, v in found if not v.trusted], runs_dir)
    lines += [
        "## Studies",
        "",
        "| study | dissertation | verifications and claims as expected | status | wall time (s) | files |",
        "|---|---|---|---|---|---|",
    ]
    for d, res, v in found:
        ok, n = _checks(res)
        anchor = re.sub(r"[^a-z0-9 -]", "", " ".join(res["study"].split()).lower()).replace(" ", "-")
        counts = f"{ok}/{n}" if v.trusted else "—"
        lines.append(
            f"| [{md_name(res['study'])}](#{anchor}) | {fmt(res.get('dissertation_ref'))} | {counts} | "
            f"{_status(res, v)} | {fmt(res.get('wall_time_s')) if v.trusted else '—'} | {fmt(v.summary())} |"
        )
    lines.append("")
    sections: list[str] = []
    for d, res, v in found:
        try:
            sections += _section(d, res, runs_dir, v, attempts.pop(d.name, []))
        except (TypeError, ValueError, AttributeError, KeyError, RecursionError) as exc:  # one run, not the report
            errors.append(f"{d.name}/results.json could not be reported: {type(exc).__name__}: {exc}")
    if errors:
        lines += ["**Problems**", ""] + [f"- {fmt(e)}" for e in errors] + [""]
    if attempts:
        lines += ["**Runs that did not complete** (no complete run of their study here)", ""]
        lines += [line for name_ in sorted(attempts) for line in attempts[name_]] + [""]
    lines += sections
    path = runs_dir / "REPORT.md"
    write_text_atomic(path, "\n".join(lines).rstrip() + "\n")
    return path, errors


__all__ = ["write_report", "load_results", "fmt", "md_name"]
