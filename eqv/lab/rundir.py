"""The run-directory contract: one writer per directory, and a directory that always holds one whole run.

A run writes into a temporary sibling ``DIR/.NAME.tmp-RUNID`` and, when its files are written,
replaces ``DIR/NAME`` in one step: on Linux by ``renameat2(RENAME_EXCHANGE)`` (the old and the new
directory swap atomically, then the old one is removed), elsewhere by two renames with the old
directory parked as ``DIR/.NAME.old`` (restored by the next writer if a crash fell between them). So
after a crash at any moment ``DIR/NAME`` holds the previous run or the new one, never a mix and
never a stale file of an earlier run; leftovers of a crashed writer are removed by the next one.

A run that does not complete (failed, interrupted, or with a file it could not write) never replaces a
complete one (:func:`eqv.lab.manifest.holds_whole_run`): it is committed beside it, as
``DIR/NAME.STATUS-RUNID`` (``mrp-tumble.failed-20261215T201500-1a2b3c4d``; STATUS ``failed``,
``interrupted`` or ``incomplete``), and kept there; where ``DIR/NAME`` holds no complete run it takes
its place as before. ``DIR/NAME`` that is a symbolic link, or not a directory, is refused before the
run starts (the swap would replace the link, not the run it points to).

``DIR/.NAME.lock`` (``fcntl.flock``, released by the kernel when the process dies, not shared with
forked children) makes a second writer stop at once with a message naming the holder (its pid, host
and start time); a lock still held for a process that is gone (by orphans of a killed writer, or
naming a pid now reused) is taken over with a one-line note (:class:`DirectoryLock`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import json
import os
import re
import shutil
import socket
import sys
import time
import uuid
from pathlib import Path
from types import TracebackType

from eqv.errors import EqvError, InputError
from eqv.lab import manifest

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
        errno.EFBIG: "the file size limit was reached (ulimit -f)",
    }
    cause = causes.get(exc.errno or 0, exc.strerror or str(exc))
    return f"cannot write {path}: {cause}"


def new_run_id() -> str:
    """A unique id for one run: UTC time and random hex (``20261215T201500-1a2b3c4d``)."""
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + "-" + uuid.uuid4().hex[:8]


#: ``NAME.STATUS-RUNID``: a run that did not complete, kept beside the complete run ``NAME``.
ATTEMPT = re.compile(r"^(?P<name>.+)\.(?P<status>failed|interrupted|incomplete)-(?P<run_id>[^/]+)$")


def attempt_name(name: str, status: str, run_id: str) -> str:
    """The directory name of a run of ``name`` that did not complete (``status``), kept beside it."""
    return f"{name}.{status}-{run_id}"


def _remove(path: Path) -> None:
    """Remove a directory tree, a file or a symbolic link (never what a link points to); errors ignored."""
    if path.is_symlink() or path.is_file():
        try:
            path.unlink()
        except OSError:
            pass
    else:
        shutil.rmtree(path, ignore_errors=True)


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


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """State letter and start time (clock ticks after boot) of ``pid`` from ``/proc/PID/stat``; None
    where there is no such file (not Linux, or no such process)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[-1].split()  # after the command name, which may hold spaces
    try:
        return fields[0], int(fields[19])
    except (IndexError, ValueError):  # pragma: no cover - a malformed stat line
        return None


def _holder_gone(info: dict[str, object]) -> str | None:
    """Why the process a lock file names no longer holds it ("no longer running", "pid now belongs to
    another process"), or None when it is alive or cannot be checked (no pid, another host)."""
    pid = info.get("pid")
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0 or info.get("host") != socket.gethostname():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return "no longer running"
    except PermissionError:  # alive, another user's
        pass
    except OSError:  # pragma: no cover - e.g. Windows without such a process
        return "no longer running"
    stat = _proc_stat(pid)
    if stat is not None and stat[0] in ("Z", "X"):
        return "no longer running"
    recorded = info.get("start_ticks")
    if stat is not None and isinstance(recorded, int) and recorded != stat[1]:
        return "pid now belongs to another process"
    return None


#: Locks held by this process; a forked child closes (never unlocks) its copies, so only their taker holds them.
_HELD: set[DirectoryLock] = set()


