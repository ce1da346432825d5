"""The layers: the library (eqv outside eqv.lab) imports nothing of the application or of viz;
controllers/ is a leaf that needs numpy only; viz/ does not reach into the application; inside the
simulation package eqv.sim each module imports only the ones below it (no cycles).

Checked twice: statically (every import statement of every module, including the ones inside
functions) and dynamically (importing every library module in a fresh interpreter loads no module
of eqv.lab or viz).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STDLIB = set(sys.stdlib_module_names)


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _library_files() -> list[Path]:
    return [p for p in _modules("eqv") if "lab" not in p.relative_to(ROOT / "eqv").parts]


@pytest.mark.parametrize("path", _library_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_library_imports_no_application(path: Path) -> None:
    bad = {m for m in _imports(path) if m == "eqv.lab" or m.startswith("eqv.lab.") or m.split(".")[0] == "viz"}
    assert not bad, f"{path.relative_to(ROOT)} imports the application or viz: {sorted(bad)}"


@pytest.mark.parametrize("path", _modules("controllers"), ids=lambda p: str(p.relative_to(ROOT)))
def test_controllers_need_numpy_only(path: Path) -> None:
    allowed = {"numpy", "controllers"} | STDLIB
    bad = {m for m in _imports(path) if m.split(".")[0] not in allowed}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)} (controllers/ is numpy-only)"


@pytest.mark.parametrize("path", _modules("viz"), ids=lambda p: str(p.relative_to(ROOT)))
def test_viz_does_not_import_the_application(path: Path) -> None:
    bad = {m for m in _imports(path) if m == "eqv.lab" or m.startswith("eqv.lab.")}
    assert not bad, f"{path.relative_to(ROOT)} imports the application: {sorted(bad)}"


def test_importing_the_library_loads_no_application_module() -> None:
    names = [".".join(p.relative_to(ROOT).with_suffix("").parts) for p in _library_files()]
    names = [n[: -len(".__init__")] if n.endswith(".__init__") else n for n in names]
    code = (
        "import importlib, sys\n"
        f"for n in {names!r}: importlib.import_module(n)\n"
        "bad = sorted(m for m in sys.modules if m.startswith('eqv.lab') or m.split('.')[0] == 'viz')\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"importing the library loaded: {out.stdout.strip()}"


#: The modules of eqv.sim, lowest first: each may import only the ones before it (the package's
#: ``__init__`` re-exports them all).
SIM_LAYERS = (
    "stops",
    "records",
    "switching",
    "plants",
    "engines",
    "kernel",
    "batch_law",
    "batch",
    "batch_loop",
    "adaptive",
    "loop",
)


def test_the_sim_layers_list_every_module() -> None:
    found = {p.stem for p in (ROOT / "eqv" / "sim").glob("*.py")} - {"__init__"}
    assert found == set(SIM_LAYERS), f"eqv/sim modules not in SIM_LAYERS or gone: {sorted(found ^ set(SIM_LAYERS))}"


@pytest.mark.parametrize("name", SIM_LAYERS)
def test_sim_modules_import_only_lower_ones(name: str) -> None:
    path = ROOT / "eqv" / "sim" / f"{name}.py"
    lower = {f"eqv.sim.{m}" for m in SIM_LAYERS[: SIM_LAYERS.index(name)]}
    used = {m for m in _imports(path) if m == "eqv.sim" or m.startswith("eqv.sim.")}
    bad = sorted(m for m in used if m not in lower and ".".join(m.split(".")[:3]) not in lower)
    assert not bad, f"eqv/sim/{name}.py imports {bad}; it may import only {sorted(lower)}"
    relative = [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.ImportFrom) and n.level]
    assert not relative, f"eqv/sim/{name}.py: use absolute imports (eqv.sim.<module>), as the layering check reads them"
