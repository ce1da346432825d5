"""Rerun sink for the recorder of :mod:`eqv.sim`: one recording per study, streamed live in chunks.

Entity paths (``<label>`` is the run's label, e.g. ``mujoco``, ``eqv``, ``xdot``)::

    /world/<label>/<body>            Transform3D per recorded step (body frame, world coordinates)
    /world/<label>/<body>/<geom>     static geom shapes from the MjModel (see :mod:`viz.scene`)
    /plots/<label>/<signal>          Scalars per recorded step (one series per component)

Timeline ``sim_time``: simulated time as an integer-nanosecond duration (``round(t * 1e9)``; the
float path of ``rr.TimeColumn`` truncates). Everything is logged with ``send_columns``, one call
per entity per chunk.

Written for rerun-sdk 0.47: viewers listen at ``rerun+http://HOST:PORT/relay`` (0.41's ``/proxy``
is still accepted), and the time cursor's play state is no longer part of a blueprint but a command
to a running viewer (:func:`view` sends it).
"""

from __future__ import annotations

import errno
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence
from urllib.parse import urlparse

import numpy as np
import rerun as rr

from viz import scene

APPLICATION_ID = "eqv"
TIMELINE = "sim_time"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/relay"
VIEWER_PORT = 9876  # the port of DEFAULT_URL: where `eqv view` looks for, or starts, a viewer
MODES = ("file", "spawn", "connect", "none")

#: Seconds a flush of a recording file may go without the file growing before its writer is taken for
#: stopped (rerun-sdk 0.47's flush waits forever for a file writer that stopped on a write error).
FLUSH_STALL = 5.0


class RecordingError(OSError):
    """A recording could not be written whole: Rerun's file writer stopped (a full disk, the file size
    limit); the file holds what was written before. ``strerror`` is the cause, ``filename`` the file."""


class _Abandoned(rr.RecordingStream):
    """A recording stream whose file writer stopped. It is never flushed, disconnected or cleaned up
    again: in rerun-sdk 0.47 each of these (``RecordingStream.__del__`` disconnects orphaned streams,
    the at-exit shutdown flushes them) waits forever for the stopped writer. Held in
    :data:`_ABANDONED` until the process ends."""

    def __del__(self) -> None:
        pass


_ABANDONED: list[rr.RecordingStream] = []


def _abandon(rec: rr.RecordingStream) -> None:
    rec.__class__ = _Abandoned
    _ABANDONED.append(rec)
    rr.unregister_shutdown()


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return -1


def time_column(t: np.ndarray) -> rr.TimeColumn:
    """``sim_time`` column from seconds, as integer ns rounded (not truncated)."""
    ns = np.round(np.asarray(t, dtype=float) * 1e9).astype("int64")
    return rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]"))


def _flat(values: np.ndarray) -> np.ndarray:
    """Rows of a signal as a (k,) or (k, n) float64 array (matrices flattened row-major)."""
    a = np.asarray(values, dtype=float)
    if a.ndim <= 1:
        return a.reshape(-1)
    return a.reshape(a.shape[0], -1)


def component_names(name: str, row_shape: tuple[int, ...]) -> list[str]:
    """Series names of one signal, 1-based as in the dissertation: ``sigma_1``, ... ``Omega_12`` for a
    matrix (``Omega_1,12`` once an index exceeds 9)."""
    if row_shape == ():
        return [name]
    sep = "," if max(row_shape) > 9 and len(row_shape) > 1 else ""
    return [f"{name}_{sep.join(str(k + 1) for k in i)}" for i in np.ndindex(*row_shape)]


def viewer_executable() -> str | None:
    """Path of the Rerun viewer binary (the ``rerun_cli`` wheel's, else ``rerun`` on PATH)."""
    env = os.environ.get("RERUN_CLI_PATH")
    if env and Path(env).is_file():
        return env
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def has_display() -> bool:
    """Whether an X11 or Wayland display is set."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def port_open(url: str, timeout: float = 0.5) -> bool:
    """Whether the host:port of a ``rerun+http://host:port/relay`` URL accepts TCP connections."""
    u = urlparse(url.replace("rerun+", "", 1))
    if not u.hostname or not u.port:
        raise ValueError(f"expected a URL like {DEFAULT_URL!r}, got {url!r}")
    try:
        with socket.create_connection((u.hostname, u.port), timeout=timeout):
            return True
    except OSError:
        return False


