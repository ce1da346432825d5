"""Cold start of ``eqv run all``: a run with an empty numba cache against the warm run right after it.

Run: ``python bench/bench_coldstart.py [--workers N] [--json] [-- EXTRA eqv run ARGS]``. Points
``NUMBA_CACHE_DIR`` at a fresh empty directory, runs ``eqv run all --out DIR`` there (cold), then the same
again with the cache that run filled (warm), one after the other. Prints the wall time and the CPU time
(user + sys of the run and all its worker processes, as ``/usr/bin/time`` counts them) of both, and the
compilation the cold run did: numba's ``numba:compile`` events (:mod:`numba.core.event`) of every process,
per kernel its own CPU time (the compiling thread's, nested compiles of other kernels subtracted) and its
inclusive time, summed over processes, and the part repeated by a process other than the kernel's first
(two workers compiling one kernel at once) (a C callback's, ``numba.cfunc``, as ``cfunc NAME``: it fires no
event, so its compile is timed around ``CFunc.compile``, a cache load when warm); the kernels of this
project that one process compiled for more than one signature (``variants``: the arguments that differ,
e.g. a C- against an A-layout matrix, each a whole second compile); and each study's cold and warm
``wall_time_s``. ``--study NAME``
(repeatable) runs those studies instead of ``all``; ``--keep DIR`` keeps both runs' output (to compare
their metrics, e.g. with a run of another tree).

``--prebuilt`` measures the lever of a kernel cache built once elsewhere: it copies this project's packages
(``eqv``, ``controllers``, ``viz``, and ``models``, ``sweeps``) twice into fresh directories, runs there with
numba's in-tree cache (``__pycache__`` next to the sources) and ``NUMBA_CPU_NAME`` (``--cpu``, default
``generic``: any x86-64), fills the first copy's cache (the ``build`` run), copies its cache files into
the second copy, and runs that (``prebuilt``) and again (``warm``): the gap of a first run that finds a
cache built in another checkout, and the cache's size.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from typing import Any

_LOG_ENV = "EQV_BENCH_COMPILE_LOG"


def _install_listener(path: str) -> None:
    """Append one JSON line per finished top-level or nested compile to ``path`` (any process, forked
    workers included): pid, kernel, inclusive and own seconds. A C callback's compile (``numba.cfunc``:
    the laws' batch faces) fires no ``numba:compile`` event, so ``CFunc.compile`` (a cache load when
    warm) is timed on the same stack, as ``cfunc NAME``."""
    from numba.core import ccallback, event

    local = threading.local()

    def start() -> None:
        stack = getattr(local, "stack", None)
        if stack is None:
            stack = local.stack = []
        stack.append([time.thread_time(), 0.0])

    def end(name: str, sig: list[str] | None = None) -> None:
        t0, nested = local.stack.pop()
        dt = time.thread_time() - t0
        if local.stack:
            local.stack[-1][1] += dt
        rec = {
            "pid": os.getpid(),
            "kernel": name,
            "incl": dt,
            "own": dt - nested,
            "top": not local.stack,
            "sig": sig or [],
        }
        with open(path, "a") as fh:
            fh.write(json.dumps(rec) + "\n")

    class _Log(event.Listener):  # type: ignore[misc]
        def on_start(self, ev: Any) -> None:
            start()

        def on_end(self, ev: Any) -> None:
            disp = ev.data["dispatcher"]
            end(f"{disp.py_func.__module__}.{disp.py_func.__qualname__}", [str(a) for a in ev.data.get("args") or ()])

    event.register("numba:compile", _Log())
    plain = ccallback.CFunc.compile

    def compile_timed(self: Any) -> Any:
        start()
        try:
            return plain(self)
        finally:
            end(f"cfunc {self._pyfunc.__module__}.{self.__qualname__}")

    setattr(ccallback.CFunc, "compile", compile_timed)  # noqa: B010  (the bench's own process only)


def _child(argv: list[str]) -> int:
    """The ``eqv`` command line with the compile log listening (this process and its forked workers)."""
    _install_listener(os.environ[_LOG_ENV])
    from eqv.lab.cli import main

    return main(argv)


def _run(cmd: list[str], env: dict[str, str]) -> tuple[float, float, int]:
    """(wall s, CPU s of the command and its waited descendants, return code)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    rc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL).returncode
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), rc


