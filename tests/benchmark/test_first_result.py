"""``make run`` shows a first result early: a reporting run (``announce``, what the CLI passes) computes the
classical cells first and shows their table before any model is trained; the cells are the same."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tipcast.benchmark.grid import BenchmarkConfig
from tipcast.benchmark.run import run_benchmark

from .helpers import micro_folds, micro_profile

CLASSICAL = ("hold-last", "damped-velocity")


@pytest.mark.slow  # trains one tiny model (~20 s of CPU)
def test_the_classical_table_comes_before_any_training_and_matches_the_report(tmp_path: Path) -> None:
    folds = micro_folds()
    cfg = BenchmarkConfig(micro_profile(classical=CLASSICAL, neural=("informer",), ablations=(),
                                        combined=False))
    events: list[tuple[str, str]] = []

    def announce(text: str) -> None:
        assert not (tmp_path / "checkpoints").exists(), "a model was trained before the first result"
        events.append(("announce", text))

    run, report = run_benchmark(cfg, tmp_path, progress=False, folds=folds, announce=announce,
                                on_cell=lambda k: events.append(("cell", k.estimator)))
    kinds = [e for e, _ in events]
    assert kinds.count("announce") == 1
    i = kinds.index("announce")
    before, after = [x for _, x in events[:i]], [x for _, x in events[i + 1:]]
    assert sorted(before) == sorted(CLASSICAL * 2)  # 2 estimators x 2 conditions, all before the table
    assert after == ["informer", "informer"]
    text = events[i][1]
    table, rest = text.split("Next:")
    assert "informer" not in table
    assert rest.startswith(" 1 training(s), then 2 cell(s)")
    # each classical row is the report's row, number for number (the same cells)
    report_lines = report.read_text().splitlines()
    for name in CLASSICAL:
        row = next(line for line in table.splitlines() if line.startswith(f"| {name} |"))
        assert row in report_lines
    # one run: runs.json and the GridRun count both parts
    assert len(run.computed) == 6 and run.trained == [run.trained[0]] and "informer" in run.trained[0]
    assert json.loads((tmp_path / "runs.json").read_text())[-1]["cells_computed"] == 6



def test_the_estimate_of_the_rest_scales_the_reference_by_this_runs_pace() -> None:
    from tipcast.benchmark.profiles import QUICK, REFERENCE_S
    from tipcast.benchmark.run import eta

    ref_classical, ref_rest = REFERENCE_S["quick"]
    quick = BenchmarkConfig(QUICK)
    assert f"about {ref_rest / 60:.0f} min" in eta(quick, ref_classical)
    assert f"about {ref_rest / 2 / 60:.0f} min" in eta(quick, ref_classical / 2)  # a machine twice as fast
    assert f"about {ref_rest / 2 / 60:.0f} min" in eta(quick, ref_classical, left=0.5)  # half already done
    assert "unscaled" in eta(quick, None)
    assert eta(BenchmarkConfig(QUICK, data="/some/jigsaws"), ref_classical) == ""  # measured on synthetic