class RerunSink:
    """A recorder sink (``open``/``write``/``close``) logging every run of one study to one recording.

    Parameters
    ----------
    path_or_mode : path, or ``"spawn"``, ``"connect"``, ``"memory"``
        A path (``.rrd``) writes a file; ``"spawn"`` starts a viewer and streams to it; ``"connect"``
        streams to a running viewer at ``url``; ``"memory"`` keeps the data in memory (tests).
        No fallback here: :func:`make_sink_factory` checks the display and the port first.
    study : str
        Study name: the recording id (application id ``"eqv"``).
    figures : sequence of viz.figures.FigureSpec
        The study's figures: the plot views of its blueprint.
    blueprint : rerun blueprint, False or None
        None: the study's blueprint from :mod:`viz.blueprints`, re-sent as runs and signals appear;
        False: none; otherwise this blueprint, sent once.
    url : str, optional
        Viewer URL for ``"connect"`` and ``"spawn"`` (default ``rerun+http://127.0.0.1:9876/relay``).
    save_to : path, optional
        Also write this ``.rrd`` file in ``"spawn"`` / ``"connect"`` mode.
    label : str, optional
        Use this label for every run instead of the one ``simulate`` reports.

    The stream stays open across ``open``/``close`` pairs (a study calls ``simulate`` several
    times); :meth:`finish` flushes and closes it. A label used twice gets a suffix ``-2``, ``-3``.

    A recording file that cannot be written (Rerun's writer stops on a full disk or the file size
    limit) does not end the run: :attr:`error` says why, nothing more is logged, the stream is never
    flushed or closed again (either would wait forever for the stopped writer), and :meth:`finish`
    raises :class:`RecordingError`.
    """

    def __init__(
        self,
        path_or_mode: str | os.PathLike[str],
        *,
        study: str,
        figures: Sequence[Any] = (),
        blueprint: Any = None,
        url: str | None = None,
        save_to: str | os.PathLike[str] | None = None,
        label: str | None = None,
    ) -> None:
        if not isinstance(study, str) or not study:
            raise ValueError(f"study must be a non-empty string, got {study!r}")
        self.study, self.url = study, url or DEFAULT_URL
        self.figures = tuple(figures)
        self._blueprint_arg, self._forced_label = blueprint, label
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=study)
        self.path: Path | None = None
        self.mode: str
        if isinstance(path_or_mode, str) and path_or_mode in ("spawn", "connect", "memory"):
            self.mode = path_or_mode
        elif isinstance(path_or_mode, (str, os.PathLike)):
            self.mode, self.path = "file", Path(path_or_mode)
        else:
            raise TypeError(f"path_or_mode must be a path or one of 'spawn', 'connect', 'memory', got {path_or_mode!r}")
        if self.mode != "file" and save_to is not None:
            self.path = Path(save_to)
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._memory = None
        if self.mode == "file":
            assert self.path is not None  # file mode always has a path
            self.rec.save(self.path)
        elif self.mode == "memory":
            self._memory = self.rec.memory_recording()
        else:
            if self.mode == "spawn":
                rr.spawn(
                    port=urlparse(self.url.replace("rerun+", "", 1)).port or 9876,
                    connect=False,
                    executable_path=viewer_executable(),
                    recording=self.rec,
                )
            sinks: list[Any] = [rr.GrpcSink(self.url)]
            if self.path is not None:
                sinks.append(rr.FileSink(self.path))
            self.rec.set_sinks(*sinks)
        self.rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if blueprint not in (None, False):
            self.rec.send_blueprint(blueprint)
        self.labels: list[str] = []  # runs in order of opening
        self.signals: dict[str, list[str]] = {}  # label -> signal names logged
        self.rows: dict[str, int] = {}  # label -> rows logged
        self._label: str | None = None
        self._bodies: tuple[str, ...] = ()
        self._styled: set[str] = set()
        self._finished = False
        self.error: str | None = None  # why the recording could not be written (then nothing more is logged)
        self.cameras: dict[str, tuple[Sequence[float], float]] = {}  # label -> model centre, extent
        self.t_end = 0.0  # last simulated time logged
        self._sent_t_end: float | None = None

    # ------------------------------------------------------------------ Sink protocol
    def open(self, info: Any) -> None:
        """Start a run: pick its label, log its geoms (static) under ``/world/<label>``."""
        self._check_live()
        if self.error is not None:
            return
        base = scene.entity_part(self._forced_label or info.label)
        label, k = base, 2
        while label in self.labels:
            label, k = f"{base}-{k}", k + 1
        self._label = label
        self.labels.append(label)
        self.signals[label], self.rows[label] = [], 0
        self._bodies = tuple(scene.entity_part(b) for b in info.body_names)
        if info.model is None:  # an ODE model without MuJoCo bodies (e.g. Euler's equations): plots only
            self._tendons = None
            return
        self.cameras[label] = (np.array(info.model.stat.center, dtype=float).tolist(), float(info.model.stat.extent))
        scene.log_static_scene(self.rec, info.model, f"/world/{label}")
        scene.log_static_sites(self.rec, info.model, f"/world/{label}")
        self._tendons = scene.TendonPaths(info.model)

    def write(self, chunk: Any) -> None:
        """Log one chunk: a Transform3D per body per row and every signal as scalars."""
        self._check_live()
        if self.error is not None:
            return
        if self._label is None:
            raise RuntimeError("RerunSink.write called before open")
        label, t = self._label, np.asarray(chunk.t, dtype=float)
        k = len(t)
        if k == 0:
            return
        tc = [time_column(t)]
        xpos, quat = scene.body_transforms(chunk.xpos, chunk.xquat)
        if xpos.shape[:2] != (k, len(self._bodies)):
            raise ValueError(f"chunk poses must have shape ({k}, {len(self._bodies)}, 3), got {xpos.shape}")
        for b, body in enumerate(self._bodies):
            self.rec.send_columns(
                f"/world/{label}/{body}",
                indexes=tc,
                columns=rr.Transform3D.columns(translation=xpos[:, b], quaternion=quat[:, b]),
            )
        if self._tendons is not None:
            self._tendons.log(self.rec, f"/world/{label}", tc, xpos, np.asarray(chunk.xquat, dtype=float), self._styled)
        self.t_end = max(self.t_end, float(t[-1]))
        new = self.log_signals(label, t, chunk.signals, _time=tc)
        self.rows[label] += k
        if new and self._blueprint_arg is None:
            self._send_blueprint()

    def close(self) -> None:
        """End the run (the recording stays open for the study's next run); flushes the stream."""
        if self._finished:
            return
        self._label = None
        self._flush()

    def _flush(self) -> None:
        """Flush the stream into its sinks. With a file, a flush that fails, or that does not make the file
        grow for FLUSH_STALL s, means Rerun's writer stopped: :attr:`error` is set (see the class)."""
        if self.error is not None:
            return
        if self.path is None:  # memory, or a viewer without a file
            self.rec.flush()
            return
        size = _size(self.path)
        while True:
            try:
                self.rec.flush(timeout_sec=FLUSH_STALL)
                return
            except RuntimeError as exc:  # the writer stopped, or the flush timed out
                grown = _size(self.path)
                if grown > size:  # still writing: a slow disk, wait on
                    size = grown
                    continue
                self.error = f"Rerun's file writer stopped ({exc})"
                _abandon(self.rec)
                return

    # ------------------------------------------------------------------ extras
    def log_signals(
        self, label: str, t: np.ndarray, signals: Mapping[str, np.ndarray], *, _time: list[Any] | None = None
    ) -> bool:
        """Log named signals (leading axis = rows of ``t``) under ``/plots/<label>/``.

        Returns True when a signal appeared for the first time. Usable without a simulation run,
        e.g. for a study's own integration.
        """
        self._check_live()
        if self.error is not None:
            return False
        t = np.asarray(t, dtype=float)
        tc = _time or [time_column(t)]
        label = scene.entity_part(label)
        if label not in self.signals:
            self.labels.append(label)
            self.signals[label], self.rows[label] = [], 0
        new = False
        for name, values in signals.items():
            a = np.asarray(values, dtype=float)
            if a.shape[:1] != t.shape:
                raise ValueError(f"signal {name!r} has {a.shape[:1]} rows, expected {len(t)}")
            path = f"/plots/{label}/{scene.entity_part(name)}"
            if path not in self._styled:
                self.rec.log(path, rr.SeriesLines(names=component_names(name, a.shape[1:])), static=True)
                self._styled.add(path)
                self.signals[label].append(name)
                new = True
            self.rec.send_columns(path, indexes=tc, columns=rr.Scalars.columns(scalars=_flat(a)))
        return new

    def log_trajectory(self, label: str, arrays: Mapping[str, np.ndarray], *, only_new: bool = False) -> list[str]:
        """Log a study's trajectory dict (must hold ``t``) as plots of run ``label``; returns the names logged.

        Entries whose leading axis is not that of ``t`` are left out; with ``only_new`` so are names
        some run already logged, bare or prefixed with the run's label (``sigma`` or ``eqv_T`` when the
        ``mujoco`` run logged ``sigma`` and the ``eqv`` run ``T``).
        """
        if "t" not in arrays:
            raise ValueError("trajectory must contain 't'")
        if self.error is not None:
            return []
        t = np.asarray(arrays["t"], dtype=float)
        seen = (
            (
                {n for names in self.signals.values() for n in names}
                | {f"{lab}_{n}" for lab, names in self.signals.items() for n in names}
            )
            if only_new
            else set()
        )
        sig = {
            k: v
            for k, v in arrays.items()
            if k != "t" and k not in seen and np.shape(v)[:1] == t.shape and np.asarray(v).dtype.kind in "fiub"
        }
        if not sig:
            return []
        if len(t):
            self.t_end = max(self.t_end, float(t[-1]))
        new = self.log_signals(label, t, sig)
        if new and self._blueprint_arg is None:
            self._send_blueprint()
        return list(sig)

    def _send_blueprint(self) -> None:
        from viz.blueprints import study_blueprint

        self._sent_t_end = self.t_end
        self.rec.send_blueprint(
            study_blueprint(self.figures, self.signals, self.t_end, self.cameras), make_active=True, make_default=True
        )

    def _check_live(self) -> None:
        if self._finished:
            raise RuntimeError(f"the recording of study {self.study!r} is finished")

    def memory_bytes(self) -> bytes:
        """The recording so far as .rrd bytes (``"memory"`` mode only)."""
        if self._memory is None:
            raise RuntimeError("memory_bytes needs mode 'memory'")
        self.rec.flush()
        return bytes(self._memory.drain_as_bytes())

    def finish(self) -> Path | None:
        """Flush and close the recording (writes the file footer); returns the .rrd path, if any.

        Raises :class:`RecordingError` when the file could not be written whole (:attr:`error`, or a
        file without its footer); the stream is closed either way.
        """
        if not self._finished:
            if self.error is None and self._blueprint_arg is None and self.labels and self._sent_t_end != self.t_end:
                self._send_blueprint()  # the final layout: every run, the whole time range
            self._flush()
            self._finished = True
            if self.error is None and self.mode != "memory":
                self.rec.disconnect()
                if self.path is not None and not _has_footer(self.path):
                    self.error = "the file is truncated (no footer)"
        if self.error is not None:
            raise RecordingError(errno.EIO, self.error, str(self.path))
        return self.path


