"""Training on several tasks: pooled training users, validation per task, checkpoints that name their tasks,
and each task scored on its own. Two synthetic seeds stand for two tasks."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from tipcast.benchmark.evaluate import evaluate
from tipcast.cli.main import app
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import Trial, split_by_user, synthetic_task
from tipcast.neural.checkpoint import BEST, LAST, load_checkpoint
from tipcast.training.config import TrainConfig
from tipcast.training.data import as_task, by_task, load_tasks, parse_tasks
from tipcast.training.trainer import merge_task_metrics, train

torch.set_num_threads(1)

CONDS = ("c3", "b1")


def _task(seed: int, name: str, T: int = 250) -> list[Trial]:
    """One trial per user B..I, cut to T ticks, labelled ``name``."""
    trials = synthetic_task(seed=seed, n_users=8, trials_per_user=1)
    return as_task([Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:T].copy()) for t in trials],
                   name)


def _config(**kw) -> TrainConfig:
    base = dict(model="gru", model_params={"d_model": 8},
                features={"seq_len": 12, "label_len": 4, "horizon": 6}, max_steps=4, eval_every=2,
                batch_size=16, warmup_steps=1, train_conditions=CONDS,
                val_conditions=CONDS, num_threads=1, patience=100, linear_traces=1)
    base.update(kw)
    return TrainConfig.from_dict(base)


@pytest.fixture(scope="module")
def two_tasks(tmp_path_factory):
    """Splits of two synthetic "tasks" and one run trained on both (training users of each, C of each)."""
    splits = {"SynA": split_by_user(_task(0, "SynA")), "SynB": split_by_user(_task(1, "SynB"))}
    out = tmp_path_factory.mktemp("run")
    res = train(_config(), [t for s in splits.values() for t in s.train],
                [t for s in splits.values() for t in s.val], out, resume=False, progress=False)
    return splits, out, res


def test_checkpoint_records_its_tasks_and_validation_scores_each(two_tasks) -> None:
    splits, out, res = two_tasks
    ck = load_checkpoint(out / LAST)
    assert ck["tasks"] == ["SynA", "SynB"]
    h = res.history[-1]
    assert set(h["task_score"]) == {"SynA", "SynB"}
    assert set(h["val_mm"]) == {f"{task}/{c}" for task in ("SynA", "SynB") for c in CONDS}
    # the score is the mean over conditions × tasks of model / prior RMSE
    ratios = [h["val_mm"][k] / h["prior_mm"][k] for k in h["val_mm"]]
    assert h["score"] == pytest.approx(float(np.mean(ratios)), rel=1e-12)
    assert h["score"] == pytest.approx(float(np.mean(list(h["task_score"].values()))), rel=1e-12)


def test_multitask_checkpoint_evaluates_on_each_task_separately(two_tasks) -> None:
    splits, out, _ = two_tasks
    est = NeuralEstimator.from_checkpoint(out / BEST)
    cells = {task: evaluate(est, split, ["c3"], traces=1, progress=False)[0].metrics
             for task, split in splits.items()}
    for task, m in cells.items():
        assert m["trials"] == [t.name for t in splits[task].test]
        assert all(n.startswith(f"{task}_") for n in m["trials"])
        assert np.isfinite(m["rmse_lost_mm"]) and m["lost_steps"] > 0
    assert cells["SynA"]["rmse_lost_mm"] != cells["SynB"]["rmse_lost_mm"]


def test_resume_on_other_tasks_is_refused(two_tasks, tmp_path) -> None:
    splits, out, _ = two_tasks
    a = splits["SynA"]
    with pytest.raises(ValueError, match=r"data.tasks: \['SynA', 'SynB'\] there, \['SynA'\] now"):
        train(_config(max_steps=6), a.train, a.val, out, resume=True, progress=False)


def test_one_task_keeps_the_single_task_metrics() -> None:
    m = {"model_mm": {"c1": 1.0}, "prior_mm": {"c1": 2.0}, "ratio": {"c1": 0.5}, "score": 0.5}
    assert merge_task_metrics({"Knot_Tying": m}) is m  # no "task_score", no renamed keys: history unchanged
    two = merge_task_metrics({"A": m, "B": {**m, "ratio": {"c1": 1.0}, "score": 1.0}})
    assert two["score"] == 0.75 and two["task_score"] == {"A": 0.5, "B": 1.0}
    assert set(two["ratio"]) == {"A/c1", "B/c1"}


def test_task_names_and_grouping() -> None:
    assert parse_tasks("Knot_Tying, Needle_Passing") == ["Knot_Tying", "Needle_Passing"]
    for bad, msg in (("Knot_Tying,", "empty task name"), ("A,A", "named twice")):
        with pytest.raises(ValueError, match=msg):
            parse_tasks(bad)
    with pytest.raises(ValueError, match="2 tasks need --data"):
        load_tasks(None, ["A", "B"])
    trials = _task(0, "SynA")[:2] + _task(1, "SynB")[:1] + _task(0, "SynA")[2:3]
    groups = by_task(trials)
    assert list(groups) == ["SynA", "SynB"] and [len(v) for v in groups.values()] == [3, 1]
    assert trials[0].name == "SynA_B001" and trials[2].name == "SynB_B001"


def test_cli_several_tasks_without_data_is_one_line(tmp_path) -> None:
    args = ["train", "--task", "Knot_Tying,Needle_Passing", "--out", str(tmp_path / "r")]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "2 tasks need --data" in lines[0], r.output


JIGSAWS = Path(os.environ.get("TIPCAST_SHARED", "/nonexistent")) / "data" / "jigsaws"


@pytest.mark.skipif(not (JIGSAWS / "Needle_Passing").is_dir(), reason="JIGSAWS data not available")
def test_real_tasks_split_per_task() -> None:
    """Needle_Passing has no user G: its training users are B, D, F, H; user C validates each task."""
    train_trials, val_trials = load_tasks(JIGSAWS, ["Knot_Tying", "Needle_Passing"])
    users = {task: sorted({t.user for t in ts}) for task, ts in by_task(train_trials).items()}
    assert users == {"Knot_Tying": ["B", "D", "F", "G", "H"], "Needle_Passing": ["B", "D", "F", "H"]}
    assert {(t.task, t.user) for t in val_trials} == {("Knot_Tying", "C"), ("Needle_Passing", "C")}
