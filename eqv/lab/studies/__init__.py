"""Registered studies, one module per dissertation chapter (Chapter III has two: the EQV layer and
its feedback laws). Importing this package imports every study module, which registers its studies."""

from __future__ import annotations

from eqv.lab.studies.registry import REGISTRY, Check, Context, Row, Study, StudyResult, get, register


def load_all() -> dict[str, Study]:
    """Every registered study (importing the study modules registers them)."""
    from eqv.lab.studies import chapter2, chapter3, chapter4, feedback, optimal, pyramid_score  # noqa: F401

    return REGISTRY


__all__ = ["REGISTRY", "Check", "Context", "Row", "Study", "StudyResult", "get", "register", "load_all"]
