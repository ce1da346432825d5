"""One number formatter for the console table, ``REPORT.md`` and ``COMPARE.md``.

Floats get 4 significant digits in plain notation between 1e-3 and 1e5 and 3 digits in scientific
notation outside (so 1.7e-10 and 0.0908 both stay readable); lists and dicts element-wise; ``None``
(a quantity not measured) as a dash; booleans as yes / no. ``markdown=True`` escapes the characters
that would break a Markdown table cell.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def fmt(value: Any, *, markdown: bool = False) -> str:
    """A compact cell for ``value`` (see the module docstring)."""
    if value is None:
        return "—"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        if not math.isfinite(x):
            return str(x)
        return f"{x:.4g}" if (x == 0 or 1e-3 <= abs(x) < 1e5) else f"{x:.3e}"
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(fmt(v, markdown=markdown) for v in value) + "]"
    if isinstance(value, dict):
        return (
            "{"
            + ", ".join(f"{fmt(str(k), markdown=markdown)}: {fmt(v, markdown=markdown)}" for k, v in value.items())
            + "}"
        )
    text = str(value)
    return text.replace("|", "\\|").replace("\r", " ").replace("\n", " ") if markdown else text
