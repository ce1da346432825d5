"""eqv.compile_lock: processes that need the same kernel compile it once; the others load its cache."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("fcntl")

KERNEL = """
import numba, numpy as np

@numba.njit(cache=True)
def f(x):
    s = 0.0
    for i in range(x.shape[0]):
        s += np.sin(x[i]) * np.cos(x[i])
    return s
"""

HOLDER = """
import sys, numpy as np
from eqv import compile_lock
compile_lock.install()
import kern
with compile_lock.kernel_lock(kern.f.py_func):
    print("locked", flush=True)
    sys.stdin.readline()
    kern.f(np.ones(3))
d = kern.f.stats
print("holder", sum(d.cache_hits.values()), sum(d.cache_misses.values()), flush=True)
"""

WAITER = """
import numpy as np
from eqv import compile_lock
compile_lock.install()
import kern
print("calling", flush=True)
kern.f(np.ones(3))
d = kern.f.stats
print("waiter", sum(d.cache_hits.values()), sum(d.cache_misses.values()), flush=True)
"""


def _start(code: str, env: dict[str, str], cwd: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, env=env, text=True, stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip


def test_a_second_process_waits_for_the_compile_and_loads_the_cache(tmp_path):
    # The holder takes the kernel's lock, then the waiter asks for the kernel; the holder compiles only a
    # second later. Without the lock the waiter compiles in that second (a cache miss of its own); with
    # it, it waits and loads what the holder wrote (a hit, no miss).
    (tmp_path / "kern.py").write_text(KERNEL)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), EQV_COMPILE_LOCK="1")
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    holder = _start(HOLDER, env, str(tmp_path))
    assert holder.stdout is not None and holder.stdin is not None
    assert holder.stdout.readline().strip() == "locked", holder.stderr.read() if holder.stderr else ""
    waiter = _start(WAITER, env, str(tmp_path))
    assert waiter.stdout is not None
    assert waiter.stdout.readline().strip() == "calling"
    time.sleep(1.0)
    assert waiter.poll() is None  # still waiting for the lock
    holder.stdin.write("go\n")
    holder.stdin.flush()
    out_h, err_h = holder.communicate(timeout=120)
    out_w, err_w = waiter.communicate(timeout=120)
    assert holder.returncode == 0, err_h
    assert waiter.returncode == 0, err_w
    assert out_h.split() == ["holder", "0", "1"]  # compiled it
    assert out_w.split() == ["waiter", "1", "0"]  # loaded it


def test_install_is_idempotent_and_can_be_left_out(tmp_path):
    code = (
        "from eqv import compile_lock; import numba.core.dispatcher as d; "
        "print(compile_lock.install(), compile_lock.install(), d.Dispatcher.compile.__name__)"
    )
    for flag, said in (("1", "True True compile_jit"), ("0", "False False compile")):
        env = dict(os.environ, EQV_COMPILE_LOCK=flag, NUMBA_CACHE_DIR=str(tmp_path))
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == said


def test_the_executor_installs_it_in_its_workers(tmp_path):
    from eqv.lab.executor import Executor

    with Executor(workers=2) as ex:
        names = set(ex.map_unordered([(_compile_name, ()), (_compile_name, ())]))
    assert names == {"compile_jit"}


def _compile_name() -> str:
    import numba.core.dispatcher as d

    return str(d.Dispatcher.compile.__name__)