def _forget_locks_in_child() -> None:
    for lock in list(_HELD):
        if lock._fd is not None:
            try:
                os.close(lock._fd)  # the parent's descriptor keeps the flock; this child no longer shares it
            except OSError:
                pass
            lock._fd = None
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_locks_in_child)


class DirectoryLock:
    """An exclusive ``fcntl.flock`` on ``path`` (created if missing) holding the writer's pid, host and start.

    The kernel releases the lock when the holding process dies, and forked children (worker processes)
    do not share it, so a crashed writer never blocks the next one. :meth:`acquire` checks a lock that
    is held: if the process its file names is dead, or alive with another start time than the one
    recorded (a reused pid; ``/proc/PID/stat``), the lock is stale (e.g. still shared by orphans of the
    dead writer) and is taken over, with a one-line note on stderr: a new lock file replaces it
    atomically, under an flock of the directory so that two takers cannot both win. A live holder
    (or one on another host) makes :meth:`acquire` fail at once with :class:`~eqv.errors.InputError`
    naming it and the command that shows it. Without ``fcntl`` (Windows) there is no lock.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._fd: int | None = None

    def _info(self, run_id: str) -> bytes:
        stat = _proc_stat(os.getpid())
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "run_id": run_id,
            "start_ticks": None if stat is None else stat[1],
        }
        return json.dumps(info).encode()

    def _open(self) -> int:
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise InputError(describe_os_error(exc, self.path.parent)) from None

    def _try_lock(self, fd: int) -> str:
        """flock ``fd``: "ours", "held" (by another open file) or "replaced" (locked, but ``path`` names
        another file now: a taker replaced it)."""
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return "held"
        try:
            st, cur = os.fstat(fd), os.stat(self.path)
        except OSError:  # removed meanwhile
            return "replaced"
        return "ours" if (st.st_dev, st.st_ino) == (cur.st_dev, cur.st_ino) else "replaced"

    @staticmethod
    def _holder(fd: int) -> tuple[str, dict[str, object]]:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 4096).decode(errors="replace").strip()
        try:
            info = json.loads(text)
        except ValueError:
            info = None
        return text or "another process", info if isinstance(info, dict) else {}

    @staticmethod
    def _refuse(what: str, holder: str, info: dict[str, object]) -> InputError:
        pid = info.get("pid")
        check = f" (see it with: ps -o pid,lstart,args -p {pid})" if isinstance(pid, int) else ""
        return InputError(f"{what} is being written by {holder}; wait for it to finish or choose another --out{check}")

    def acquire(self, *, what: str, run_id: str = "") -> None:
        fd = self._open()
        if fcntl is not None:
            fd = self._lock_or_take_over(fd, what)
        try:
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, self._info(run_id))
        except OSError as exc:
            os.close(fd)
            raise InputError(describe_os_error(exc, self.path)) from None
        self._fd = fd
        _HELD.add(self)

    def _lock_or_take_over(self, fd: int, what: str) -> int:
        """The locked descriptor of ``path`` (``fd``, or a new one when the file at ``path`` changed or a
        stale lock was taken over); every other descriptor is closed, on errors too."""
        for _ in range(5):
            state = self._try_lock(fd)
            if state == "ours":
                return fd
            if state == "held":
                holder, info = self._holder(fd)
                if _holder_gone(info) is None:
                    os.close(fd)
                    raise self._refuse(what, holder, info)
            os.close(fd)
            taken = self._take_over(what) if state == "held" else None
            if taken is not None:
                return taken
            fd = self._open()  # the file at path changed: look again
        raise InputError(f"{what}: the lock {self.path} keeps changing hands; try again")

    def _take_over(self, what: str) -> int | None:
        """Under an flock of the directory (one taker at a time): if the file at ``path`` is still held for
        a process that is gone, put a new locked file in its place (one rename) and return its descriptor;
        the lock's descriptor if it was freed meanwhile; None if the file at ``path`` changed."""
        try:
            dfd = os.open(self.path.parent, os.O_RDONLY)
        except OSError as exc:
            raise InputError(describe_os_error(exc, self.path.parent)) from None
        try:
            deadline = time.monotonic() + 2.0
            while True:
                try:
                    fcntl.flock(dfd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise InputError(f"{what}: another process is taking over the lock {self.path}") from None
                    time.sleep(0.02)
                except OSError:  # pragma: no cover - a file system without directory locks: no guard
                    break
            fd = self._open()
            state = self._try_lock(fd)
            if state == "ours":  # freed meanwhile: an ordinary acquisition
                return fd
            holder, info = self._holder(fd)
            os.close(fd)
            if state == "replaced":
                return None
            why = _holder_gone(info)
            if why is None:  # another taker won
                raise self._refuse(what, holder, info)
            new = self.path.with_name(f"{self.path.name}.{os.getpid()}.new")
            try:
                nfd = os.open(new, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
            except OSError as exc:
                raise InputError(describe_os_error(exc, new)) from None
            try:
                fcntl.flock(nfd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                os.rename(new, self.path)
            except OSError as exc:
                os.close(nfd)
                new.unlink(missing_ok=True)
                raise InputError(describe_os_error(exc, self.path)) from None
            print(f"eqv: note: took over the stale lock {self.path} of pid {info.get('pid')} ({why})", file=sys.stderr)
            return nfd
        finally:
            os.close(dfd)  # releases the directory's flock

    def release(self) -> None:
        _HELD.discard(self)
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
    temporary directory) and call ``rd.commit()`` (``rd.commit(whole=False, status=...)`` for a run
    that did not complete: kept beside a complete ``parent/name``). Leaving the block without
    ``commit`` removes the temporary directory and leaves ``parent/name`` as it was. Entering refuses
    (:class:`~eqv.errors.InputError`) a ``parent/name`` that is a symbolic link or not a directory.
    """

    def __init__(self, parent: str | os.PathLike[str], name: str, *, run_id: str | None = None) -> None:
        self.parent, self.name = Path(parent), name
        self.final = self.parent / name
        self.run_id = run_id or new_run_id()
        self.path = self.parent / f".{name}.tmp-{self.run_id}"
        self._old = self.parent / f".{name}.old"
        self._lock = DirectoryLock(self.parent / f".{name}.lock")
        self.committed = False
        self.kept_beside = False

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
            _remove(self._old)
        for stale in self.parent.glob(f".{self.name}.tmp-*"):
            _remove(stale)

    # ------------------------------------------------------------------ the protocol
    def __enter__(self) -> RunDirectory:
        self._acquire()
        try:
            self._recover()
            self._check_final()
            self.path.mkdir()
        except OSError as exc:
            self._release()
            raise InputError(describe_os_error(exc, self.path)) from None
        except InputError:
            self._release()
            raise
        return self

    def _check_final(self) -> None:
        """Refuse a ``parent/name`` that the commit could not replace as a run: a symbolic link (the swap
        would move the link and leave the run it points to) or something that is not a directory."""
        if self.final.is_symlink():
            raise InputError(
                f"{self.final} is a symbolic link (to {os.readlink(self.final)}); eqv run replaces DIR/NAME "
                "as a whole: remove the link, or set --out to the directory that holds its target"
            )
        if self.final.exists() and not self.final.is_dir():
            raise InputError(f"cannot write {self.final}: it exists and is not a directory")

    def commit(self, *, whole: bool = True, status: str = "failed") -> Path:
        """Commit the run written into :attr:`path` and return where it now is.

        A ``whole`` run (complete, every file written) replaces ``parent/name``; so does one that is not
        whole when ``parent/name`` holds no complete run. Otherwise the run is kept beside the complete
        one, as ``parent/NAME.STATUS-RUNID`` (``status``: ``failed``, ``interrupted`` or ``incomplete``),
        and :attr:`kept_beside` is set.
        """
        try:
            if not whole and manifest.holds_whole_run(self.final):
                beside = self.parent / attempt_name(self.name, status, self.run_id)
                os.rename(self.path, beside)
                self.committed, self.kept_beside = True, True
                return beside
            if self.final.exists() or self.final.is_symlink():
                if self.final.is_symlink() or not self.final.is_dir():  # appeared after the check at the start
                    raise OutputError(f"cannot write {self.final}: it exists and is not a directory of runs")
                if _exchange(self.path, self.final):
                    _remove(self.path)  # the previous run, now at the temporary name
                else:
                    os.rename(self.final, self._old)
                    os.rename(self.path, self.final)
                    _remove(self._old)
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
                _remove(self.path)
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
