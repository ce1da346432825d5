"""bench/bench_coldstart.py's --prebuilt plumbing: the copy of the project and of numba's cache files."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from types import ModuleType

BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench_coldstart.py"


def _bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_coldstart", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_copy_tree_copies_the_packages_without_caches(tmp_path: Path) -> None:
    dest = _bench()._copy_tree(str(tmp_path / "copy"))
    assert (Path(dest) / "eqv" / "__init__.py").is_file()
    assert (Path(dest) / "controllers").is_dir() and (Path(dest) / "viz").is_dir()
    assert not list(Path(dest).rglob("__pycache__"))


def test_copy_cache_copies_numba_files_only_into_the_same_folders(tmp_path: Path) -> None:
    src, dest = tmp_path / "src", tmp_path / "dest"
    for rel in ("eqv/__pycache__/k._f-10.py311.nbi", "eqv/vscmg/__pycache__/k._g-3.py311.1.nbc"):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_bytes(b"12345")
    (src / "eqv/__pycache__/mod.cpython-311.pyc").write_bytes(b"pyc")
    (src / "eqv/notes.nbi").write_bytes(b"outside a __pycache__")
    files, size = _bench()._copy_cache(str(src), str(dest))
    copied = sorted(os.path.relpath(p, dest) for p in dest.rglob("*") if p.is_file())
    assert (files, size) == (2, 10)
    assert copied == ["eqv/__pycache__/k._f-10.py311.nbi", "eqv/vscmg/__pycache__/k._g-3.py311.1.nbc"]
