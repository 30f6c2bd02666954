"""The data options of train / evaluate / benchmark / tune (several --data, --rate, --test-users,
--val-users) and the checkpoint's rate (--resample, export --rate): each mistake one line, exit code 2."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tests.recordings.datasets import make_dataset
from typer.testing import CliRunner

from tipcast.cli.main import app
from tipcast.neural.checkpoint import LEGACY_RATE_HZ, load_checkpoint, trained_rate

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[2]
CHECKPOINTS = REPO / "tests" / "data" / "checkpoints"


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("data")
    return make_dataset(root / "lab30", rate=30.0), make_dataset(root / "lab100", rate=100.0, seconds=6.0)


def _error(args: list[str]) -> str:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert "Traceback" not in res.output
    return lines[0]


@pytest.mark.parametrize("command", ["evaluate", "tune", "train", "benchmark"])
def test_different_rates_one_line(command: str, datasets: tuple[Path, Path], tmp_path: Path) -> None:
    a, b = datasets
    out = [] if command == "evaluate" else ["--out", str(tmp_path / "o")]
    if command == "benchmark":
        out += ["--report-only"]
    line = _error([command, "--data", str(a), "--data", str(b), *out])
    assert "different rates" in line and "30 Hz" in line and "100 Hz" in line and "--rate" in line


def test_unknown_user_lists_the_users(datasets: tuple[Path, Path]) -> None:
    line = _error(["evaluate", "--data", str(datasets[0]), "--test-users", "Z", "--val-users", "C"])
    assert "unknown user 'Z'" in line and "B, C, D, E, F, G, H, I" in line
    line = _error(["evaluate", "--data", str(datasets[0]), "--test-users", "E"])
    assert "go together" in line


def test_bad_rate_and_task(datasets: tuple[Path, Path]) -> None:
    assert "--rate" in _error(["evaluate", "--data", str(datasets[0]), "--rate", "-3"])
    assert "named twice" in _error(["evaluate", "--task", "Knot_Tying", "--task", "Knot_Tying"])


def test_old_checkpoints_are_30_hz() -> None:
    for name in ("informer", "gru_projection"):
        assert trained_rate(load_checkpoint(CHECKPOINTS / name)) == LEGACY_RATE_HZ == 30.0


def test_checkpoint_at_another_rate_refused_then_resampled(datasets: tuple[Path, Path]) -> None:
    ck = str(CHECKPOINTS / "informer")
    base = ["evaluate", "--data", str(datasets[1]), "--checkpoint", ck, "--estimators", "",
            "--conditions", "c1", "--traces", "1", "--no-combined"]
    line = _error(base)
    assert "trained at 30 Hz, the data are at 100 Hz" in line and "--resample" in line
    res = CliRunner().invoke(app, [*base, "--resample"])
    assert res.exit_code == 0, res.output
    assert "informer" in res.output


def test_export_rate(tmp_path: Path) -> None:
    line = _error(["export", "--checkpoint", str(CHECKPOINTS / "informer"), "--rate", "100",
                   "--out", str(tmp_path / "m.onnx")])
    assert "trained at 30 Hz" in line


def test_train_on_two_datasets_records_rate_and_datasets(datasets: tuple[Path, Path], tmp_path: Path) -> None:
    from tipcast import Pipeline
    from tipcast.kinematics.sources import load_sources, pooled

    cfg = tmp_path / "tiny.toml"
    cfg.write_text('model_params = { d_model = 8 }\neval_every = 2\nbatch_size = 16\nwarmup_steps = 1\n'
                   'train_conditions = ["c3"]\nval_conditions = ["c3"]\nnum_threads = 1\n'
                   '[features]\nseq_len = 12\nlabel_len = 4\nhorizon = 6\n')
    run = tmp_path / "run"
    a, b = datasets
    r = CliRunner().invoke(app, ["train", "--model", "gru", "--config", str(cfg), "--max-steps", "2",
                                 "--data", str(a), "--data", str(b), "--rate", "50", "--out", str(run)])
    assert r.exit_code == 0, r.output
    rec = load_checkpoint(run)["recording"]
    assert rec["rate_hz"] == 50.0 and rec["units"]["position"] == "m"
    assert [d["name"] for d in rec["datasets"]] == ["out1", "out2"]
    assert all(len(d["sha256"]) == 64 and d["rate_hz"] == 50.0 for d in rec["datasets"])
    assert rec["split"]["val"] == ["out1:C", "out2:C"]
    line = _error(["evaluate", "--data", str(a), "--checkpoint", str(run), "--estimators", ""])
    assert "trained at 50 Hz, the data are at 30 Hz" in line
    trials = pooled(load_sources([a]))
    with pytest.raises(ValueError, match="trained at 50 Hz, the data are at 30 Hz"):
        Pipeline.from_checkpoint(run, trials, combined=False)
    assert Pipeline.from_checkpoint(run, pooled(load_sources([a], rate_hz=50.0)), combined=False)


def test_benchmark_folds_over_several_datasets(datasets: tuple[Path, Path]) -> None:
    from tipcast.benchmark.grid import BenchmarkConfig, load_folds
    from tipcast.benchmark.profiles import get_profile

    prof = get_profile("quick")
    # a benchmark directory written before these fields existed holds the same config: it still resumes
    assert set(BenchmarkConfig(profile=prof).to_dict()) == {"profile", "data", "task", "train_task",
                                                            "test_task", "louo"}
    a, b = datasets
    cfg = BenchmarkConfig(profile=prof, data=str(a), extra_data=(str(b),), rate_hz=50.0)
    split = load_folds(cfg)["protocol"]
    assert split.users.val == ("out1:C", "out2:C") and {t.rate_hz for t in split.test} == {50.0}
    assert "+ " in cfg.data_label and "50 Hz" in cfg.data_label
    louo = load_folds(BenchmarkConfig(profile=prof, data=str(a), extra_data=(str(b),), rate_hz=50.0,
                                      louo=True))
    assert len(louo) == 16  # one fold per user of the two datasets
    named = BenchmarkConfig(profile=prof, data=str(a), test_users=("E",), val_users=("C",))
    assert load_folds(named)["protocol"].users.test == ("E",)
