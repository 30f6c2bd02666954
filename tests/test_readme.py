"""README and the docs pages: results tables are what the committed result files render (``make readme``), no
number in them is typed by hand; README is a user's page, and its Python example runs as printed."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import tipcast
from tipcast.benchmark.readme import BLOCK, DOCUMENTS, evaluate_safety_table, render_readme

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("rel", DOCUMENTS)
def test_results_tables_are_rendered_from_committed_results(rel: str) -> None:
    doc = REPO / rel
    assert BLOCK.search(doc.read_text()), f"{rel} has no generated results block"
    assert render_readme(doc, REPO) == doc.read_text(), f"{rel} is out of date: run `make readme`"


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def test_readme_is_a_users_page() -> None:
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    head = text[: text.index("```python")]
    assert "make run" in head and "make test" in head  # the two commands come before the example


@pytest.mark.slow
def test_readme_python_example_runs_from_an_empty_directory(tmp_path: Path) -> None:
    code = _python_blocks(REPO / "README.md")[0]
    (tmp_path / "example.py").write_text(code)
    r = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr
    m = re.search(r"(\d+) lost steps: RMSE ([\d.]+) mm, the 95 % bound covers ([\d.]+) %", r.stdout)
    assert m, r.stdout
    lost, rmse, coverage = int(m[1]), float(m[2]), float(m[3])
    assert lost > 100 and 0.01 < rmse < 2.0 and 85.0 <= coverage <= 100.0


def test_api_page_documents_every_public_name() -> None:
    text = (REPO / "docs" / "API.md").read_text()
    missing = [name for name in tipcast.__all__ if f"`{name}" not in text]
    assert not missing, f"docs/API.md does not document {missing}"


@pytest.mark.slow
def test_api_page_examples_run(tmp_path: Path) -> None:
    for i, code in enumerate(_python_blocks(REPO / "docs" / "API.md")):
        (tmp_path / f"api{i}.py").write_text(code)
        r = subprocess.run([sys.executable, f"api{i}.py"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, f"docs/API.md block {i}: {r.stderr}"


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