def _has_footer(path: Path) -> bool:
    """Whether an .rrd file ends with its footer (False for a truncated file)."""
    import rerun_bindings

    check = getattr(rerun_bindings, "check_for_rrd_footer", None)
    if check is None:  # pragma: no cover - a rerun-sdk without the check
        return True
    try:
        return bool(check(str(path)))
    except (OSError, RuntimeError):  # gone, or unreadable: not a whole recording
        return False


class _Labelled:
    """A per-run view of a shared :class:`RerunSink` that fixes the run's label."""

    def __init__(self, sink: RerunSink, label: str) -> None:
        self.sink, self.label = sink, label

    def open(self, info: Any) -> None:
        previous, self.sink._forced_label = self.sink._forced_label, self.label
        try:
            self.sink.open(info)
        finally:
            self.sink._forced_label = previous

    def write(self, chunk: Any) -> None:
        self.sink.write(chunk)

    def close(self) -> None:
        self.sink.close()


def make_sink_factory(
    out_dir: str | os.PathLike[str],
    study: str,
    *,
    mode: str = "file",
    url: str | None = None,
    figures: Sequence[Any] = (),
    final_dir: str | os.PathLike[str] | None = None,
) -> tuple[Callable[[str], list[Any]], Callable[[Mapping[str, np.ndarray] | None], Path | None]]:
    """Sinks for the study runner: ``factory(label) -> [sink]`` and ``finish() -> Path | None``.

    ``mode``: ``"file"`` writes ``out_dir/recording.rrd``; ``"spawn"`` opens the viewer and also
    writes the file (falls back to the file alone, with a one-line message, when no display is set
    or the viewer binary is missing); ``"connect"`` streams to ``url`` (default
    ``rerun+http://127.0.0.1:9876/relay``) and writes the file, after checking that the port accepts
    connections (else the file alone, with a message); ``"none"`` logs nothing.
    The recording is created at the first ``factory`` call, or by ``finish(trajectory)`` (see there),
    which raises :class:`RecordingError` when the file could not be written whole.
    ``final_dir``: where the run directory will be once committed (the study runner writes into a
    temporary one); the messages name the recording there.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    path = Path(out_dir) / "recording.rrd"
    shown = Path(final_dir) / path.name if final_dir is not None else path
    url = url or DEFAULT_URL
    state: dict[str, RerunSink | None] = {"sink": None}
    if mode == "none":
        return (lambda label: []), (lambda trajectory=None: None)

    def resolved() -> str:
        if mode == "spawn":
            if not has_display():
                print(
                    f"rerun: no display (DISPLAY/WAYLAND_DISPLAY unset); writing {shown} instead "
                    f"(open it later with `eqv view {shown}`)",
                    file=sys.stderr,
                )
                return "file"
            if viewer_executable() is None:
                print(f"rerun: viewer binary not found; writing {shown} instead", file=sys.stderr)
                return "file"
        if mode == "connect" and not port_open(url):
            print(f"rerun: no viewer listening at {url}; writing {shown} instead", file=sys.stderr)
            return "file"
        return mode

    def sink() -> RerunSink:
        if state["sink"] is None:
            m = resolved()
            state["sink"] = (
                RerunSink(path, study=study, figures=figures)
                if m == "file"
                else RerunSink(m, study=study, figures=figures, url=url, save_to=path)
            )
        sink = state["sink"]
        assert sink is not None
        return sink

    def factory(label: str) -> list[Any]:
        return [_Labelled(sink(), label)]

    def finish(trajectory: Mapping[str, np.ndarray] | None = None) -> Path | None:
        """Close the recording. With the study's ``trajectory`` (dict with ``t``), its signals that no
        run logged (derived ones, or all of them for a study without simulate runs) go to
        ``/plots/study/...`` first, so every study gets a recording."""
        s = state["sink"]
        if trajectory is not None and "t" in trajectory and (s is None or not s._finished):
            from viz.blueprints import STUDY_LABEL

            sink().log_trajectory(STUDY_LABEL, trajectory, only_new=True)
            s = state["sink"]
        return None if s is None else s.finish()

    return factory, finish


def view(path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], *, port: int = VIEWER_PORT) -> int:
    """Open a saved recording in the native viewer (``eqv view PATH``) at its end state; returns an exit code.

    Parameters
    ----------
    path : path, or a sequence of paths
        A ``.rrd`` file, or a run directory holding ``recording.rrd``; several are opened in one
        viewer, the last one shown.
    port : int
        The viewer's port: a viewer already listening there shows the recording, else one is
        started there (detached: it outlives this process).

    Returns
    -------
    int
        0 when a viewer shows the recording; 2 (with one line on stderr) when there is no such file (bad
        input, as everywhere in the CLI); 1 (one line) when there is no display or no viewer binary
        (without blocking), or when the viewer started does not come up.

    Notes
    -----
    Rerun 0.41 took the time cursor's play state from the blueprint; 0.47 has no such blueprint
    field and plays a saved file from t = 0. So the viewer is started and driven through its control
    API (``rr.Viewer``): open the file, then ``set_time("sim_time", play_state="following")``, which
    puts the cursor at the last recorded time. If ``port`` is held by something that does not answer
    the control API (e.g. a relay without a viewer), a new viewer on a free port opens the file, from
    t = 0; if the viewer does not take the cursor, it still shows the file. Either way one line says so.
    """
    paths = [Path(x) for x in ([path] if isinstance(path, (str, os.PathLike)) else path)]
    paths = [x / "recording.rrd" if x.is_dir() else x for x in paths]
    for p in paths:
        if not p.is_file():
            print(
                f"eqv view: no recording at {p}: expected a .rrd file or a run directory holding recording.rrd",
                file=sys.stderr,
            )
            return 2
    p = paths[-1]
    if not has_display():
        print(
            f"eqv view: no display (DISPLAY/WAYLAND_DISPLAY unset); copy {p} to a machine with a display "
            f"and run `rerun {p}`",
            file=sys.stderr,
        )
        return 1
    exe = viewer_executable()
    if exe is None:
        print("eqv view: Rerun viewer binary not found (install rerun-sdk)", file=sys.stderr)
        return 1
    targets = [str(x.resolve()) for x in paths]
    held = port_open(f"rerun+http://127.0.0.1:{port}/relay")  # then spawn() starts no viewer but uses it
    try:
        viewer = rr.Viewer.spawn(port=port, executable_path=exe, detach_process=True, hide_welcome_screen=True)
        for target in targets:
            viewer.open(target)
    except (OSError, RuntimeError) as exc:
        if not held:  # the viewer started here does not answer: it did not come up (e.g. a bad DISPLAY)
            print(f"eqv view: the Rerun viewer did not start ({_first_line(exc)}); try `rerun {p}`", file=sys.stderr)
            return 1
        print(  # the port is held by something that is not a viewer, e.g. a relay
            f"eqv view: no Rerun viewer answers on port {port} ({_first_line(exc)}); a new viewer plays {p} from t = 0",
            file=sys.stderr,
        )
        subprocess.Popen([exe, "--new", *targets], start_new_session=True)
        return 0
    try:
        viewer.set_time(TIMELINE, play_state="following")
    except (OSError, RuntimeError) as exc:
        print(f"eqv view: the viewer plays {p} from t = 0 ({_first_line(exc)})", file=sys.stderr)
    return 0


def _first_line(exc: BaseException) -> str:
    """An exception's message, first line only (gRPC errors append their metadata)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def read_rrd(path: str | os.PathLike[str]) -> dict[str, dict[str, np.ndarray]]:
    """Read a recording back: entity path -> {column name: array} for the ``sim_time`` chunks.

    Component cells are stacked into (rows, instances[, 3|4]) arrays; ``sim_time`` is int64 ns.
    Static chunks are returned under the entity path with key ``"static:" + column``.
    """
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list[Any]]] = {}
    for c in RrdReader(str(path)).stream().to_chunks():
        rb = c.to_record_batch()
        cols = out.setdefault(c.entity_path, {})
        names = rb.schema.names
        static = TIMELINE not in names
        for n in names:
            if n in ("log_time",) or n.startswith("rerun.") or n == "row_id":
                continue
            col = rb.column(n)
            if n == TIMELINE:
                cols.setdefault(n, []).append(col.cast(pa.int64()).to_numpy())
            else:
                key = f"static:{n}" if static else n
                cols.setdefault(key, []).append(col.to_pylist())
    res: dict[str, dict[str, np.ndarray]] = {}
    for ent, cols in out.items():
        res[ent] = {}
        for n, parts in cols.items():
            if n == TIMELINE:
                res[ent][n] = np.concatenate(parts)
            else:
                rows = [r for p in parts for r in p]
                try:
                    res[ent][n] = np.array(rows, dtype=float)
                except (ValueError, TypeError):
                    res[ent][n] = np.array(rows, dtype=object)
    return res


__all__ = [
    "RerunSink",
    "RecordingError",
    "make_sink_factory",
    "view",
    "read_rrd",
    "time_column",
    "DEFAULT_URL",
    "TIMELINE",
]
