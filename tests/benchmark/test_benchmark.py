"""tipcast benchmark on a micro profile: report sections, numbers equal evaluate, cache and resume."""

from __future__ import annotations

import json
import re

import pytest
import torch

from tipcast.benchmark import grid, schedule
from tipcast.benchmark.evaluate import evaluate, fit_estimator
from tipcast.benchmark.grid import BenchmarkConfig, BenchmarkConfigError, CellCache, plan
from tipcast.benchmark.run import run_benchmark
from tipcast.benchmark.schedule import run_grid
from tipcast.estimators import make_estimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.protocol.streams import fit_streams

from .helpers import CONDITIONS, micro_folds, micro_profile

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def folds():
    return micro_folds()


@pytest.fixture(scope="module")
def done(tmp_path_factory, folds):
    """One finished micro benchmark (shared by the read-only tests)."""
    out = tmp_path_factory.mktemp("bench")
    cfg = BenchmarkConfig(micro_profile())
    run, report = run_benchmark(cfg, out, progress=False, folds=folds)
    return cfg, out, run, report


def test_report_has_every_section_and_figure(done):
    cfg, out, run, report = done
    assert len(run.computed) == len(plan(cfg, ["protocol"])) == 6 + 4 + 2 + 4  # + combined, ablation, prior
    text = report.read_text()
    for heading in (
        "How to read this",
        "Table I analogue — study conditions",
        "Table I analogue — burst-stress",
        "Primary metric per condition",
        "Ratio to the best classical estimator",
        "Table II analogue",
        "Fig. 2 analogue",
        "Fig. 4 analogue",
        "Error vs frames since the last packet",
        "Accuracy vs playout delay D",
        "Ablation of informer",
        "Wall-clock per stage",
        "Work per worker",
        "no seed spread",
        "test E, I",
    ):
        assert heading in text, heading
    assert "Partial report" not in text
    for png in ("fig2_loss_channel", "fig4_predictions", "error_vs_gap", "playout_delay"):
        path = out / "figures" / f"{png}.png"
        assert path.stat().st_size > 10_000 and f"figures/{png}.png" in text
    for table in ("table1_study_conditions", "table2_conditions", "ablation", "playout_rmse", "rmse_by_gap"):
        assert (out / "tables" / f"{table}.csv").read_text().count("\n") >= 2
        assert json.loads((out / "tables" / f"{table}.json").read_text())["rows"]
    assert "prior alone" in text and "network features off" in text


def _table(out, name):
    return {r["estimator"]: r for r in json.loads((out / "tables" / f"{name}.json").read_text())["rows"]}


def test_numbers_equal_evaluate(done, folds):
    """Recompute with ``evaluate`` directly (classical: fitted by evaluate; neural: from the checkpoint)."""
    cfg, out, _, report = done
    split = folds["protocol"]
    table = _table(out, "rmse_lost_by_condition")
    text = report.read_text()
    cells = evaluate(
        [lambda n=n: make_estimator(n) for n in cfg.profile.classical],
        split,
        list(CONDITIONS),
        traces=1,
        progress=False,
    )
    for ck_name in ("informer.base.s0.protocol", "lstm.base.s0.protocol"):
        est = NeuralEstimator.from_checkpoint(out / "checkpoints" / ck_name)
        cells += evaluate(est, split, list(CONDITIONS), traces=1, progress=False)
    expected = [c.metrics for c in cells]
    assert len(expected) == 5 * 2
    for r in expected:
        got = table[r["estimator"]][r["condition"]]
        assert got == pytest.approx(r["rmse_lost_mm"], rel=1e-12), (r["estimator"], r["condition"])
        assert f"{r['rmse_lost_mm']:.3f}" in text
        cell = CellCache(out / "cells").load(
            grid.CellKey(
                r["estimator"],
                grid.BASE,
                0 if r["estimator"] in ("informer", "lstm") else None,
                r["condition"],
                "protocol",
            )
        )
        for key in ("rmse_all_mm", "z_mse", "z_mae", "lost_steps"):
            assert cell["metrics"][key] == pytest.approx(r[key], rel=1e-12)
        assert cell["metrics"]["accuracy_axis"] == pytest.approx(r["accuracy_axis"], rel=1e-12)
        # playout D = 0 is the causal estimator itself
        assert cell["playout"]["0"]["rmse_lost_mm"] == pytest.approx(r["rmse_lost_mm"], rel=1e-12)
    # Table I pools c3 alone here, so it must show the same number as the per-condition table
    t1 = _table(out, "table1_study_conditions")
    assert t1["hold-last"]["rmse_lost_mm"] == pytest.approx(table["hold-last"]["c3"], rel=1e-12)