def _compiles(path: str) -> dict[str, Any]:
    """Per kernel (own s, inclusive s of its top-level compiles, count) summed over processes, and the
    own seconds of compiles repeated by a process other than the kernel's first (``repeated_s``: the
    workers compiling the same kernel at once, what a shared compile would save)."""
    own: dict[str, float] = defaultdict(float)
    incl: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    first: dict[str, int] = {}
    repeated = 0.0
    pids = set()
    sigs: dict[tuple[int, str], list[list[str]]] = defaultdict(list)
    if os.path.exists(path):
        for line in open(path):
            r = json.loads(line)
            own[r["kernel"]] += r["own"]
            count[r["kernel"]] += 1
            pids.add(r["pid"])
            if r.get("sig") and r["sig"] not in sigs[r["pid"], r["kernel"]]:
                sigs[r["pid"], r["kernel"]].append(r["sig"])
            if first.setdefault(r["kernel"], r["pid"]) != r["pid"]:
                repeated += r["own"]
            if r["top"]:
                incl[r["kernel"]] += r["incl"]
    rows = sorted(own, key=lambda k: -own[k])
    return {
        "own_total_s": sum(own.values()),
        "repeated_s": repeated,
        "variants": _variants(sigs),
        "processes": len(pids),
        "kernels": [{"kernel": k, "own_s": own[k], "top_incl_s": incl.get(k, 0.0), "compiles": count[k]} for k in rows],
    }


def _variants(sigs: dict[tuple[int, str], list[list[str]]]) -> dict[str, list[str]]:
    """This project's kernels that one process compiled for several signatures: per kernel, the
    arguments (``#position: one type / the other``) in which its signatures differ."""
    out: dict[str, list[str]] = {}
    for (_, kernel), found in sigs.items():
        if len(found) < 2 or not kernel.startswith(("eqv.", "controllers.")):
            continue
        diffs = out.setdefault(kernel, [])
        for other in found[1:]:
            for i, (x, y) in enumerate(zip(found[0], other)):
                d = f"#{i}: {x} / {y}"
                if x != y and d not in diffs:
                    diffs.append(d)
    return out


def _clear_in_tree() -> None:
    """Delete numba's cache files next to the sources of the eqv package this interpreter imports."""
    import eqv

    root = os.path.dirname(eqv.__file__)
    for folder, _, files in os.walk(root):
        if os.path.basename(folder) == "__pycache__":
            for name in files:
                if ".nbi" in name or ".nbc" in name:
                    os.remove(os.path.join(folder, name))


def _study_walls(out_dir: str) -> dict[str, float]:
    """Each study's ``wall_time_s`` from its results.json."""
    walls = {}
    for name in sorted(os.listdir(out_dir)) if os.path.isdir(out_dir) else []:
        path = os.path.join(out_dir, name, "results.json")
        if os.path.exists(path):
            with open(path) as fh:
                walls[name] = float(json.load(fh).get("wall_time_s", float("nan")))
    return walls


#: What ``--prebuilt`` copies of the project (the packages a run imports, and the folders it reads).
_TREE = ("eqv", "controllers", "viz", "models", "sweeps")


def _copy_tree(dest: str) -> str:
    """Copy :data:`_TREE` of the project the imported eqv belongs to into ``dest`` (no caches)."""
    import eqv

    root = os.path.dirname(os.path.dirname(os.path.abspath(eqv.__file__)))
    for name in _TREE:
        if os.path.isdir(os.path.join(root, name)):
            shutil.copytree(
                os.path.join(root, name), os.path.join(dest, name), ignore=shutil.ignore_patterns("__pycache__")
            )
    return dest


def _copy_cache(src: str, dest: str) -> tuple[int, int]:
    """Copy numba's cache files (``__pycache__/*.nbi``, ``*.nbc``) of tree ``src`` into tree ``dest``;
    returns (files, bytes)."""
    files = size = 0
    for folder, _, names in os.walk(src):
        if os.path.basename(folder) != "__pycache__":
            continue
        for name in names:
            if name.endswith((".nbi", ".nbc")):
                target = os.path.join(dest, os.path.relpath(folder, src))
                os.makedirs(target, exist_ok=True)
                shutil.copy2(os.path.join(folder, name), target)
                files, size = files + 1, size + os.path.getsize(os.path.join(folder, name))
    return files, size


def _phase(name: str, a: argparse.Namespace, env: dict[str, str], tmp: str, keep: str) -> dict[str, Any]:
    """Run ``eqv run`` once with the compile log; its wall and CPU time, return code, compiles, studies."""
    env = dict(env, **{_LOG_ENV: os.path.join(tmp, f"{name}.jsonl")})
    cmd = [sys.executable, __file__, "--child", "run", *(a.study or ["all"])]
    cmd += ["--out", os.path.join(keep, name), "--workers", str(a.workers), *a.extra]
    wall, cpu, rc = _run(cmd, env)
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "rc": rc,
        "compile": _compiles(env[_LOG_ENV]),
        "study_wall_s": _study_walls(os.path.join(keep, name)),
    }


