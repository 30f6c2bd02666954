"""README's results tables are what the committed result files render (``tipcast readme``): no number in them
is typed by hand."""

from __future__ import annotations

from pathlib import Path

from tipcast.benchmark.readme import BLOCK, render_readme

REPO = Path(__file__).resolve().parents[1]


def test_readme_tables_are_rendered_from_committed_results() -> None:
    readme = REPO / "README.md"
    assert BLOCK.search(readme.read_text()), "README has no generated results block"
    assert render_readme(readme) == readme.read_text(), "README is out of date: run `tipcast readme`"
