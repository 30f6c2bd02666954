"""The import direction of README's Layout, checked on the source: a package imports only packages below it.

Also the two facts the architecture issue asks to keep: rendering a report does not load torch, and
function-local ``tipcast`` imports are rare (each one must avoid loading an optional heavy dependency).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "tipcast"

#: rank of each package: a module may import its own package or one of strictly lower rank
LAYERS = {
    "__main__": 10,  # ``python -m tipcast``: runs the CLI
    "cli": 9,
    "bridge": 8.5,  # tipcast patient / surgeon and the ROS transport: on the runtime, under the CLI
    "benchmark": 8,
    "training": 7, "runtime": 7,
    "safety": 6.5,  # bounds and governor sit on an estimator's output
    "peers": 6.2,  # the optional peers (tipcast[peers]) are estimators; nothing in the core imports them
    "estimators": 6,
    "neural": 5,
    "objectives": 4.5,  # the objective reads the models' parameter schema (tipcast.models.params)
    "validation": 4.2,  # the schemas of files read back (pydantic); reads the models' parameter schema
    "protocol": 4, "models": 4,
    "network": 3,
    "kinematics": 2,
    "io": 1,
    "keyfile": 0.5,  # reading a key file, standard library only: the CLI checks --key before any heavy import
}
# +1: cli/patient_run.py loads the optional ROS extra (cyclonedds) only for --ros; +2: cli/patient.py and
# cli/surgeon.py load their heavy half after the flags and the key are checked; +1: cli/surgeon_run.py
# loads the ROS extra only for --ros-input
MAX_LOCAL_IMPORTS = 14


def _imports(path: Path) -> list[tuple[str, bool, int]]:
    """(imported tipcast package, is it inside a function, line) for every tipcast import of a module."""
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
                out.append((parts[1], id(node) in local, node.lineno))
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
        for pkg, _, _ in _imports(path):
            if pkg != me and LAYERS[pkg] >= LAYERS[me]:
                bad.append(f"{path.relative_to(SRC)} imports tipcast.{pkg}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def _explained(lines: list[str], lineno: int) -> bool:
    """A comment on the import's line or in the block of imports and comments right above it."""
    i = lineno - 1
    if "#" in lines[i]:
        return True
    while i > 0 and lines[i - 1].strip().startswith(("#", "from ", "import ")):
        i -= 1
        if lines[i].strip().startswith("#"):
            return True
    return False


def test_few_function_local_imports() -> None:
    local = [(p, pkg, line) for p in sorted(SRC.rglob("*.py")) for pkg, inside, line in _imports(p) if inside]
    assert len(local) < MAX_LOCAL_IMPORTS, "\n".join(f"{p.relative_to(SRC)} -> {pkg}" for p, pkg, _ in local)
    silent = [f"{p.relative_to(SRC)}:{line}" for p, _, line in local
              if not _explained(p.read_text().splitlines(), line)]
    assert not silent, "function-local imports without a comment saying what they avoid: " + ", ".join(silent)


def test_rendering_a_report_does_not_load_torch() -> None:
    code = "import sys, tipcast.benchmark.report; assert 'torch' not in sys.modules, 'torch was imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
