"""`tipcast train` and `tipcast evaluate --checkpoint` end to end on the built-in synthetic data (tiny)."""

from __future__ import annotations

import json

import pytest
import torch
from typer.testing import CliRunner

from tipcast import Pipeline
from tipcast.cli.main import app
from tipcast.safety.calibration import CALIBRATION_FILE, load_calibration

torch.set_num_threads(1)


@pytest.mark.slow
def test_train_then_evaluate_checkpoint(tmp_path) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('model_params = { d_model = 8 }\neval_every = 2\nbatch_size = 16\nwarmup_steps = 1\n'
                   'train_conditions = ["c3"]\nval_conditions = ["c3"]\nnum_threads = 1\n'
                   '[features]\nseq_len = 12\nlabel_len = 4\nhorizon = 6\n')
    run = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", "--model", "gru", "--config", str(cfg), "--max-steps", "3",
                                 "--seed", "1", "--out", str(run)])
    assert r.exit_code == 0, r.output
    assert (run / "best.pt").is_file() and (run / "last.pt").is_file()
    assert json.loads((run / "config.json").read_text())["seed"] == 1
    assert "best validation score" in r.output
    # the checkpoint carries the error bound of its task, calibrated on user C
    bound, meta = load_calibration(run / CALIBRATION_FILE)
    assert meta["task"] == "synthetic" and meta["calibration_users"] == ["C"]
    assert bound.calibrated and all(q > 0 for q in bound.quantiles)
    # ... and the whole patient side: a Pipeline from the run directory alone, gated, with that bound
    pipe = Pipeline.from_checkpoint(run)
    assert "gate_" in vars(pipe.estimator) and pipe.estimator.name == "gru"
    assert pipe.bound.to_dict() == bound.to_dict()
    r = CliRunner().invoke(app, ["evaluate", "--estimators", "damped-velocity", "--checkpoint", str(run),
                                 "--conditions", "c3", "--traces", "1", "--json", str(tmp_path / "r.json")])
    assert r.exit_code == 0, r.output
    names = {x["estimator"] for x in json.loads((tmp_path / "r.json").read_text())["results"]}
    assert names == {"damped-velocity", "gru", "combined"}  # combined: around the checkpoint's network


def test_unknown_model_is_rejected(tmp_path) -> None:
    r = CliRunner().invoke(app, ["train", "--model", "bert", "--out", str(tmp_path)])
    assert r.exit_code != 0 and "unknown model" in r.output


@pytest.mark.parametrize("args,expected", [
    (["--config", "{bad}"], "{bad}: invalid TrainConfig: lr: Input should be greater than or equal to 0"),
    (["--max-steps", "0"], "command-line options: invalid TrainConfig: max_steps:"),
    (["--config", "{missing}"], "{missing}: cannot read training config"),
])
def test_bad_config_is_one_line_and_exit_2(tmp_path, args, expected) -> None:
    bad, missing = tmp_path / "bad.toml", tmp_path / "missing.toml"
    bad.write_text("lr = -1.0\n")
    args = [a.format(bad=bad, missing=missing) for a in args]
    r = CliRunner().invoke(app, ["train", "--out", str(tmp_path / "run"), *args])
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.output, r.output
    assert expected.format(bad=bad, missing=missing) in lines[0], lines[0]
    assert not (tmp_path / "run" / "config.json").exists()
