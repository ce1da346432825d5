"""Registered studies. Every module of this package is a study module: importing it registers its
studies, and :func:`load_all` imports them all (discovery; no hand-kept module list)."""

from __future__ import annotations

import importlib
import pkgutil

from eqv.lab.studies.registry import REGISTRY, Check, Context, Row, Study, StudyResult, get, register


def load_all() -> dict[str, Study]:
    """Every registered study: imports each module of this package, which registers its studies."""
    for info in pkgutil.iter_modules(__path__):
        if info.name not in ("registry", "results"):
            importlib.import_module(f"{__name__}.{info.name}")
    return REGISTRY


__all__ = ["REGISTRY", "Check", "Context", "Row", "Study", "StudyResult", "get", "register", "load_all"]
