"""Pooling cells over conditions is exact: it equals compute_metrics on the union of their streams."""

from __future__ import annotations

import pytest

from tipcast.benchmark.tables import Table, mean_std, pool
from tipcast.estimators import make_estimator
from tipcast.protocol.metrics import GAP_BINS, compute_metrics
from tipcast.protocol.streams import make_streams, training_stats

from .helpers import micro_folds


def test_pool_equals_metrics_of_the_union():
    split = micro_folds()["protocol"]
    mean, std = training_stats(split.train)
    est = make_estimator("velocity").fit(make_streams(split.train, "c1", [0]))
    per, union = [], ([], [], [])
    for c in ("c1", "c6", "b3"):
        streams = make_streams(split.test, c, [0, 1])
        estimates = [est.estimate(s) for s in streams]
        truths, received = [s.truth for s in streams], [s.received for s in streams]
        per.append(compute_metrics(truths, estimates, received, mean, std))
        for acc, items in zip(union, (truths, estimates, received), strict=True):
            acc.extend(items)
    pooled, whole = pool(per), compute_metrics(*union, mean, std)
    for key in ("rmse_lost_mm", "rmse_all_mm", "z_mse", "z_mae", "z_rmse", "lost_steps"):
        assert pooled[key] == pytest.approx(whole[key], rel=1e-12), key
    for label, _, _ in GAP_BINS:
        assert pooled["rmse_by_gap"][label]["steps"] == whole["rmse_by_gap"][label]["steps"]
        if whole["rmse_by_gap"][label]["steps"]:
            assert pooled["rmse_by_gap"][label]["rmse_mm"] == pytest.approx(
                whole["rmse_by_gap"][label]["rmse_mm"]
            )


def test_mean_std_and_table_outputs(tmp_path):
    assert mean_std([1.0]) == (1.0, None)  # one seed: no spread to show
    m, s = mean_std([1.0, 3.0])
    assert m == 2.0 and s == pytest.approx(2**0.5)
    t = Table("t", "title", ["a", "b"], rows=[["x", "1.0"]], raw=[{"a": "x", "b": 1.0, "c": None}])
    t.write(tmp_path)
    assert (tmp_path / "t.csv").read_text() == "a,b,c\nx,1.0,\n"
    assert t.markdown().splitlines() == ["| a | b |", "|---|---|", "| x | 1.0 |"]


def test_ratio_by_fold_uses_each_folds_own_best_classical() -> None:
    from tipcast.benchmark.grid import BASE, BenchmarkConfig, CellKey
    from tipcast.benchmark.profiles import Profile
    from tipcast.benchmark.report_tables import table_folds
    from tipcast.benchmark.results import Results

    prof = Profile(name="t", classical=("velocity", "damped-velocity"), neural=("informer",),
                   conditions=("c1",), seeds=1, ablations=(), combined=False)
    rmse = {("velocity", "louo-B"): 2.0, ("damped-velocity", "louo-B"): 4.0, ("informer", "louo-B"): 1.0,
            ("velocity", "louo-C"): 3.0, ("damped-velocity", "louo-C"): 1.5, ("informer", "louo-C"): 3.0}
    cells = {CellKey(e, BASE, 0 if e == "informer" else None, "c1", f): {"metrics": {"rmse_lost_mm": v}}
             for (e, f), v in rmse.items()}
    res = Results(BenchmarkConfig(prof, louo=True), cells, list(cells))
    t = table_folds(res)
    assert [(r["test user"], r["estimator"]) for r in t.raw] == [("B", "informer"), ("C", "informer")]
    assert t.raw[0]["c1"] == 0.5 and t.raw[1]["c1"] == 2.0  # B: over velocity's 2.0; C: over DV's 1.5
    one = Results(BenchmarkConfig(prof), {k: v for k, v in cells.items() if k.fold == "louo-B"},
                  [k for k in cells if k.fold == "louo-B"])
    assert table_folds(one) is None  # one fold: the pooled ratio table says it all


