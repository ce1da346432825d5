"""The dissertation's figures, redrawn from a study's runs (optional: needs matplotlib).

Each study declares its figures (:class:`FigureSpec`, on the study's registry entry); each figure
lists its panels in the dissertation's order with the quantity, axis label and scale. A panel names
its signals as (run, signal) pairs in the study's runs (``dict[str, Trajectory]``, or anything whose
values have ``t`` and ``signals``): ``("eqv", "T")``; ``"*"`` as the run finds every run that records
the signal (``("*", "T")`` draws ``eqv``'s and ``xdot``'s T, one line style per run, the legend
naming the run), a ``*`` in the signal the rest of a name (``("mujoco", "energy_error_*")``). Each
run is drawn against its own time. A panel with none of its signals shows a note; a figure with no
signal at all is skipped (reported by :func:`make_figures` through ``notes``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Protocol

import numpy as np

#: A panel's signal: (run, signal), either with ``*`` patterns (:func:`series`).
Signal = tuple[str, str]


class Run(Protocol):
    """What a figure reads of a run (an :class:`eqv.sim.Trajectory`): its times and named signals."""

    @property
    def t(self) -> np.ndarray: ...

    @property
    def signals(self) -> Mapping[str, np.ndarray]: ...


WIDTH_IN, HEIGHT_IN, DPI = 10.0, 7.5, 100  # every figure: 1000 x 750 pixels
#: Subplot margins (fractions of the figure: room for titles, labels, the suptitle) and the vertical gap
#: between panels by the number of grid rows.
_MARGINS = {"left": 0.09, "right": 0.97, "top": 0.9, "wspace": 0.22}
_HSPACE = {1: 0.3, 2: 0.38, 3: 0.55}
PIXELS = (int(WIDTH_IN * DPI), int(HEIGHT_IN * DPI))
_STYLES = ("-", "--", ":", "-.")
RUN_NAMES = {"": "", "ind": "scipy", "lin": "linear"}  # legend names of run prefixes


@dataclass(frozen=True)
class Panel:
    """One panel of a figure.

    ``signals`` are (run, signal) pairs (module docstring); every series found is drawn, one line style
    per series. ``transform``:
    ``""`` as is, ``"deg"`` radians to degrees, ``"ln"`` natural log, ``"log10"``, ``"norm"`` the
    row norm, ``"log10norm"`` log10 of the row norm. ``kind``: ``"time"`` (vs t), ``"3d"`` (a 3-vector
    path), ``"snapshots"`` (rows of points (N, P, 2|3) drawn at a few instants, x-y plane).
    ``offdiag``: for matrix signals draw only the entries above the diagonal (e.g. Omega_ij).
    ``right`` / ``right_transform``: signals on a second y axis. ``shade``: grey where that signal > 0.
    ``symbol``: the dissertation's name of the quantity in the legend (``Omega`` for the study's ``omega``).
    """

    title: str
    signals: tuple[Signal, ...]
    ylabel: str = ""
    transform: str = ""
    kind: str = "time"
    xmax: float | None = None
    xmin: float | None = None
    offdiag: bool = False
    right: tuple[Signal, ...] = ()
    right_transform: str = ""
    right_label: str = ""
    shade: Signal | None = None
    symbol: str = ""  # legend name of the components when it differs from the signal's (Omega for omega)

    def __post_init__(self) -> None:
        for pair in panel_pairs(self):
            if not (isinstance(pair, tuple) and len(pair) == 2 and all(isinstance(x, str) and x for x in pair)):
                raise ValueError(
                    f"panel {self.title!r}: {pair!r} is not a (run, signal) pair of names, e.g. ('eqv', 'T') or ('*', 'T')"
                )


@dataclass(frozen=True)
class FigureSpec:
    number: str  # "2.5"
    caption: str
    panels: tuple[Panel, ...]

    @property
    def filename(self) -> str:
        return f"fig{self.number.replace('.', '_')}.png"


def of_runs(signal: str, *runs: str) -> tuple[Signal, ...]:
    """``signal`` of each of ``runs``, as a panel's (run, signal) pairs: ``of_runs("T", "eqv", "xdot")``."""
    return tuple((r, signal) for r in runs)


def available() -> bool:
    """Whether matplotlib (the ``plots`` extra) is installed."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def name_match(pattern: str, key: str) -> str | None:
    """The run a key belongs to under ``pattern`` ("" for an exact name, the "*" part otherwise), or None."""
    if "*" not in pattern:
        return "" if key == pattern else None
    head, _, tail = pattern.partition("*")
    if len(key) > len(head) + len(tail) and key.startswith(head) and key.endswith(tail):
        return key[len(head) : len(key) - len(tail)]
    return None


def series(runs: Mapping[str, Run], sig: Signal) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(legend name, signal name, t, values) of every series ``sig`` finds in ``runs``, in run order.

    The legend name is the run's (:data:`RUN_NAMES`), or the part of the signal's name a ``*`` in the
    signal stands for. A signal that is not numeric or has not one row per time of its run is left out.
    """
    run_pattern, signal_pattern = sig
    out = []
    for run, tr in runs.items():
        if name_match(run_pattern, run) is None:
            continue
        t = np.asarray(tr.t, dtype=float)
        for key, val in tr.signals.items():
            part = name_match(signal_pattern, key)
            if part is None:
                continue
            val = np.asarray(val)
            if val.dtype.kind not in "fiub" or val.ndim == 0 or val.shape[0] != t.shape[0]:
                continue
            out.append((part if "*" in signal_pattern else RUN_NAMES.get(run, run), key, t, val.astype(float)))
    return out


