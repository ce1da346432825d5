"""One compilation of a kernel at a time across the processes of a machine.

The workers of ``eqv run --workers`` and of a local sweep start with the same empty numba cache and
often need the same kernel at once (two VSCMG studies both compile the CMG face, the sim kernel, ...):
each compiled it in full, 8-19 CPU-s of a cold ``eqv run all`` on 2 workers (``bench/bench_coldstart.py``'s
"repeated" figure), and numba's cache written by processes at once is a known source of crashes
(numba/numba#4807, #10128, where numba's developers suggest a file lock). With :func:`install`, a process about to compile or load a cached kernel takes a file
lock for it (``fcntl.flock`` on a file named by the kernel's source, name and numba's cache directory):
the one that holds it compiles and writes numba's cache, and the others wait and then load that. Waiting
never takes longer than compiling again: the holder started first.

No deadlock: a process takes numba's own compiler lock first (so its threads take these locks one at a
time), then the kernels' locks down the call tree (a kernel compiles its callees while it holds its own),
which has no cycles; a kernel already held by this process (a recursive compile) is not locked again.
Installed by :mod:`eqv.lab.executor` in the processes that run tasks (local workers, the parent, Dask
workers); a program of its own calls :func:`install` (``EQV_COMPILE_LOCK=0``: never installed). Without ``fcntl`` (Windows) or with numba's
internals not as expected, nothing is installed.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
import threading
import time
from typing import Any, Iterator

try:
    import fcntl
except ImportError:  # pragma: no cover  (Windows)
    fcntl = None  # type: ignore[assignment]

_installed = False
_held: set[str] = set()  # this process's locks (taken under numba's compiler lock: one thread at a time)
_guard = threading.Lock()


def lock_dir() -> str:
    """Where the lock files are: the system's temporary directory (this machine's; a cache shared by
    machines on a network file system is not locked across them, whose CPUs may differ anyway)."""
    return os.path.join(tempfile.gettempdir(), f"eqv-compile-locks-{os.getuid() if hasattr(os, 'getuid') else 0}")


def _key(py_func: Any) -> str:
    """The lock's name: the kernel's source file, line and name, and numba's cache directory."""
    from numba.core import config

    code = py_func.__code__
    text = f"{code.co_filename}:{code.co_firstlineno}:{py_func.__qualname__}:{getattr(config, 'CACHE_DIR', '')}"
    return hashlib.sha1(text.encode()).hexdigest()[:20]


#: Longest wait for another process's compile (a process stopped while it holds a lock): then compile anyway.
WAIT_S = 600.0


def _acquire(fd: int) -> bool:
    """Take the exclusive lock of the open file ``fd``, waiting up to :data:`WAIT_S`; False where the
    file system refuses locks or the wait ran out (then the caller goes on without it)."""
    deadline = time.monotonic() + WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        except OSError:  # (no locks on this file system)
            return False


@contextlib.contextmanager
def kernel_lock(py_func: Any) -> Iterator[None]:
    """Hold the machine-wide lock of the kernel compiled from ``py_func`` (re-entrant in this process)."""
    key = _key(py_func)
    if fcntl is None or key in _held:
        yield
        return
    try:
        folder = lock_dir()
        os.makedirs(folder, exist_ok=True)
        fh = open(os.path.join(folder, key + ".lock"), "a")
    except OSError:  # (an unwritable place: no lock)
        yield
        return
    with fh:
        locked = _acquire(fh.fileno())
        _held.add(key)
        try:
            yield
        finally:
            _held.discard(key)
            if locked:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _cached(obj: Any) -> bool:
    """Whether the dispatcher or C function has numba's disk cache (``cache=True``)."""
    from numba.core.caching import NullCache

    cache = getattr(obj, "_cache", None)
    return cache is not None and not isinstance(cache, NullCache)


def install() -> bool:
    """Wrap numba's ``Dispatcher.compile`` and ``CFunc.compile`` (jit functions and C callbacks with
    ``cache=True``) with :func:`kernel_lock`; idempotent. Returns whether the locks are in place."""
    global _installed
    with _guard:
        if _installed:
            return True
        if fcntl is None or os.environ.get("EQV_COMPILE_LOCK", "1") == "0":
            return False
        try:
            from numba.core import sigutils
            from numba.core.ccallback import CFunc
            from numba.core.compiler_lock import global_compiler_lock
            from numba.core.dispatcher import Dispatcher
        except ImportError:  # pragma: no cover
            return False
        if not (callable(getattr(Dispatcher, "compile", None)) and callable(getattr(CFunc, "compile", None))):
            return False  # pragma: no cover
        jit_compile, cfunc_compile = Dispatcher.compile, CFunc.compile

        def compile_jit(self: Any, sig: Any) -> Any:
            # (typing a caller asks again for every call site: a signature already here takes no lock)
            if not _cached(self) or tuple(sigutils.normalize_signature(sig)[0]) in self.overloads:
                return jit_compile(self, sig)
            with global_compiler_lock, kernel_lock(self.py_func):
                return jit_compile(self, sig)

        def compile_cfunc(self: Any) -> Any:
            if not _cached(self):
                return cfunc_compile(self)
            with global_compiler_lock, kernel_lock(self._pyfunc):
                return cfunc_compile(self)

        Dispatcher.compile = compile_jit  # type: ignore[method-assign]
        CFunc.compile = compile_cfunc  # type: ignore[method-assign]
        _installed = True
        return True
