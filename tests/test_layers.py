"""The import direction of README's Layout, checked on the source: a package imports only packages below it.

Also the two facts the architecture issue asks to keep: rendering a report does not load torch, and
function-local ``tipcast`` imports are rare (each one must avoid loading an optional heavy dependency).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "tipcast"

#: rank of each package: a module may import its own package or one of strictly lower rank
LAYERS = {
    "cli": 9,
    "benchmark": 8,
    "training": 7, "runtime": 7,
    "estimators": 6,
    "neural": 5,
    "protocol": 4, "models": 4, "objectives": 4,
    "network": 3,
    "kinematics": 2,
    "io": 1,
}
MAX_LOCAL_IMPORTS = 10


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(imported tipcast package, is it inside a function) for every tipcast import of a module."""
    tree = ast.parse(path.read_text())
    local = {id(n) for f in ast.walk(tree) if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef)
             for n in ast.walk(f) if isinstance(n, ast.Import | ast.ImportFrom)}
    out = []
    for node in ast.walk(tree):
        names = ([node.module] if isinstance(node, ast.ImportFrom) and node.module else
                 [a.name for a in node.names] if isinstance(node, ast.Import) else [])
        for name in names:
            parts = name.split(".")
            if parts[0] == "tipcast" and len(parts) > 1:
                out.append((parts[1], id(node) in local))
    return out


def _package(path: Path) -> str:
    rel = path.relative_to(SRC).parts
    return rel[0].removesuffix(".py")


def test_every_import_points_down() -> None:
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        if path.parent == SRC and path.name == "__init__.py":
            continue
        me = _package(path)
        for pkg, _ in _imports(path):
            if pkg != me and LAYERS[pkg] >= LAYERS[me]:
                bad.append(f"{path.relative_to(SRC)} imports tipcast.{pkg}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


@pytest.mark.xfail(strict=True, reason="in progress: cli/runtime/benchmark imports move to module level")
def test_few_function_local_imports() -> None:
    local = [f"{p.relative_to(SRC)} -> {pkg}" for p in sorted(SRC.rglob("*.py"))
             for pkg, inside in _imports(p) if inside]
    assert len(local) < MAX_LOCAL_IMPORTS, "\n".join(local)


def test_rendering_a_report_does_not_load_torch() -> None:
    code = "import sys, tipcast.benchmark.report; assert 'torch' not in sys.modules, 'torch was imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
