"""``tipcast tune`` on a tiny synthetic study (SQLite): trials run, prune, resume, and the best config
trains with ``tipcast train --config``. The PostgreSQL path runs when TIPCAST_TEST_POSTGRES_URL is set."""

from __future__ import annotations

import json
import os

import optuna
import pytest
from tests.training.helpers import short_trials

from tipcast.kinematics.splits import split_by_user
from tipcast.training.config import TrainConfig
from tipcast.training.tune import default_params, suggest, tune


@pytest.fixture(scope="module")
def split():
    return split_by_user(short_trials(8, T=260))  # one short trial per user B..I


def _base() -> TrainConfig:
    return TrainConfig.from_dict({"model": "gru", "max_steps": 6, "eval_every": 2, "batch_size": 16,
                                  "warmup_steps": 1, "train_conditions": ["c3", "b1"],
                                  "val_conditions": ["c3", "b1"], "num_threads": 1, "linear_traces": 1})


def _run(split, out, storage=None, trials=3):
    return tune("gru", split, out, trials, base=_base(), storage=storage, conditions=("c3", "b1"),
                progress=False)


@pytest.mark.slow
def test_tune_sqlite_writes_a_config_train_accepts_and_resumes(tmp_path, split) -> None:
    study = _run(split, tmp_path)
    assert len(study.trials) == 3 and (tmp_path / "study.db").is_file()
    # trial 0 is the shipped default, scored under the study's own objective (the reference)
    assert study.trials[0].params == default_params("gru", _base())
    finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert finished and all(0 < t.value < 10 for t in finished)
    # every trial reported the trainer's score at its evaluation points (what the pruner reads)
    assert all(sorted(t.intermediate_values) == [2, 4, 6] for t in finished)
    best = json.loads((tmp_path / "best_config.json").read_text())
    cfg = TrainConfig.from_dict(best)
    assert cfg.model == "gru" and cfg.features.seq_len == best["features"]["seq_len"]
    assert cfg.model_params == study.best_trial.user_attrs["config"]["model_params"]
    assert (tmp_path / "optimization_history.png").stat().st_size > 1000
    assert len(finished) == 3  # the median pruner waits for 5 trials: none pruned yet
    importances = json.loads((tmp_path / "param_importances.json").read_text())
    assert set(importances) <= set(study.best_trial.params) and abs(sum(importances.values()) - 1) < 1e-6
    again = _run(split, tmp_path, trials=4)  # the same folder continues the study: one more trial
    assert len(again.trials) == 4


@pytest.mark.skipif("TIPCAST_TEST_POSTGRES_URL" not in os.environ, reason="no PostgreSQL URL given")
def test_tune_postgres_shares_one_study(tmp_path, split) -> None:
    url = os.environ["TIPCAST_TEST_POSTGRES_URL"]
    a = _run(split, tmp_path / "a", storage=url, trials=1)
    b = _run(split, tmp_path / "b", storage=url, trials=2)  # another process/machine: same study
    assert b.study_name == a.study_name and len(b.trials) == 2


@pytest.mark.parametrize("model", ["informer", "lstm", "gru", "rnn", "tcn", "transformer"])
def test_default_params_name_exactly_what_suggest_searches(model) -> None:
    # default_params lists the searched names per model beside suggest(): this keeps the two in step
    trial = optuna.create_study().ask()
    suggest(trial, model)
    assert set(default_params(model, TrainConfig())) == set(trial.params)
