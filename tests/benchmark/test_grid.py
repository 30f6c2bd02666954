"""Grid plumbing: folds (protocol, LOUO, cross-task), config overrides, training resume, the CLI's refusal."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from tipcast.benchmark import grid
from tipcast.benchmark.grid import BenchmarkConfig, CellKey, ensure_trained, load_folds, train_config
from tipcast.benchmark.profiles import ALL_ABLATIONS, FULL, QUICK
from tipcast.cli.main import app

from .helpers import micro_folds, micro_profile


def test_train_config_merges_budget_and_ablation_one_level_deep():
    ab = next(a for a in ALL_ABLATIONS if a.name == "no-netfeat")
    cfg = train_config(QUICK, "informer", 2, ab)
    assert cfg.seed == 2 and cfg.max_minutes == QUICK.train["max_minutes"]
    assert cfg.features.network_features is False and cfg.features.seq_len == 48  # the rest kept
    pa = train_config(QUICK, "informer", 0, next(a for a in ALL_ABLATIONS if a.name == "pos-aware"))
    assert pa.model_params == {"pos_aware_lambda": 1.0}
    full = train_config(FULL, "lstm", 0)
    assert full.max_steps == 800 < type(full)().max_steps  # the budget of BENCHMARKS' neural numbers


def test_every_ablation_is_a_valid_training_config():
    from tipcast.objectives import ObjectiveConfig

    base = train_config(FULL, "informer", 0).to_dict()
    for ab in ALL_ABLATIONS:
        cfg = train_config(FULL, "informer", 0, ab)  # unknown keys raise here, not hours into a run
        d = cfg.to_dict()
        changed = {k for k in d if d[k] != base[k]}
        assert changed == set(ab.overrides), (ab.name, changed)  # one switch away from the base Informer
        for k, v in ab.overrides.items():
            if isinstance(v, dict):  # merged one level deep: the override's keys set, the others kept
                assert d[k] == {**base[k], **v}, ab.name
            else:
                assert d[k] == v, ab.name
        objective = ObjectiveConfig(**cfg.objective)
        for k, v in ab.overrides.get("objective", {}).items():
            assert getattr(objective, k) == v, (ab.name, k)


def test_a_cell_equals_evaluate_on_the_same_estimator():
    """``run_cell`` (no I/O) gives evaluate's metrics, D = 0 equal to them, and the figure trace's arrays."""
    from tipcast.benchmark.evaluate import evaluate
    from tipcast.estimators import make_estimator
    from tipcast.network import transmit
    from tipcast.protocol.streams import fit_streams

    cfg = BenchmarkConfig(micro_profile(figure_condition="b2"))
    split = micro_folds()["protocol"]
    est = make_estimator("velocity").fit(fit_streams(split.train))
    key = CellKey("velocity", grid.BASE, None, "b2", "protocol")
    cell = grid.run_cell(cfg, key, est, split)
    [expected] = evaluate(est, split, ["b2"], traces=1, fit=False, progress=False)
    assert json.dumps(cell["metrics"]) == json.dumps(expected.metrics)  # every key, NaN bins included
    assert set(cell["playout"]) == {"0", "2"} and cell["elapsed_s"] > 0
    for k in ("rmse_lost_mm", "rmse_all_mm", "z_mse", "lost_steps"):
        assert cell["playout"]["0"][k] == expected.metrics[k]
    assert cell["playout"]["2"]["lost_steps"] == expected.metrics["lost_steps"]
    assert cell["playout"]["2"]["rmse_lost_mm"] != expected.metrics["rmse_lost_mm"]  # the lag changes it
    stream = transmit(split.test[0], "b2", 0)
    fig = cell["figure"]
    assert str(fig["trial"]) == split.test[0].name
    np.testing.assert_array_equal(fig["received"], stream.received)
    np.testing.assert_array_equal(fig["estimate"], est.estimate(stream))
    other = grid.run_cell(cfg, CellKey("velocity", grid.BASE, None, "c3", "protocol"), est, split)
    assert "figure" not in other  # only the figure condition carries arrays
    assert "safety" not in cell  # velocity is not in the profile's safety set
    every = dataclasses.replace(cfg, profile=dataclasses.replace(cfg.profile, safety=None))
    vel = CellKey("velocity", grid.BASE, None, "c3", "protocol")
    assert "safety" in grid.run_cell(every, vel, est, split)  # safety=None: every estimator is bounded
    # damped velocity: the bound's and the governor's metrics, the r_max sweep on the figure condition
    # only, and the figure trace's radius and command
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    cell = grid.run_cell(cfg, CellKey("damped-velocity", grid.BASE, None, "b2", "protocol"), dv, split)
    other = grid.run_cell(cfg, CellKey("damped-velocity", grid.BASE, None, "c3", "protocol"), dv, split)
    assert {"coverage_lost", "radius_mean_mm", "cmd_rmse_lost_mm"} <= set(cell["safety"]["metrics"])
    assert set(cell["safety"]["r_max_sweep"]) == {str(float(r)) for r in grid.R_MAX_SWEEP_MM}
    assert "r_max_sweep" not in other["safety"]
    fig = cell["figure"]
    assert fig["radius"].shape == (len(stream), 2) and fig["command"].shape == (len(stream), 6)


def test_unfinished_training_is_resumed(tmp_path, monkeypatch):
    calls = []

    class Result:
        best_score, best_step, steps, elapsed_s, steps_per_s, history = 0.9, 2, 4, 1.0, 4.0, []
        stopped_by = "steps"

    def fake_train(cfg, train, val, out_dir, resume, progress):
        calls.append(resume)
        return Result()

    monkeypatch.setattr("tipcast.training.trainer.train", fake_train)
    cfg = BenchmarkConfig(micro_profile())
    key = CellKey("lstm", grid.BASE, 0, "c3", "protocol")
    split = micro_folds()["protocol"]
    ck, trained = ensure_trained(tmp_path, cfg, key, split, progress=False)
    assert trained and calls == [True]  # resume=True: a killed training continues from its last.pt
    marker = json.loads((ck / "train_result.json").read_text())
    assert marker["steps"] == 4 and marker["config"]["seed"] == 0
    ensure_trained(tmp_path, cfg, key, split, progress=False)
    assert calls == [True]  # finished: not trained again


@pytest.mark.jigsaws
def test_folds_on_real_data(jigsaws_root):
    p = micro_profile()
    folds = load_folds(BenchmarkConfig(p, data=str(jigsaws_root)))
    assert list(folds) == ["protocol"] and folds["protocol"].users.test == ("E", "I")
    louo = load_folds(BenchmarkConfig(p, data=str(jigsaws_root), louo=True))
    assert len(louo) == 8 and all(s.users.test == (f[-1],) for f, s in louo.items())
    cross = load_folds(
        BenchmarkConfig(p, data=str(jigsaws_root), train_task="Knot_Tying", test_task="Knot_Tying")
    )
    assert {t.user for t in cross["protocol"].test} == {"E", "I"}


def test_cli_refuses_a_directory_of_another_config(tmp_path):
    (tmp_path / "benchmark.json").write_text(
        json.dumps({"format": grid.FORMAT, "config": {"profile": {}}, "data_fingerprint": "x"})
    )
    r = CliRunner().invoke(app, ["benchmark", "--profile", "quick", "--out", str(tmp_path)])
    assert r.exit_code == 2
    assert "holds a benchmark made with another config" in r.output
    r = CliRunner().invoke(app, ["benchmark", "--profile", "nope", "--out", str(tmp_path)])
    assert r.exit_code != 0 and "unknown profile" in r.output