def test_combined_cells_equal_evaluate_and_ratios(done, folds):
    """The ``combined`` row is the online combination around the Informer of the same seed, fitted as
    ``tipcast evaluate --checkpoint`` fits it (η, γ on user C); the ratio table divides every row by the
    best classical estimator of the condition."""
    cfg, out, _, _ = done
    split = folds["protocol"]
    est = NeuralEstimator.from_checkpoint(out / "checkpoints" / "informer.base.s0.protocol")
    comb = fit_estimator(make_estimator("combined", neural=est), fit_streams(split.train), split)
    cells = evaluate(comb, split, list(CONDITIONS), traces=1, fit=False, progress=False)
    ratios = _table(out, "ratio_to_best_classical")
    rmse = _table(out, "rmse_lost_by_condition")
    label = next(k for k in rmse if k.startswith("combined"))
    for cond, c in zip(CONDITIONS, cells, strict=True):
        cell = CellCache(out / "cells").load(grid.CellKey("combined", grid.BASE, 0, cond, "protocol"))
        assert cell["metrics"]["rmse_lost_mm"] == pytest.approx(c.metrics["rmse_lost_mm"], rel=1e-12)
        assert "safety" in cell  # the live path's default carries its bound and governor
        best = min(rmse[e][cond] for e in cfg.profile.classical)
        assert ratios["combined"][cond] == pytest.approx(rmse[label][cond] / best, rel=1e-12)
        assert ratios["informer"][cond] == pytest.approx(rmse["informer"][cond] / best)


def test_report_has_the_bound_and_the_governor(done):
    """The safe-output section: its four tables (with rows), both figures, for damped velocity and the
    proposed model; the r_max sweep holds less as r_max grows and never at ∞; nothing breaks a limit."""
    cfg, out, _, report = done
    text = report.read_text()
    assert "## Safe output: the error bound and the governor" in text
    for title in ("Error bound (95 %) per condition", "by frames since the last received packet, pooled",
                  "Governor per condition", "hold threshold r_max under b2"):
        assert title in text, title
    for png in ("safety_burst", "safety_r_max"):
        path = out / "figures" / f"{png}.png"
        assert path.stat().st_size > 10_000 and f"figures/{png}.png" in text
    cov = json.loads((out / "tables" / "safety_coverage.json").read_text())["rows"]
    assert {(r["estimator"], r["condition"]) for r in cov} >= {
        (e, c) for e in ("damped-velocity", "informer") for c in CONDITIONS}
    for r in cov:
        assert 0 <= r["coverage_lost_pct"] <= 100 and r["radius_mean_mm"] > 0
        assert r["radius_over_oracle"] == pytest.approx(r["radius_mean_mm"] / r["oracle_radius_mm"], rel=1e-9)
    gap = json.loads((out / "tables" / "safety_coverage_by_gap.json").read_text())["rows"]
    assert {r["estimator"] for r in gap} >= {"damped-velocity", "informer"}
    gov = json.loads((out / "tables" / "safety_governor.json").read_text())["rows"]
    assert gov and all(r["limit_violations"] == 0 for r in gov)
    sweep = json.loads((out / "tables" / "safety_r_max.json").read_text())["rows"]
    for est in ("damped-velocity", "informer"):
        held = [r["held_fraction"] for r in sweep if r["estimator"] == est]
        assert len(held) == len(grid.R_MAX_SWEEP_MM)
        assert all(a >= b for a, b in zip(held, held[1:], strict=False)) and held[-1] == 0.0
    # one calibration per model (not per cell), beside the cells; none for the ablation variants
    cals = sorted(p.name for p in (out / "calibrations").glob("*.json"))
    assert "damped-velocity.base.s-.protocol.json" in cals and "informer.base.s0.protocol.json" in cals
    assert not any("no-netfeat" in c or "prior-alone" in c for c in cals)


