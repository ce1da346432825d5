"""The run manifest: what a run directory held when it was committed, so a reader can check it.

``DIR/NAME/manifest.json`` is written by the study runner just before the run takes its place
(:class:`eqv.lab.rundir.RunDirectory`), as the last file of the run::

    {"format": 1, "run_id": "20261215T201500-1a2b3c4d", "status": "complete", "whole": true,
     "files": {"results.json": {"bytes": 5159, "sha256": "9f2c..."}, "trajectory.npz": {...}, ...}}

``whole`` is true for a run that completed and wrote every file (status ``complete``, no write
error): only such a run is a *complete run*, which a later run that does not complete never
replaces. :func:`verify` checks a run directory against its manifest (every listed file present,
with its size and SHA-256) and cross-checks the ``run_id`` of ``results.json``, the manifest and
the trajectory (``trajectory.npz`` / ``trajectory.partial.npz`` carry a ``run_id`` entry).
``results.json`` names its manifest (``"manifest": "manifest.json"``), so a deleted manifest is
noticed; a directory written before manifests existed is *unverified*: only the ``run_id`` of its
trajectory is checked.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from eqv.errors import InputError

NAME = "manifest.json"
FORMAT = 1

#: The trajectory files of a run, each with a ``run_id`` entry.
TRAJECTORIES = ("trajectory.npz", "trajectory.partial.npz")


def sha256(path: Path) -> str:
    """The SHA-256 of a file's contents (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files(root: Path) -> list[str]:
    """Every regular file under ``root`` except the manifest, as sorted POSIX paths relative to it."""
    out = []
    for dirpath, _, names in os.walk(root):
        for n in names:
            p = Path(dirpath) / n
            rel = p.relative_to(root).as_posix()
            if rel != NAME and p.is_file() and not p.is_symlink():
                out.append(rel)
    return sorted(out)


def write(run_dir: Path, *, run_id: str, status: str, whole: bool) -> None:
    """Write ``run_dir/manifest.json`` listing every file in ``run_dir`` with its size and SHA-256.

    Raises ``OSError`` when a file cannot be read or the manifest cannot be written.
    """
    files = {rel: {"bytes": (run_dir / rel).stat().st_size, "sha256": sha256(run_dir / rel)} for rel in _files(run_dir)}
    doc = {"format": FORMAT, "run_id": run_id, "status": status, "whole": bool(whole), "files": files}
    path = run_dir / NAME
    with open(path, "w") as f:
        f.write(json.dumps(doc, indent=1))
        f.flush()
        os.fsync(f.fileno())


def read(run_dir: Path) -> dict[str, Any] | None:
    """The manifest of ``run_dir``, or None when it has none. Raises ``ValueError`` naming what is
    malformed (``OSError`` when it cannot be read)."""
    path = run_dir / NAME
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
    except RecursionError:
        raise InputError(f"{NAME} is nested too deeply") from None
    files = doc.get("files") if isinstance(doc, dict) else None
    if not isinstance(files, dict) or not all(
        isinstance(v, dict) and isinstance(v.get("sha256"), str) and isinstance(v.get("bytes"), int)
        for v in files.values()
    ):
        raise InputError(f"{NAME}: expected an object with 'files' mapping names to their 'bytes' and 'sha256'")
    return doc


def holds_whole_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a complete run: its manifest says so, or (a directory written before
    manifests) its ``results.json`` has status ``complete`` and no write error. False for anything
    unreadable: a failed run, or no run at all."""
    try:
        doc = read(run_dir)
        if doc is not None:
            return doc.get("whole") is True
        res = json.loads((run_dir / "results.json").read_text())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(res, dict) and res.get("status", "complete") == "complete" and not res.get("write_errors")


def run_id_of(path: Path) -> str | None:
    """The ``run_id`` entry of a trajectory ``.npz`` (None without one). Raises ``ValueError`` /
    ``OSError`` when the file cannot be read."""
    import zipfile

    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["run_id"]) if "run_id" in z.files else None
    except zipfile.BadZipFile as exc:
        raise InputError(f"not an .npz file ({exc})") from None


@dataclass
class Verification:
    """What :func:`verify` found: whether there is a manifest, the problems (each one line naming a
    file) and notes (files added after the commit, which the report does not show)."""

    manifest: bool
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    listed: frozenset[str] = frozenset()

    @property
    def trusted(self) -> bool:
        """No problem found (a directory without a manifest is trusted only as far as it was checked)."""
        return not self.problems

    def summary(self) -> str:
        """``verified``, ``unverified (no manifest)`` or the problems, for one table cell."""
        if self.problems:
            return "; ".join(self.problems)
        return "verified" if self.manifest else "unverified (no manifest)"


def verify(run_dir: Path, results: dict[str, Any]) -> Verification:
    """Check ``run_dir`` against its manifest and cross-check the ``run_id`` of its files.

    Parameters
    ----------
    run_dir : Path
        A committed run directory.
    results : dict
        Its ``results.json``, already read.
    """
    run_id = results.get("run_id")
    try:
        doc = read(run_dir)
    except (OSError, ValueError) as exc:
        return Verification(manifest=True, problems=[f"{NAME} cannot be read: {exc}"])
    v = Verification(manifest=doc is not None)
    if doc is None:
        if results.get("manifest") == NAME:  # the run wrote one
            v.problems.append(f"{NAME} is missing (results.json says the run wrote one)")
        # else written before manifests: unverified, only the run_id of a trajectory is checked
    else:
        files: dict[str, dict[str, Any]] = doc["files"]
        v.listed = frozenset(files)
        if doc.get("run_id") != run_id:
            v.problems.append(f"results.json has run_id {run_id!r}, {NAME} {doc.get('run_id')!r}")
        for rel, want in files.items():
            p = run_dir / rel
            if not p.is_file():
                v.problems.append(f"{rel} is missing (listed in {NAME})")
            elif p.stat().st_size != want["bytes"] or sha256(p) != want["sha256"]:
                v.problems.append(
                    f"{rel} differs from the file committed (its SHA-256 in {NAME}): changed after the run"
                )
        added = [rel for rel in _files(run_dir) if rel not in files]
        if added:
            v.notes.append(f"not in {NAME} (added after the run, not shown): {', '.join(added)}")
    for name in TRAJECTORIES:
        p = run_dir / name
        if p.is_file():
            try:
                other = run_id_of(p)
            except (OSError, ValueError) as exc:
                v.problems.append(f"{name} cannot be read: {exc}")
                continue
            if other is None and not v.manifest:
                continue  # an old trajectory without the entry: unverified, as its directory
            if other != run_id:
                v.problems.append(f"{name} has run_id {other!r}, results.json {run_id!r}: from another run")
    return v
