"""List the experiments, or run one: ``python -m experiments`` / ``python -m experiments NAME [ARGS ...]``.

Each experiment is a folder ``experiments/NAME/`` with a README.md (question, command, result, decision) and,
when its code still runs, a ``run.py`` (every ``run.py`` here takes ``--tiny``: a seconds-long run on the
built-in synthetic data, which the test suite runs so that none rots). A folder without ``run.py`` keeps only
the result and decision; its code is in git history (the README names the commit).
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent


def experiments() -> dict[str, Path]:
    """Every experiment folder (one with a README.md or a run.py), by name."""
    return {p.name: p for p in sorted(ROOT.iterdir())
            if p.is_dir() and ((p / "README.md").exists() or (p / "run.py").exists())}


def question(folder: Path) -> str:
    """The README's first line after its title: the question it answers."""
    readme = folder / "README.md"
    if not readme.exists():
        return ""
    paragraphs = readme.read_text().split("\n\n")[1:]  # [0] is the title
    return " ".join(paragraphs[0].split()) if paragraphs else ""


def main(argv: list[str]) -> int:
    found = experiments()
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip().splitlines()[0])
        for name, folder in found.items():
            code = "run.py" if (folder / "run.py").exists() else "result only"
            print(f"  {name:<24} [{code}] {question(folder)[:90]}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in found:
        print(f"error: no experiment {name!r} (python -m experiments lists them)", file=sys.stderr)
        return 2
    script = found[name] / "run.py"
    if not script.exists():
        print(f"error: experiment {name!r} keeps its result only; its README names the commit with its code",
              file=sys.stderr)
        return 2
    sys.argv = [str(script), *rest]
    runpy.run_path(str(script), run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
