"""README's results tables are what the committed result files render (``tipcast readme``): no number in them
is typed by hand."""

from __future__ import annotations

import json
from pathlib import Path

from tipcast.benchmark.readme import BLOCK, evaluate_safety_table, render_readme

REPO = Path(__file__).resolve().parents[1]


def test_readme_tables_are_rendered_from_committed_results() -> None:
    readme = REPO / "README.md"
    assert BLOCK.search(readme.read_text()), "README has no generated results block"
    assert render_readme(readme) == readme.read_text(), "README is out of date: run `tipcast readme`"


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
