"""A run directory is resumed only by the same run (seed, data, model, features, objective), and held by one
process at a time: the second run of a different configuration exits 2 naming the first difference."""

from __future__ import annotations

import json

import optuna
import pytest
import torch
from tests.training.helpers import CFG, short_trials
from typer.testing import CliRunner

from tipcast.cli.main import app
from tipcast.io import run_lock
from tipcast.training import train
from tipcast.training.config import TrainConfig
from tipcast.training.resume import data_fingerprint, resume_checkpoint, resume_mismatch
from tipcast.training.tune import check_study

torch.set_num_threads(1)


def _cfg(**kw) -> TrainConfig:
    base = dict(model="gru", model_params={"d_model": 8}, features=CFG.model_dump(), max_steps=2,
                eval_every=2, batch_size=16, warmup_steps=1, train_conditions=("c3",), val_conditions=("c3",),
                num_threads=1, linear_traces=1)
    return TrainConfig.from_dict({**base, **kw})


@pytest.fixture(scope="module")
def trials():
    return short_trials(4, T=160)


@pytest.mark.slow
def test_only_the_same_run_is_resumed(tmp_path, trials) -> None:
    train(_cfg(), trials[:2], trials[2:], tmp_path, progress=False)
    data = data_fingerprint(trials[:2], trials[2:])
    assert torch.load(tmp_path / "last.pt", weights_only=True)["data"] == data
    assert resume_checkpoint(tmp_path, _cfg(max_steps=4, num_threads=2), data) is not None  # budget: may grow
    for kw, field in (({"seed": 1}, "seed: 0 there, 1 now"), ({"model": "lstm"}, "model: 'gru' there"),
                      ({"features": {**CFG.model_dump(), "horizon": 8}}, "features.horizon: 6 there, 8 now"),
                      ({"lr": 1e-3}, "lr: 0.002 there, 0.001 now"),
                      ({"objective": {"alpha": 0.1}}, "objective.alpha: None there, 0.1 now")):
        with pytest.raises(ValueError, match=f"{field}.*--force-new"):
            train(_cfg(**kw), trials[:2], trials[2:], tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"data\.(trials|sha256)"):  # other trials: other data
        train(_cfg(), trials[1:3], trials[3:], tmp_path, progress=False)
    assert resume_mismatch({"config": _cfg().to_dict()}, _cfg(), data) is None  # an old run: no data stored


@pytest.mark.slow
def test_cli_train_seed_1_on_a_seed_0_run_exits_2_naming_the_seed(tmp_path) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('model_params = { d_model = 8 }\neval_every = 2\nbatch_size = 16\nwarmup_steps = 1\n'
                   'train_conditions = ["c3"]\nval_conditions = ["c3"]\nnum_threads = 1\nlinear_traces = 1\n'
                   '[features]\nseq_len = 12\nlabel_len = 4\nhorizon = 6\n')
    run = tmp_path / "run"
    args = ["train", "--model", "gru", "--config", str(cfg), "--max-steps", "2", "--out", str(run),
            "--no-error-head"]
    r = CliRunner().invoke(app, [*args, "--seed", "0"])
    assert r.exit_code == 0, r.output
    assert oct((run / "best.pt").stat().st_mode & 0o777) == oct(0o600)
    assert oct(run.stat().st_mode & 0o777) == oct(0o700)
    before = (run / "config.json").read_text()
    r = CliRunner().invoke(app, [*args, "--seed", "1"])
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and r.stderr.count("\n") == 1
    assert "seed: 0 there, 1 now" in r.stderr and "--force-new" in r.stderr
    assert (run / "config.json").read_text() == before  # a refused resume leaves the run as it was
    with run_lock(run):  # another process's run in the folder: refused, not written over
        r = CliRunner().invoke(app, [*args, "--seed", "0"])
    assert r.exit_code == 1 and "in use by pid" in r.stderr, r.output
    r = CliRunner().invoke(app, [*args, "--seed", "1", "--force-new"])
    assert r.exit_code == 0, r.output
    assert json.loads((run / "config.json").read_text())["seed"] == 1


def test_a_study_is_continued_only_with_its_base_config_and_data(tmp_path) -> None:
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 's.db'}", study_name="s")
    data = {"tasks": ["T"], "trials": 2, "sha256": "ab"}
    check_study(study, _cfg(), data)  # the first run records them
    check_study(study, _cfg(num_threads=2, max_minutes=3.0), data)  # pace: may change
    with pytest.raises(ValueError, match="max_steps: 2 there, 9 now"):  # the trials' budget may not
        check_study(study, _cfg(max_steps=9), data)
    with pytest.raises(ValueError, match="data.sha256"):
        check_study(study, _cfg(), {**data, "sha256": "cd"})
