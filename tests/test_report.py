"""eqv.lab.report: REPORT.md from a fake runs directory (results.json as the runner writes them)."""

from __future__ import annotations

import json

import pytest

from eqv.lab.report import fmt, write_report


def _results(study, ref, passed, **extra):
    return {
        "study": study,
        "dissertation_ref": ref,
        "params": {"K": 7.11, "P": [18.67, 2.67, 10.67]},
        "metrics": {"T_measured": [14.8123, 75.1, 14.8]},
        "reference": {"T_measured": [14.71, 76.92, 14.71]},
        "checks": [{"name": f"check {i}", "passed": p, "detail": f"detail {i}"} for i, p in enumerate(passed)],
        "rows": [{"quantity": "T_1 measured (s)", "ours": 14.8123456, "dissertation": 14.71, "note": "pred 15"}],
        "wall_time_s": 1.234,
        **extra,
    }


@pytest.fixture
def runs(tmp_path):
    for name, ref, passed in (
        ("two-link", "3.5.1, Table 3.1", [True, False]),
        ("mrp-tumble", "2.3.4.1, Table 2.1, Fig 2.5", [True, True]),
        ("vscmg-velocity", "4.3.1, Table 4.1", [True]),
    ):
        d = tmp_path / name
        d.mkdir()
        (d / "results.json").write_text(json.dumps(_results(name, ref, passed)))
    (tmp_path / "mrp-tumble" / "fig2_5.png").write_bytes(b"png")
    (tmp_path / "mrp-tumble" / "recording.rrd").write_bytes(b"x" * 2_000_000)
    failed = _results(
        "mrp-saturated",
        "2.3.4.2, Fig 2.6",
        [],
        error="mrp-saturated run failed at step 7",
        status="failed",
        t_reached=0.07,
    )
    (tmp_path / "mrp-saturated").mkdir()
    (tmp_path / "mrp-saturated" / "results.json").write_text(json.dumps(failed))
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "results.json").write_text("{not json")
    (tmp_path / "no-results").mkdir()
    return tmp_path


def test_report_contents(runs):
    path, problems = write_report(runs)
    assert path == runs / "REPORT.md"
    assert len(problems) == 1 and problems[0].startswith("broken/results.json could not be read")
    text = path.read_text()
    # summary table in dissertation order, with pass counts and status
    order = [text.index(f"| [{s}]") for s in ("mrp-tumble", "two-link", "vscmg-velocity")]
    assert order == sorted(order)
    assert "| [mrp-tumble](#mrp-tumble) | 2.3.4.1, Table 2.1, Fig 2.5 | 2/2 | PASS | 1.234 |" in text
    assert "| [two-link](#two-link) | 3.5.1, Table 3.1 | 1/2 | **FAIL** |" in text
    # side by side rows, checks with detail, claim, figures and recording links
    assert "| T_1 measured (s) | 14.81 | 14.71 | pred 15 |" in text
    assert "| **FAIL** | check 1 | detail 1 |" in text
    assert "- T_measured: [14.71, 76.92, 14.71]" in text
    assert "![fig2_5](mrp-tumble/fig2_5.png)" in text
    assert (
        "[mrp-tumble/recording.rrd](mrp-tumble/recording.rrd) (2.0 MB; open with `eqv view mrp-tumble/recording.rrd`)"
        in text
    )
    assert "broken/results.json could not be read" in text
    assert "no-results" not in text
    assert "**The run is failed** (reached t = 0.07 s): mrp-saturated run failed at step 7" in text
    assert "| [mrp-saturated](#mrp-saturated) | 2.3.4.2, Fig 2.6 | 0/0 | **FAILED** |" in text
    assert text.count("## ") == 5  # the studies table and four study sections (no claims: no claims table)


def test_claims_table_and_changed_claims(tmp_path):
    claims = [
        {
            "name": "tumbles",
            "kind": "claim",
            "passed": True,
            "status": "reproduced",
            "expected": "reproduced",
            "ref": "Fig 2.5",
            "detail": "1 switch",
            "why": "",
        },
        {
            "name": "drift",
            "kind": "claim",
            "passed": False,
            "status": "not reproduced",
            "expected": "not reproduced",
            "ref": "Table 3.1",
            "detail": "equal",
            "why": "same ODE",
        },
        {
            "name": "ratio",
            "kind": "claim",
            "passed": True,
            "status": "reproduced",
            "expected": "not reproduced",
            "ref": "Fig 3.11",
            "detail": "ratio 120",
            "why": "inertia lost",
        },
    ]
    res = _results("two-link", "3.5.1", [True])
    res["checks"] += claims
    (tmp_path / "two-link").mkdir()
    (tmp_path / "two-link" / "results.json").write_text(json.dumps(res))
    text = write_report(tmp_path)[0].read_text()
    head = text[: text.index("## Studies")]
    assert "## Claims of the dissertation" in head
    assert "| two-link | tumbles | Fig 2.5 | 1 switch | reproduced |  |" in head
    assert "| two-link | drift | Table 3.1 | equal | not reproduced | same ODE |" in head
    assert "| **CHANGED: reproduced** (expected not reproduced) | inertia lost |" in head
    assert "| [two-link](#two-link) | 3.5.1 | 3/4 | **FAIL** |" in text


def test_an_exceeded_limit_is_listed_and_does_not_fail_the_study(tmp_path):
    res = _results("vscmg-velocity", "4.3.1", [True])
    res["checks"].append(
        {
            "name": "vscmg: wheel speeds within the limit",
            "kind": "limit",
            "passed": False,
            "status": "exceeded",
            "detail": "SATURATION: wheel(s) [3] exceeded",
        }
    )
    (tmp_path / "vscmg-velocity").mkdir()
    (tmp_path / "vscmg-velocity" / "results.json").write_text(json.dumps(res))
    text = write_report(tmp_path)[0].read_text()
    assert "| exceeded | vscmg: wheel speeds within the limit | SATURATION: wheel(s) [3] exceeded |" in text
    assert "| [vscmg-velocity](#vscmg-velocity) | 4.3.1 | 2/2 | PASS |" in text


def test_report_bad_input(tmp_path):
    with pytest.raises(ValueError, match="directory"):
        write_report(tmp_path / "missing")
    with pytest.raises(ValueError, match="results.json"):
        write_report(tmp_path)


def test_fmt():
    assert fmt(None) == "—" and fmt(True) == "yes" and fmt(0.000123456) == "1.235e-04" and fmt(0.0123456) == "0.01235"
    assert fmt([1.0, 2, "a|b"]) == "[1, 2, a\\|b]" and fmt(float("nan")) == "nan"