def test_every_estimator_safety_table_only_when_all_are_scored() -> None:
    """The full profile bounds every estimator: one row each (coverage per condition, the worst radius /
    oracle, violations summed over seeds); a profile bounding only the live three gets no such table."""
    from tipcast.benchmark.grid import BASE, BenchmarkConfig, CellKey
    from tipcast.benchmark.profiles import Profile
    from tipcast.benchmark.report_safety import table_every_estimator
    from tipcast.benchmark.results import Results

    classical = ("hold-last", "velocity", "damped-velocity")
    prof = Profile(name="t", classical=classical, neural=("informer", "gru"), conditions=("c1", "b2"),
                   seeds=2, ablations=(), combined=False, safety=None)

    def block(cov: float, ratio: float, viol: int) -> dict:
        return {"metrics": {"coverage_lost": cov, "radius_mean_mm": ratio, "oracle_radius_mm": 1.0,
                            "limit_violations": viol, "rmse_lost_mm": 1.0}}

    cells = {}
    for e in (*classical, "informer", "gru"):
        for seed in ((0, 1) if e in ("informer", "gru") else (None,)):
            for c, cov in (("c1", 0.95), ("b2", 0.93)):
                cells[CellKey(e, BASE, seed, c, "protocol")] = {
                    "metrics": {"rmse_lost_mm": 1.0}, "safety": block(cov, 1.2 if c == "b2" else 0.9,
                                                                       1 if e == "gru" else 0)}
    t = table_every_estimator(Results(BenchmarkConfig(prof), cells, list(cells)))
    assert t is not None and len(t.rows) == 5
    gru = next(r for r in t.raw if r["estimator"] == "gru")
    assert gru["coverage_c1_pct"] == pytest.approx(95.0) and gru["coverage_b2_pct"] == pytest.approx(93.0)
    assert gru["max_radius_over_oracle"] == pytest.approx(1.2)
    assert gru["limit_violations"] == 4  # 2 conditions x 2 seeds
    few = {k: v for k, v in cells.items() if k.estimator in ("damped-velocity", "informer")}
    assert table_every_estimator(Results(BenchmarkConfig(prof), few, list(few))) is None


def test_safety_by_fold_keeps_each_test_users_coverage_and_step_apart() -> None:
    """Per fold: coverage per condition from that fold's cells only, the largest step over its conditions,
    violations summed; one fold gives no table."""
    from tipcast.benchmark.grid import BASE, BenchmarkConfig, CellKey
    from tipcast.benchmark.profiles import Profile
    from tipcast.benchmark.report_safety import table_safety_by_fold
    from tipcast.benchmark.results import Results

    prof = Profile(name="t", classical=("damped-velocity",), neural=(), conditions=("c1", "b2"), seeds=1,
                   ablations=(), combined=False, safety=None)

    def cell(cov: float, step: float, viol: int) -> dict:
        m = {"coverage_lost": cov, "cmd_max_step_mm": step, "truth_step_p999_mm": 4.0,
             "limit_violations": viol, "radius_mean_mm": 1.0, "oracle_radius_mm": 1.0}
        gaps = {label: {"rmse_mm": 1.0, "steps": 1} for label, _, _ in GAP_BINS}
        acc = {"rmse_lost_mm": 1.0, "rmse_all_mm": 1.0, "lost_steps": 10, "scored_steps": 20, "z_mse": 1.0,
               "z_mae": 1.0, "rmse_by_gap": gaps}  # what ``safety_rows`` pools to rank the baselines
        return {"metrics": acc, "safety": {"metrics": m}}

    cells = {CellKey("damped-velocity", BASE, None, "c1", "louo-B"): cell(0.95, 3.0, 0),
             CellKey("damped-velocity", BASE, None, "b2", "louo-B"): cell(0.93, 3.5, 2),
             CellKey("damped-velocity", BASE, None, "c1", "louo-C"): cell(0.96, 3.9, 0),
             CellKey("damped-velocity", BASE, None, "b2", "louo-C"): cell(0.97, 2.0, 0)}
    t = table_safety_by_fold(Results(BenchmarkConfig(prof, louo=True), cells, list(cells)))
    b, c = t.raw
    assert (b["test user"], c["test user"]) == ("B", "C")
    assert b["coverage_b2_pct"] == pytest.approx(93.0) and c["coverage_b2_pct"] == pytest.approx(97.0)
    assert (b["cmd_max_step_mm"], c["cmd_max_step_mm"]) == (3.5, 3.9)
    assert (b["limit_violations"], c["limit_violations"]) == (2, 0)
    one = {k: v for k, v in cells.items() if k.fold == "louo-B"}
    assert table_safety_by_fold(Results(BenchmarkConfig(prof), one, list(one))) is None
