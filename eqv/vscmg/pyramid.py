"""Readings of the VSCMG pyramid of Table 4.1 (Fig 4.3, "Four VSCMGs in a Pyramid Configuration", is
missing from the text).

The text fixes the skew angle theta = 54.75 deg, N = 4 and the initial gimbal angles; the figure would
have fixed the rest. A *reading* chooses the three conventions the text leaves open:

``skew``
    ``"base"``: theta measured from the base plane, gimbal axes ``(c,0,s), (-c,0,s), (0,c,s), (0,-c,s)``
    (``c = cos theta, s = sin theta``); ``"axis"``: theta measured from the pyramid axis (the
    convention of Wie's pyramid), ``(s,0,c), (-s,0,c), (0,s,c), (0,-s,c)``.
``sense``
    ``"rh"``: gamma positive right-handed about the outward gimbal axis; ``"lh"``: left-handed (the same
    as a right-handed gamma about the inward axis: the built model's gimbal axes are reversed).
``spin_signs``
    The sign of each wheel's spin axis at gamma = 0 against ``g_s0 = (0,1,0), (0,-1,0), (-1,0,0),
    (1,0,0)``; ``(+1, +1, -1, -1)`` is the set mirrored in wheels 3 and 4.

Gimbals 1, 2 sit on opposite faces (+-x) and 3, 4 on the other two (+-y): the numbering that makes
gamma0 = (0, 0, 90, -90) deg singular (4.3.1) for every reading (numbered around the pyramid, the
four transverse axes at gamma0 span space). Names are ``"<skew>-<sense>-<signs>"``, e.g.
``"base-rh-++++"``; the aliases :data:`ALIASES` keep the names of earlier readings.

Two readings describe the same physical spacecraft at an instant when their spin axes g_s (and gimbal
axis lines) coincide there: a sign flip of one wheel's spin axis is gamma_i -> gamma_i + 180 deg and the
other sense is gamma -> -gamma, and every law of :mod:`eqv.vscmg.closed_loop` is written in the frames,
so from the same physical start the motion is the same (:func:`physical_key`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from eqv.errors import InputError

__all__ = [
    "THETA",
    "SKEWS",
    "SENSES",
    "ALIASES",
    "PyramidReading",
    "all_readings",
    "reading",
    "physical_key",
]

#: Table 4.1's skew angle (rad).
THETA = float(np.radians(54.75))

SKEWS = ("base", "axis")
SENSES = ("rh", "lh")

#: Earlier names: ``reference`` is REFERENCE.md's pyramid, ``mirrored`` its spin axes 3, 4 reversed,
#: ``wie`` the pyramid-axis convention with the same spin axes.
ALIASES = {"reference": "base-rh-++++", "mirrored": "base-rh-++--", "wie": "axis-rh-++++"}

_SPIN0 = np.array([[0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, 0]], float)


@dataclass(frozen=True)
class PyramidReading:
    """One reading of the pyramid (see the module docstring).

    Parameters
    ----------
    skew : {"base", "axis"}
    sense : {"rh", "lh"}
    spin_signs : four of +1 / -1
    """

    skew: str
    sense: str
    spin_signs: tuple[int, int, int, int]

    def __post_init__(self) -> None:
        if self.skew not in SKEWS:
            raise InputError(f"pyramid skew must be one of {SKEWS}, got {self.skew!r}")
        if self.sense not in SENSES:
            raise InputError(f"pyramid sense must be one of {SENSES}, got {self.sense!r}")
        signs = tuple(self.spin_signs)
        if len(signs) != 4 or any(s not in (1, -1) for s in signs):
            raise InputError(f"spin_signs must be four of +1/-1, got {self.spin_signs!r}")

    @property
    def name(self) -> str:
        """``"<skew>-<sense>-<signs>"``, e.g. ``"axis-lh-++++"``."""
        return f"{self.skew}-{self.sense}-" + "".join("+" if s > 0 else "-" for s in self.spin_signs)

    def geometry(self, theta: float = THETA) -> tuple[np.ndarray, np.ndarray]:
        """Gimbal axes ``g_g`` (as built: reversed for ``sense="lh"``) and gamma = 0 spin axes ``g_s0``, (4, 3)."""
        theta = float(theta)
        if not (np.isfinite(theta) and 0 < theta < np.pi / 2):
            raise InputError(f"pyramid skew angle theta must be in (0, pi/2) rad, got {theta!r}")
        c, s = np.cos(theta), np.sin(theta)
        a, b = (c, s) if self.skew == "base" else (s, c)
        g_g = np.array([[a, 0, b], [-a, 0, b], [0, a, b], [0, -a, b]])
        if self.sense == "lh":
            g_g = -g_g
        return g_g, _SPIN0 * np.asarray(self.spin_signs, float)[:, None]

    def model_params(self, theta: float = THETA) -> dict[str, Any]:
        """Builder parameters of :func:`eqv.spacecraft.spacecraft_vscmg` for this reading."""
        g_g, g_s0 = self.geometry(theta)
        return {"gimbal_axes": g_g.tolist(), "spin_axes": g_s0.tolist()}


def all_readings() -> tuple[PyramidReading, ...]:
    """Every reading: 2 skews x 2 senses x 16 spin-sign sets = 64, the aliases' first."""
    out = [
        PyramidReading(skew, sense, signs)  # type: ignore[arg-type]  # product of four +-1
        for skew in SKEWS
        for sense in SENSES
        for signs in itertools.product((1, -1), repeat=4)
    ]
    first = [reading(a) for a in ALIASES]
    return tuple(first + [r for r in out if r not in first])


def reading(name: str) -> PyramidReading:
    """The reading called ``name`` (``"<skew>-<sense>-<signs>"`` or an alias of :data:`ALIASES`).

    Raises
    ------
    InputError
        For a name of neither form.
    """
    if not isinstance(name, str):
        raise InputError(f"pyramid must be a reading name like 'axis-lh-++++', got {name!r}")
    full = ALIASES.get(name, name)
    parts = full.split("-", 2)
    if len(parts) != 3 or len(parts[2]) != 4 or set(parts[2]) - {"+", "-"}:
        raise InputError(
            f"pyramid must be <skew>-<sense>-<four spin signs> (skew {'/'.join(SKEWS)}, sense "
            f"{'/'.join(SENSES)}, e.g. 'axis-lh-++++') or one of {sorted(ALIASES)}, got {name!r}"
        )
    signs = tuple(1 if ch == "+" else -1 for ch in parts[2])
    return PyramidReading(parts[0], parts[1], signs)  # type: ignore[arg-type]  # four +-1


def physical_key(g_g: npt.ArrayLike, g_s: npt.ArrayLike, *, digits: int = 9) -> tuple[float, ...]:
    """A hashable key of a physical configuration: the gimbal axis *lines* (sign-free) and the spin axes.

    Two readings whose key agrees at the start of a run make the same physical run with any law of
    :mod:`eqv.vscmg.closed_loop` that depends on the gimbal angles only through the frames (all of
    them except the null motions' gimbal-angle targets, which are angles).

    Parameters
    ----------
    g_g, g_s : (N, 3)
        Gimbal axes and the spin axes at the instant.
    digits : int
        Rounding of the components.
    """
    gg = np.asarray(g_g, float)
    lead = np.array([row[np.flatnonzero(np.abs(row) > 1e-12)[0]] for row in gg])
    canon = gg * np.sign(lead)[:, None]
    return tuple(np.round(np.concatenate([canon.ravel(), np.asarray(g_s, float).ravel()]), digits) + 0.0)