def test_safety_numbers_equal_evaluate_intervals_governor(done, folds):
    """A cell's bound and governor columns are ``evaluate --intervals 0.95 --governor``'s on the same
    estimator, calibrated on the validation user with the profile's calibration seeds."""
    from tipcast.benchmark.evaluate import Safety
    from tipcast.protocol.streams import fit_streams
    from tipcast.safety.calibration import calibrate_bound

    cfg, out, _, _ = done
    split = folds["protocol"]
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    bound = calibrate_bound(dv, split, seeds=grid.calibration_seeds(cfg.profile))
    safety = Safety(governor=True, preset={id(dv): bound})
    for cell in evaluate(dv, split, list(CONDITIONS), traces=1, fit=False, progress=False, safety=safety):
        m = cell.metrics
        stored = CellCache(out / "cells").load(
            grid.CellKey("damped-velocity", grid.BASE, None, m["condition"], "protocol"))["safety"]["metrics"]
        for key in ("coverage_lost", "radius_mean_mm", "oracle_radius_mm", "cmd_rmse_lost_mm",
                    "held_fraction", "limit_violations"):
            assert stored[key] == pytest.approx(m[key], rel=1e-9), (m["condition"], key)


def test_a_cell_without_safety_is_recomputed(done, tmp_path):
    """A cell cached before the bound was scored is not finished (so a rerun adds the bound), but an
    ablation variant's cell, or one of an estimator outside the profile's ``safety`` set, never needs one."""
    cfg, out, _, _ = done
    cache = CellCache(out / "cells", cfg.profile)
    key = grid.CellKey("damped-velocity", grid.BASE, None, "c3", "protocol")
    cell = cache.load(key)
    assert cell is not None and "safety" in cell
    old = CellCache(tmp_path, cfg.profile)
    old.path(key).write_text(json.dumps({k: v for k, v in cell.items() if k != "safety"}))
    assert not old.done(key)
    for other in (grid.CellKey("informer", "no-netfeat", 0, "c3", "protocol"),
                  grid.CellKey("hold-last", grid.BASE, None, "c3", "protocol")):
        assert cache.load(other) is not None and "safety" not in cache.load(other)


def _mtimes(out):
    return {
        p: p.stat().st_mtime_ns
        for sub in ("cells", "checkpoints", "calibrations")
        for p in (out / sub).rglob("*")
        if p.is_file()
    }


def _count_cells(monkeypatch) -> list[str]:
    """Every ``run_cell`` call from now on, by cell id (the cell task looks it up in its module)."""
    calls: list[str] = []
    real = schedule.run_cell

    def counting(cfg, key, est, split, *rest):
        calls.append(key.id)
        return real(cfg, key, est, split, *rest)

    monkeypatch.setattr(schedule, "run_cell", counting)
    return calls


def test_rerun_recomputes_nothing(done, folds, monkeypatch):
    cfg, out, _, _ = done
    before = _mtimes(out)

    def no_training(*a, **k):
        raise AssertionError("a finished training was started again")

    monkeypatch.setattr("tipcast.training.trainer.train", no_training)
    calls = _count_cells(monkeypatch)
    run = run_grid(cfg, out, progress=False, folds=folds)
    assert run.computed == [] and run.trained == [] and calls == []
    assert _mtimes(out) == before
    # the figure condition's cells keep their trace beside them
    fig = CellCache(out / "cells").fig_path(grid.CellKey("hold-last", grid.BASE, None, "b2", "protocol"))
    assert fig.is_file() and fig in before