def panel_pairs(panel: Panel) -> tuple[Signal, ...]:
    """Every (run, signal) pair a panel names: its signals, right-axis signals and shade."""
    return panel.signals + panel.right + ((panel.shade,) if panel.shade else ())


def panel_series(panel: Panel, runs: Mapping[str, Run]) -> list[tuple[str, str]]:
    """The (run, signal) pairs of ``runs`` a panel draws, in panel order."""
    out: list[tuple[str, str]] = []
    for run_pattern, signal_pattern in panel_pairs(panel):
        for run, tr in runs.items():
            if name_match(run_pattern, run) is None:
                continue
            out += [(run, key) for _, key, _, _ in series({run: tr}, (run, signal_pattern)) if (run, key) not in out]
    return out


def _apply(values: np.ndarray, transform: str) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        if transform == "":
            return values
        if transform == "deg":
            return np.degrees(values)
        if transform == "ln":
            return np.log(np.abs(values))
        if transform == "log10":
            return np.log10(np.abs(values))
        if transform == "norm":
            return np.linalg.norm(values.reshape(len(values), -1), axis=1)
        if transform == "log10norm":
            return np.log10(np.linalg.norm(values.reshape(len(values), -1), axis=1))
    raise ValueError(f"unknown transform {transform!r}")


def _columns(name: str, values: np.ndarray, offdiag: bool) -> list[tuple[str, np.ndarray]]:
    """Label and column of each plotted component (1-based indices as in the dissertation)."""
    if values.ndim == 1:
        return [(name, values)]
    if values.ndim == 2:
        return [(f"{name}_{i + 1}", values[:, i]) for i in range(values.shape[1])]
    if values.ndim == 3:
        n, m = values.shape[1:]
        return [(f"{name}_{i + 1}{j + 1}", values[:, i, j]) for i in range(n) for j in range(m) if not offdiag or j > i]
    return [(f"{name}[{i}]", c) for i, c in enumerate(values.reshape(len(values), -1).T)]


_STYLE_NAMES = {"-": "solid", "--": "dashed", ":": "dotted", "-.": "dash-dot"}


def _legend_names(panel: Panel, runs: Mapping[str, Run]) -> tuple[bool, Any]:
    """How a panel's series are named in the legend: by run when it draws more than one run's (or by the
    part of a name a ``*`` in the signal stands for), else by the signal's name; (named by run, namer)."""
    found = [(sig, s) for sig in panel.signals + panel.right for s in series(runs, sig)]
    several = len({name for sig, (name, *_) in found if "*" not in sig[1]}) > 1
    by_run = several or any("*" in sig[1] for sig, _ in found)

    def name(sig: Signal, legend: str, key: str) -> str:
        return legend if "*" in sig[1] or several else key

    return by_run, name


def _draw_time(ax: Any, panel: Panel, runs: Mapping[str, Run]) -> bool:
    """Lines vs time: colour = component, line style = series; the first series' components (with the
    series' name when the legend names runs) and one entry per further series go in the legend."""
    n_series = 0
    by_run, legend = _legend_names(panel, runs)
    for names, transform, axis in ((panel.signals, panel.transform, ax), (panel.right, panel.right_transform, None)):
        if not names:
            continue
        if axis is None:
            if not any(series(runs, n) for n in names):
                continue
            axis = ax.twinx()
            axis.set_ylabel(panel.right_label)
        for name in names:
            base = panel.symbol or name[1].replace("*_", "").replace("_*", "")
            for run, key, t, v in series(runs, name):
                style = _STYLES[n_series % len(_STYLES)]
                y = _apply(v, transform)
                cols = _columns(base, y, panel.offdiag)
                keep = np.ones(len(t), bool)
                if panel.xmax is not None:
                    keep &= t <= panel.xmax
                if panel.xmin is not None:
                    keep &= t >= panel.xmin
                shown = legend(name, run, key)
                for ci, (lab, c) in enumerate(cols):
                    if n_series == 0:
                        label = (f"{shown}: {lab}" if by_run else lab) if len(cols) <= 8 else None
                    else:
                        label = f"{shown} ({_STYLE_NAMES[style]})" if ci == 0 else None
                    axis.plot(t[keep], c[keep], style, lw=1.0, color=f"C{ci % 10}", label=label)
                n_series += 1
    if panel.shade:
        for _, _, t, v in series(runs, panel.shade)[:1]:
            pos = v.reshape(len(v), -1)[:, 0] > 0
            if panel.xmax is not None:
                pos &= t <= panel.xmax
            edges = np.flatnonzero(np.diff(np.r_[0, pos.astype(int), 0]))
            for a, b in zip(edges[::2], edges[1::2]):
                ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.85", lw=0, zorder=0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(panel.ylabel)
    if n_series:
        handles = [
            h
            for a in ax.figure.axes
            if a.bbox.bounds == ax.bbox.bounds
            for h in a.get_lines()
            if not h.get_label().startswith("_")
        ]
        if handles:
            ax.legend(handles=handles, fontsize=7, loc="best")
    return n_series > 0


