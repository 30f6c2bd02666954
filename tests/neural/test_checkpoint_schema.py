"""Checkpoints are validated (pydantic, ``CheckpointFile``) before use: one line naming the file and field."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from tipcast.cli.main import app
from tipcast.estimators.neural import NeuralEstimator
from tipcast.neural.checkpoint import CheckpointError, load_checkpoint

CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "checkpoints" / "informer" / "best.pt"


def _variant(tmp_path: Path, name: str, edit) -> Path:
    ck = dict(torch.load(CHECKPOINT, weights_only=True))
    ck["stats"], ck["model_state"] = dict(ck["stats"]), dict(ck["model_state"])
    edit(ck)
    path = tmp_path / f"{name}.pt"
    torch.save(ck, path)
    return path


def _first(ck: dict) -> str:
    return next(iter(ck["model_state"]))


CASES = {
    "no_model_state": (lambda ck: ck.pop("model_state"), "model_state: Field required"),
    "no_stats": (lambda ck: ck.pop("stats"), "stats: Field required"),
    "no_config": (lambda ck: ck.pop("config"), "config: Field required"),
    "no_prior": (lambda ck: ck.pop("prior"), "prior: Field required"),
    "old_format": (lambda ck: ck.update(format="tipcast-neural-v0"), "format 'tipcast-neural-v0'"),
    "nan_scale": (lambda ck: ck["stats"].update(pos_scale=[float("nan")] * 6), "stats.pos_scale.0"),
    "short_scale": (lambda ck: ck["stats"].update(vel_std=[1.0] * 5), "stats.vel_std"),
    "zero_tau": (lambda ck: ck.update(prior={"gain": 1.0, "tau": 0.0}), "prior.tau"),
    "unknown_model": (lambda ck: ck.update(model_name="bert"), "unknown model 'bert'"),
    "nan_weight": (lambda ck: ck["model_state"].update(
        {_first(ck): ck["model_state"][_first(ck)] * float("nan")}), "NaN or infinite"),
    "bad_shape": (lambda ck: ck["model_state"].update({_first(ck): torch.zeros(3)}),
                  r"is \(3,\) in the file"),
    "extra_weight": (lambda ck: ck["model_state"].update(bogus=torch.zeros(3)),
                     r"'bogus' is \(3,\) in the file"),
    # a forged size would allocate terabytes: refused from the meta-device build, before any allocation
    "huge_model": (lambda ck: ck.update(model_params={**ck["model_params"], "d_model": 8192, "d_ff": 32768}),
                   "do not fit the model its config builds"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_damaged_checkpoint_is_one_line_naming_the_field(tmp_path, name: str) -> None:
    edit, what = CASES[name]
    path = _variant(tmp_path, name, edit)
    with pytest.raises(CheckpointError, match=what) as info:
        NeuralEstimator.from_checkpoint(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_the_shipped_checkpoints_pass() -> None:
    for path in CHECKPOINT.parents[1].glob("*/best.pt"):
        assert load_checkpoint(path)["format"] == "tipcast-neural-v1"


def test_export_of_a_checkpoint_without_its_keys_exits_2_in_one_line(tmp_path) -> None:
    path = _variant(tmp_path, "keyless", lambda ck: [ck.pop(k) for k in ("model_state", "stats", "prior")])
    r = CliRunner().invoke(app, ["export", "--checkpoint", str(path), "--out", str(tmp_path / "m.onnx")])
    assert r.exit_code == 2, r.output
    assert r.output.count("\n") == 1 and "Traceback" not in r.output
    assert str(path) in r.output and "model_state" in r.output
