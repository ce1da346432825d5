"""One Rerun blueprint per study: the 3D scene of each run next to the plots of the dissertation's figures.

The plot views come from the figure table of :mod:`viz.figures` (one time-series view per figure
panel, holding that panel's signals of every run); a study without figures, or whose panels match
none of the logged signals, gets one view per logged signal.
"""

from __future__ import annotations

from fnmatch import fnmatchcase
from typing import Mapping, Sequence

import numpy as np
import rerun.blueprint as rrb

from viz.figures import FigureSpec, Panel, name_match, panel_pairs
from viz.rerun_sink import TIMELINE
from viz.scene import entity_part

#: label under which :func:`viz.rerun_sink.make_sink_factory`'s ``finish(trajectory)`` logs the
#: study's own trajectory entries (those no run logged)
STUDY_LABEL = "study"


def _axis(t_end: float | None) -> rrb.archetypes.TimeAxis | None:
    # the whole run on the x axis (the viewer's default is a window around the time cursor)
    if t_end is None or not t_end > 0:
        return None
    return rrb.archetypes.TimeAxis(
        view_range=rrb.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=0.0), end=rrb.TimeRangeBoundary.absolute(seconds=t_end)
        )
    )


def _plot(name: str, contents: list[str], t_end: float | None) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin="/plots", contents=contents, name=name, axis_x=_axis(t_end))


def _shows(pair: tuple[str, str], label: str, name: str) -> bool:
    """Whether a panel's (run, signal) ``pair`` shows signal ``name`` logged under ``label``: a live
    run's signal by the signal part of the pair (a live label need not be the run's name: ``vscmg_acc``
    streams the ``acc`` run) or by its flat name ``<run>_<signal>`` (a sweep run's); the study's own entries (flat names, :mod:`eqv.lab.flat`) by exact name
    only, ``<run>_<signal>`` or the main run's ``<signal>``."""
    run, sig = pair
    if label != STUDY_LABEL:  # a live run's own names, or a sweep run's flat ones (viz.sweep_view)
        return name_match(sig, name) is not None or fnmatchcase(name, f"{run}_{sig}")
    return "*" not in run + sig and name in (sig, f"{run}_{sig}")


def panel_entities(panel: Panel, signals: Mapping[str, Sequence[str]]) -> list[str]:
    """The ``/plots/<label>/<signal>`` entities a panel shows, given label -> logged signal names."""
    out = []
    for label, names in signals.items():
        for pair in panel_pairs(panel):
            for name in names:
                entity = f"/plots/{entity_part(label)}/{entity_part(name)}"
                if _shows(pair, label, name) and entity not in out:
                    out.append(entity)
    return out


def plot_views(
    figures: Sequence[FigureSpec], signals: Mapping[str, Sequence[str]], t_end: float | None = None
) -> list[rrb.TimeSeriesView]:
    """Time-series views: the panels of the study's ``figures``, or one per signal name."""
    views = []
    for fig in figures:
        for i, panel in enumerate(fig.panels):
            if panel.kind != "time":
                continue
            ents = panel_entities(panel, signals)
            if ents:
                name = f"Fig {fig.number}({_roman(i + 1)}) {panel.title}"
                if panel.transform:  # Rerun plots the recorded values: no log axis, radians
                    name += f" [{panel.transform} not applied]"
                views.append(_plot(name, ents, t_end))
    if views:
        return views
    names: list[str] = []
    for label_names in signals.values():
        names += [n for n in label_names if n not in names]
    return [
        _plot(n, [f"/plots/{entity_part(lab)}/{entity_part(n)}" for lab, ns in signals.items() if n in ns], t_end)
        for n in names
    ]


def _eye(center_extent: tuple[Sequence[float], float] | None) -> rrb.archetypes.EyeControls3D | None:
    if center_extent is None:
        return None
    c, e = np.asarray(center_extent[0], float), float(center_extent[1])
    if not (np.all(np.isfinite(c)) and e > 0):
        return None
    d = np.array([1.0, -1.3, 1.1]) / np.linalg.norm([1.0, -1.3, 1.1])
    return rrb.archetypes.EyeControls3D(position=c + 2.2 * e * d, look_target=c, eye_up=[0.0, 0.0, 1.0])


def study_blueprint(
    figures: Sequence[FigureSpec],
    signals: Mapping[str, Sequence[str]],
    t_end: float | None = None,
    cameras: Mapping[str, tuple[Sequence[float], float]] | None = None,
) -> rrb.Blueprint:
    """The blueprint of a study with ``figures`` for runs ``label -> signal names`` (3D view(s) + plot grid).

    ``t_end``: the last simulated time, shown as the plots' x range (default: the viewer's).
    ``cameras``: label -> (centre, extent) of its model (MuJoCo's ``m.stat``) to place the 3D eye.
    """
    cameras = cameras or {}
    # one 3D view per simulation run (the study's own trajectory entries have no scene)
    labels = [lab for lab in signals if lab != STUDY_LABEL and (not cameras or lab in cameras)]
    spatial: list[rrb.Spatial3DView] = [
        rrb.Spatial3DView(origin=f"/world/{entity_part(lab)}", name=f"3D {lab}", eye_controls=_eye(cameras.get(lab)))
        for lab in labels
    ] or [rrb.Spatial3DView(origin="/world", name="3D")]
    left = spatial[0] if len(spatial) == 1 else rrb.Tabs(*spatial)
    plots = plot_views(figures, signals, t_end)
    layout = left if not plots else rrb.Horizontal(left, rrb.Grid(*plots), column_shares=[2, 3])
    # Rerun 0.47's TimePanel has no play state any more (0.41's `play_state="following"`): the viewer
    # follows a live stream by itself, and `viz.rerun_sink.view` sets "following" for a saved file
    # through the viewer's control API (`rr.Viewer.set_time`)
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
    )


def _roman(i: int) -> str:
    return ("i", "ii", "iii", "iv", "v", "vi", "vii", "viii")[i - 1] if 1 <= i <= 8 else str(i)


def compare_blueprint(
    figures: Sequence[FigureSpec], signals: Mapping[str, Sequence[str]], t_end: float | None = None
) -> rrb.Blueprint:
    """The blueprint of a sweep's selected runs (label ``run-<id>`` -> signal names): one plot per panel
    of the study's ``figures`` (or per signal), each overlaying that signal of every run, next to the
    text ``/selection`` (why each run was chosen)."""
    plots = plot_views(figures, signals, t_end)
    text = rrb.TextDocumentView(origin="/selection", name="selected runs")
    layout = rrb.Horizontal(rrb.Grid(*plots), text, column_shares=[4, 1]) if plots else text
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
    )