def _prebuilt(a: argparse.Namespace, out: dict[str, Any]) -> None:
    """``--prebuilt``: build a cache in one copy of the project, find it from another."""
    with tempfile.TemporaryDirectory(prefix="eqv-prebuilt-") as tmp:
        keep = a.keep or tmp
        build, fresh = _copy_tree(os.path.join(tmp, "build")), _copy_tree(os.path.join(tmp, "fresh"))
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env["NUMBA_CPU_NAME"] = a.cpu
        out["build"] = _phase("build", a, dict(env, PYTHONPATH=build), tmp, keep)
        out["cache_files"], size = _copy_cache(build, fresh)
        out["cache_mb"] = size / 1e6
        for phase in ("prebuilt", "warm"):
            out[phase] = _phase(phase, a, dict(env, PYTHONPATH=fresh), tmp, keep)
    out["prebuilt_minus_warm_wall_s"] = out["prebuilt"]["wall_s"] - out["warm"]["wall_s"]
    if a.json:
        print(json.dumps(out, indent=1))
        return
    for phase in ("build", "prebuilt", "warm"):
        r = out[phase]
        print(f"{phase}: wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s, rc {r['rc']}, "
              f"compile {r['compile']['own_total_s']:.1f} s in {r['compile']['processes']} processes")  # fmt: skip
    print(
        f"cache built by the first copy: {out['cache_files']} files, {out['cache_mb']:.1f} MB (NUMBA_CPU_NAME={a.cpu})"
    )
    print(f"prebuilt - warm: wall {out['prebuilt_minus_warm_wall_s']:.1f} s")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--study", action="append", default=None, help="studies to run (default: all)")
    p.add_argument("--top", type=int, default=25, help="kernels to print")
    p.add_argument("--json", action="store_true")
    p.add_argument("--keep", default=None, metavar="DIR", help="keep the runs' output in DIR/cold, DIR/warm")
    p.add_argument(
        "--in-tree",
        action="store_true",
        help="cold = the imported eqv's __pycache__/*.nb* deleted (no NUMBA_CACHE_DIR)",
    )
    p.add_argument(
        "--prebuilt",
        action="store_true",
        help="build the cache in one copy of the project and run another copy that finds it",
    )
    p.add_argument("--cpu", default="generic", help="NUMBA_CPU_NAME of --prebuilt's runs")
    p.add_argument("extra", nargs="*", help="more `eqv run` arguments (after --)")
    a = p.parse_args()
    out: dict[str, Any] = {"workers": a.workers, "studies": a.study or ["all"], "extra": a.extra, "in_tree": a.in_tree}
    if a.prebuilt:
        out["cpu"] = a.cpu
        _prebuilt(a, out)
        return
    with tempfile.TemporaryDirectory(prefix="eqv-cold-") as tmp:
        keep = a.keep or tmp
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba"))
        os.makedirs(env["NUMBA_CACHE_DIR"])
        if a.in_tree:
            del env["NUMBA_CACHE_DIR"]
            _clear_in_tree()
        for phase in ("cold", "warm"):
            out[phase] = _phase(phase, a, env, tmp, keep)
    out["cold_minus_warm_wall_s"] = out["cold"]["wall_s"] - out["warm"]["wall_s"]
    out["cold_minus_warm_cpu_s"] = out["cold"]["cpu_s"] - out["warm"]["cpu_s"]
    if a.json:
        print(json.dumps(out, indent=1))
        return
    for phase in ("cold", "warm"):
        r = out[phase]
        print(f"{phase}: wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s, rc {r['rc']}, "
              f"compile {r['compile']['own_total_s']:.1f} s in {r['compile']['processes']} processes "
              f"({r['compile']['repeated_s']:.1f} s of it repeated by another process)")  # fmt: skip
    print(f"cold - warm: wall {out['cold_minus_warm_wall_s']:.1f} s, CPU {out['cold_minus_warm_cpu_s']:.1f} s")
    variants = out["cold"]["compile"]["variants"]
    print(f"kernels compiled for more than one signature in one process: {len(variants) or 'none'}")
    for kernel, diffs in sorted(variants.items()):
        print(f"  {kernel}: {'; '.join(diffs)[:300]}")
    cold, warm = out["cold"]["study_wall_s"], out["warm"]["study_wall_s"]
    print("studies, cold - warm wall s (cold s):")
    for name in sorted(cold, key=lambda k: -(cold[k] - warm.get(k, 0.0)))[: a.top]:
        print(f"  {cold[name] - warm.get(name, float('nan')):7.2f} ({cold[name]:6.2f})  {name}")
    print("cold compiles (own s, top-level inclusive s, count):")
    for k in out["cold"]["compile"]["kernels"][: a.top]:
        print(f"  {k['own_s']:7.2f} {k['top_incl_s']:7.2f} {k['compiles']:3d}  {k['kernel']}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[2:]))
    main()