def _draw_3d(fig: Any, slot: Any, panel: Panel, runs: Mapping[str, Run]) -> Any:
    ax = fig.add_subplot(slot, projection="3d")
    drawn = False
    for name in panel.signals:
        for i, (run, _, t, v) in enumerate(series(runs, name)):
            if v.ndim == 2 and v.shape[1] == 3:
                ax.plot(v[:, 0], v[:, 1], v[:, 2], _STYLES[i % len(_STYLES)], lw=1.0, label=run)
                drawn = True
    if drawn:
        ax.legend(fontsize=7)
    return ax, drawn


def _draw_snapshots(ax: Any, panel: Panel, runs: Mapping[str, Run], count: int = 12) -> bool:
    drawn = False
    for name in panel.signals:
        for _, _, t, v in series(runs, name)[:1]:
            if v.ndim != 3 or v.shape[2] not in (2, 3):
                continue
            idx = np.unique(np.linspace(0, len(t) - 1, count).round().astype(int))
            for j, k in enumerate(idx):
                shade = 0.25 + 0.65 * j / max(len(idx) - 1, 1)
                ax.plot(v[k, :, 0], v[k, :, 1], "o-", color=(0.1, 0.2, shade), lw=1.2, ms=3)
            drawn = True
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return drawn


def draw_figure(spec: FigureSpec, runs: Mapping[str, Run], path: Path) -> tuple[bool, list[str]]:
    """Draw one figure to ``path``; returns (written, names of panels without data)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(spec.panels)
    rows, cols = (1, 1) if n == 1 else (math.ceil(n / 2), 2) if n != 3 else (3, 1)
    fig = Figure(figsize=(WIDTH_IN, HEIGHT_IN), dpi=DPI)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows, cols)
    missing, any_drawn = [], False
    for i, panel in enumerate(spec.panels):
        slot = grid[i // cols, i % cols]
        if panel.kind == "3d":
            ax, ok = _draw_3d(fig, slot, panel, runs)
        else:
            ax = fig.add_subplot(slot)
            ok = _draw_snapshots(ax, panel, runs) if panel.kind == "snapshots" else _draw_time(ax, panel, runs)
        ax.set_title(f"({('i', 'ii', 'iii', 'iv', 'v', 'vi')[i]}) {panel.title}", fontsize=9)
        if not ok:
            missing.append(panel.title)
            ax.text(
                0.5,
                0.5,
                "not recorded: " + ", ".join(f"{r}/{n}" for r, n in panel.signals),
                transform=ax.transAxes,
                ha="center",
                va="center",
                fontsize=8,
                color="0.4",
            )
        any_drawn |= ok
    if not any_drawn:
        return False, missing
    fig.suptitle(f"Fig. {spec.number}: {spec.caption} (reproduced)", fontsize=10)
    # fixed margins: tight_layout would draw every figure twice to measure it
    fig.subplots_adjust(**_MARGINS, bottom=0.08 if rows == 1 else 0.07, hspace=_HSPACE[min(rows, 3)])
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return True, missing


def make_figures(
    specs: Iterable[FigureSpec], runs: Mapping[str, Run], out_dir: Path, *, study: str = ""
) -> tuple[list[Path], list[str]]:
    """Write ``specs`` as PNGs (``fig2_5.png``, ...) into ``out_dir``; returns (paths written, problems).

    Without matplotlib returns ``([], [])`` (see :func:`available`). A figure none of whose signals
    is in ``runs`` is skipped, a figure that cannot be saved (disk full, read-only) is reported:
    both as one line each in the problems list, never raised.
    """
    if not isinstance(runs, Mapping) or not all(hasattr(r, "t") and hasattr(r, "signals") for r in runs.values()):
        raise TypeError(f"runs must be a mapping of run name -> Trajectory, got {type(runs).__name__}")
    if not available():
        return [], []
    out: list[Path] = []
    problems: list[str] = []
    for spec in specs:
        path = Path(out_dir) / spec.filename
        try:
            written, missing = draw_figure(spec, runs, path)
        except OSError as exc:
            problems.append(f"{study}: Fig {spec.number} not saved: {exc.strerror or exc}")
            continue
        if not written:
            problems.append(
                f"{study}: Fig {spec.number} skipped (no signal of {[p.signals for p in spec.panels]} recorded)"
            )
        elif missing:
            problems.append(f"{study}: Fig {spec.number} panels without data: {missing}")
        if written:
            out.append(path)
    return out, problems


__all__ = [
    "FigureSpec",
    "Panel",
    "PIXELS",
    "Run",
    "Signal",
    "available",
    "draw_figure",
    "make_figures",
    "name_match",
    "of_runs",
    "panel_pairs",
    "panel_series",
    "series",
]
