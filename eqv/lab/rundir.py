"""The run-directory contract: one writer per directory, and a directory that always holds one whole run.

A run writes into a temporary sibling ``DIR/.NAME.tmp-RUNID`` and, when its files are written,
replaces ``DIR/NAME`` in one step: on Linux by ``renameat2(RENAME_EXCHANGE)`` (the old and the new
directory swap atomically, then the old one is removed), elsewhere by two renames with the old
directory parked as ``DIR/.NAME.old`` (restored by the next writer if a crash fell between them). So
after a crash at any moment ``DIR/NAME`` holds the previous run or the new one, never a mix and
never a stale file of an earlier run; leftovers of a crashed writer are removed by the next one.

``DIR/.NAME.lock`` (``fcntl.flock``, released by the kernel when the process dies) makes a second
writer stop at once with a message naming the holder (its pid, host and start time).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import json
import os
import shutil
import socket
import time
import uuid
from pathlib import Path
from types import TracebackType

from eqv.errors import EqvError, InputError

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows
    fcntl = None  # type: ignore[assignment]


class OutputError(EqvError, RuntimeError):
    """A result could not be written: the path and the cause (no space left, read-only, not a directory)."""


def describe_os_error(exc: OSError, path: Path | str) -> str:
    """One line naming the path and the cause of a failed write."""
    causes = {
        errno.ENOSPC: "no space left on the device",
        errno.EROFS: "the file system is read-only",
        errno.EACCES: "permission denied",
        errno.ENOTDIR: "a parent of it is a file, not a directory",
        errno.EEXIST: "it exists and is not a directory",
        errno.EDQUOT: "disk quota exceeded",
    }
    cause = causes.get(exc.errno or 0, exc.strerror or str(exc))
    return f"cannot write {path}: {cause}"


def new_run_id() -> str:
    """A unique id for one run: UTC time and random hex (``20261215T201500-1a2b3c4d``)."""
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + "-" + uuid.uuid4().hex[:8]


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2); False where the call is unavailable."""
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return False
    libc = ctypes.CDLL(libc_name, use_errno=True)
    fn = getattr(libc, "renameat2", None)
    if fn is None:
        return False
    AT_FDCWD = -100
    rc = fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):  # no renameat2 or no exchange on this file system
        return False
    raise OSError(err, os.strerror(err), str(b))


class DirectoryLock:
    """An exclusive ``fcntl.flock`` on ``path`` (created if missing) holding the writer's pid, host and start.

    :meth:`acquire` fails at once with :class:`~eqv.errors.InputError` naming the holder; the kernel
    releases the lock when the holding process dies, so a crashed writer never blocks the next one.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fd: int | None = None

    def acquire(self, *, what: str, run_id: str = "") -> None:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise InputError(describe_os_error(exc, self.path.parent)) from None
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.read(fd, 4096).decode(errors="replace").strip() or "another process"
                os.close(fd)
                raise InputError(
                    f"{what} is being written by {holder}; wait for it to finish or choose another --out"
                ) from None
        os.ftruncate(fd, 0)
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "run_id": run_id,
        }
        os.write(fd, json.dumps(info).encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:
                pass
            os.close(self._fd)  # closing releases the flock
            self._fd = None


class RunDirectory:
    """Context manager for writing one run into ``parent/name`` under the contract above.

    Use ``with RunDirectory(parent, name) as rd:`` then write files into ``rd.path`` (the
    temporary directory) and call ``rd.commit()``. Leaving the block without ``commit`` removes the
    temporary directory and leaves ``parent/name`` as it was.
    """

    def __init__(self, parent: str | os.PathLike[str], name: str, *, run_id: str | None = None) -> None:
        self.parent, self.name = Path(parent), name
        self.final = self.parent / name
        self.run_id = run_id or new_run_id()
        self.path = self.parent / f".{name}.tmp-{self.run_id}"
        self._old = self.parent / f".{name}.old"
        self._lock = DirectoryLock(self.parent / f".{name}.lock")
        self.committed = False

    # ------------------------------------------------------------------ locking
    def _acquire(self) -> None:
        try:
            self.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(describe_os_error(exc, self.parent)) from None
        if not self.parent.is_dir():
            raise InputError(f"--out {self.parent} is not a directory")
        self._lock.acquire(what=str(self.final), run_id=self.run_id)

    def _release(self) -> None:
        self._lock.release()

    def _recover(self) -> None:
        """Undo what a crashed writer left: a parked old directory without a final one, temporaries."""
        if self._old.exists() and not self.final.exists():
            os.rename(self._old, self.final)
        elif self._old.exists():
            shutil.rmtree(self._old, ignore_errors=True)
        for stale in self.parent.glob(f".{self.name}.tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)

    # ------------------------------------------------------------------ the protocol
    def __enter__(self) -> RunDirectory:
        self._acquire()
        try:
            self._recover()
            self.path.mkdir()
        except OSError as exc:
            self._release()
            raise InputError(describe_os_error(exc, self.path)) from None
        return self

    def commit(self) -> Path:
        """Replace ``parent/name`` by the run written into :attr:`path`; returns the final path."""
        try:
            if self.final.exists() or self.final.is_symlink():
                if self.final.is_dir() and _exchange(self.path, self.final):
                    shutil.rmtree(self.path, ignore_errors=True)  # the previous run, now at the temporary name
                else:
                    if not self.final.is_dir():
                        raise OutputError(f"cannot write {self.final}: it exists and is not a directory")
                    os.rename(self.final, self._old)
                    os.rename(self.path, self.final)
                    shutil.rmtree(self._old, ignore_errors=True)
            else:
                os.rename(self.path, self.final)
        except OSError as exc:
            raise OutputError(describe_os_error(exc, self.final)) from None
        self.committed = True
        return self.final

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            if not self.committed:
                shutil.rmtree(self.path, ignore_errors=True)
        finally:
            self._release()


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file and ``os.replace`` (a reader sees the old or the new file)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise OutputError(describe_os_error(exc, path)) from None
