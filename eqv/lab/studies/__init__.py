"""Registered studies, one module per dissertation chapter.

Each module calls :func:`eqv.lab.studies.registry.register` at import; :func:`load_all` imports them.
"""

from __future__ import annotations

import importlib

from eqv.lab.studies.registry import (
    REGISTRY,
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    get,
    register,
)

#: Study modules, imported by :func:`load_all`. A module that is missing is skipped.
MODULES = ("chapter2", "optimal", "chapter3", "feedback", "chapter4")


def load_all() -> dict[str, Study]:
    """Import every study module and return the registry."""
    for mod in MODULES:
        try:
            importlib.import_module(f"eqv.lab.studies.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"eqv.lab.studies.{mod}":
                raise
    return REGISTRY


__all__ = ["REGISTRY", "Check", "Context", "Row", "Study", "StudyResult", "get", "register", "load_all"]
