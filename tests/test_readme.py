"""README's results tables are what the committed result files render (``make readme``): no number in them
is typed by hand."""

from __future__ import annotations

import json
from pathlib import Path

from tipcast.benchmark.readme import BLOCK, evaluate_safety_table, main, render_readme

REPO = Path(__file__).resolve().parents[1]


def test_readme_tables_are_rendered_from_committed_results() -> None:
    readme = REPO / "README.md"
    assert BLOCK.search(readme.read_text()), "README has no generated results block"
    assert render_readme(readme) == readme.read_text(), "README is out of date: run `make readme`"


def test_evaluate_safety_table_renders_coverage_sharpness_and_command_cost(tmp_path: Path) -> None:
    rows = [{"estimator": e, "condition": c, "coverage_lost": 0.9512, "radius_mean_mm": 2.0,
             "oracle_radius_mm": 2.5, "cmd_rmse_lost_mm": 1.1, "raw_rmse_lost_mm": 1.0}
            for e in ("a", "b") for c in ("c1", "b2")]
    path = tmp_path / "safety" / "x.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"command": "tipcast evaluate X", "traces": 5, "results": rows}))
    text = evaluate_safety_table(path)
    assert "`tipcast evaluate X`" in text and "| a: coverage % | 95.1 | 95.1 |" in text
    assert "| b: radius / oracle | 0.80 | 0.80 |" in text and "| a: command / raw lost RMSE | 1.100 |" in text


def test_make_readme_checks_then_rewrites_only_the_marked_blocks(tmp_path: Path, capsys) -> None:
    """``python -m tipcast.benchmark.readme`` (``make readme`` / ``make readme-check``): the maintainer's
    step that replaced the ``tipcast readme`` command."""
    (tmp_path / "docs").symlink_to(REPO / "docs")
    readme = tmp_path / "README.md"
    stale = "# title\n\nkept as typed\n<!-- results:baselines -->\nstale\n<!-- /results:baselines -->\ntail\n"
    readme.write_text(stale)
    assert main(["--check", str(readme)]) == 1 and readme.read_text() == stale  # --check writes nothing
    assert "run `make readme`" in capsys.readouterr().err
    assert main([str(readme)]) == 0
    new = readme.read_text()
    assert new.startswith("# title\n\nkept as typed\n")
    assert new.endswith("<!-- /results:baselines -->\ntail\n")
    assert "stale" not in new and "From `docs/results/baselines/results.json`" in new
    assert main(["--check", str(readme)]) == 0
    assert main([str(tmp_path / "missing.md")]) == 2