def test_killed_run_resumes_only_missing_cells(tmp_path, folds, monkeypatch):
    cfg = BenchmarkConfig(micro_profile(neural=("lstm",), ablations=()))
    cells = plan(cfg, ["protocol"])
    seen = []

    def kill_after_four(key):
        seen.append(key.id)
        if len(seen) == 4:
            raise KeyboardInterrupt("simulated kill")

    with pytest.raises(KeyboardInterrupt):
        run_grid(cfg, tmp_path, progress=False, on_cell=kill_after_four, folds=folds)
    first = {p: p.stat().st_mtime_ns for p in (tmp_path / "cells").glob("*.json")}
    assert len(first) == 4
    # a half-written cell (tmp name) and a truncated final file are never taken as finished
    missing = [k for k in cells if k.id not in seen]
    cache = CellCache(tmp_path / "cells")
    (tmp_path / "cells" / f".{missing[0].id}.json.abc.tmp").write_text('{"key": {"estim')
    cache.path(missing[1]).write_text('{"key": {"estimator": "velo')
    assert not cache.done(missing[0]) and not cache.done(missing[1])

    calls = _count_cells(monkeypatch)
    run = run_grid(cfg, tmp_path, progress=False, folds=folds)
    assert run.computed == [k.id for k in missing] == calls  # each missing cell computed once, no other
    assert {p: p.stat().st_mtime_ns for p in first} == first  # finished cells untouched
    assert all(cache.done(k) for k in cells)


def test_other_config_in_same_dir_is_refused(tmp_path, folds):
    cfg = BenchmarkConfig(micro_profile(neural=(), ablations=(), classical=("hold-last",)))
    run_grid(cfg, tmp_path, progress=False, folds=folds)
    other = BenchmarkConfig(micro_profile(neural=(), ablations=(), classical=("hold-last",), traces=2))
    with pytest.raises(BenchmarkConfigError, match=re.escape("profile.traces: was 1, now 2")):
        run_grid(other, tmp_path, progress=False, folds=folds)


def test_cross_task_needs_both_tasks_and_data():
    with pytest.raises(ValueError, match="go together"):
        BenchmarkConfig(micro_profile(), data="x", train_task="Knot_Tying")
    with pytest.raises(ValueError, match="need --data"):
        BenchmarkConfig(micro_profile(), train_task="Knot_Tying", test_task="Suturing")


def test_readme_renders_a_report_table(done):
    """``make readme``'s renderers for a committed benchmark report: every row, mean ± std, the command
    of the run that computed it."""
    from tipcast.benchmark.readme import benchmark_table, coverage_table

    _, out, _, _ = done
    rmse = json.loads((out / "tables" / "rmse_lost_by_condition.json").read_text())["rows"]
    text = benchmark_table(out / "tables" / "rmse_lost_by_condition.json")
    assert len([ln for ln in text.splitlines() if ln.startswith("| ")]) == 1 + len(rmse)  # header + rows
    informer = next(r for r in rmse if r["estimator"] == "informer")
    assert f"{informer['b2']:.3f}" in text
    assert "code `" in text  # runs.json of the run that computed the cells
    cov = coverage_table(out / "tables" / "safety_coverage.json")
    assert "damped-velocity: coverage %" in cov and "radius / oracle" in cov


def test_workers_table_measures_the_time_between_tasks(done):
    """busy is the sum of the tasks' own times; between = span − busy is never negative and, for this
    in-process micro run, small next to the span."""
    _, out, run, _ = done
    [row] = json.loads((out / "tables" / "workers.json").read_text())["rows"]
    assert row["busy_s"] == pytest.approx(sum(r.elapsed_s for r in run.records))
    assert row["between_s"] >= 0
    assert row["between_pct"] == pytest.approx(100 * row["between_s"] / row["busy_s"])
