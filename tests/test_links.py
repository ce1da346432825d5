"""Every relative link in docs/*.md, README.md and a generated REPORT.md resolves to a file or directory;
every table of docs/*.md is well formed (README.md's tables still have unescaped pipes in cells)."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

from eqv.lab.cli import main
from eqv.lab.report import REPOSITORY, write_report

_LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
_CODE = re.compile(r"`[^`\n]*`")


def relative_links(text: str) -> list[str]:
    """The relative link targets of a Markdown text (no URL, no in-page anchor; code is not Markdown)."""
    text = _CODE.sub("", _FENCE.sub("", text))
    targets = [m.group(1) for m in _LINK.finditer(text)]
    return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:|#", t, re.I)]


def broken_links(md: Path) -> list[str]:
    """The relative links of ``md`` that name no existing path (relative to ``md``'s directory)."""
    out = []
    for t in relative_links(md.read_text()):
        path = unquote(t.split("#", 1)[0])
        if path and not (md.parent / path).exists():
            out.append(t)
    return out


def test_the_link_finder_finds_links_and_skips_urls_anchors_and_code():
    text = "[a](x.md) ![f](d/f%20g.png) [u](https://e.org) [h](#top) `[c](no.md)`\n```\n[b](no2.md)\n```"
    assert relative_links(text) == ["x.md", "d/f%20g.png"]


@pytest.mark.parametrize("md", sorted((REPOSITORY / "docs").glob("*.md")) + [REPOSITORY / "README.md"], ids=str)
def test_every_relative_link_of_the_docs_resolves(md):
    assert broken_links(md) == []


def test_every_relative_link_of_a_generated_report_resolves(tmp_path):
    """A real run of a study whose claims cite sweeps as evidence (eqv-rigid-body), its report written in a
    directory outside the repository: the evidence, figure and run links all resolve."""
    runs = tmp_path / "runs"
    assert main(["run", "eqv-rigid-body", "--out", str(runs), "--no-rerun"]) in (0, 1)
    path, _ = write_report(runs)
    text = path.read_text()
    assert "table35-readings.json" in text and ".png" in text  # the links this test is about are there
    assert broken_links(path) == []


def table_problems(text: str) -> list[str]:
    """Markdown tables whose second line is not the delimiter row, or whose rows differ in cell count."""
    lines, out, i = _FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text).splitlines(), [], 0
    while i < len(lines):
        if not lines[i].startswith("|"):
            i += 1
            continue
        j = i
        while j < len(lines) and lines[j].startswith("|"):
            j += 1
        block = [re.sub(r"\\\|", "", _CODE.sub("c", row)).strip() for row in lines[i:j]]
        cells = [row.strip("|").count("|") + 1 for row in block]
        if len(block) < 2 or not re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", block[1]) or len(set(cells)) > 1:
            out.append(f"line {i + 1}: {lines[i][:60]}")
        i = j
    return out


def test_table_checker_finds_a_broken_header():
    assert table_problems("| a | b |\n|---|---|\n| 1 | 2 |\n") == []
    assert table_problems("| a | b |\n |\n| 1 | 2 |\n") == ["line 1: | a | b |", "line 3: | 1 | 2 |"]
    assert table_problems("| a | b |\n|---|---|\n| 1 | 2 | 3 |\n") == ["line 1: | a | b |"]


@pytest.mark.parametrize("md", sorted((REPOSITORY / "docs").glob("*.md")), ids=str)
def test_every_table_of_the_docs_is_well_formed(md):
    assert table_problems(md.read_text()) == []
