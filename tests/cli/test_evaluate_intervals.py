"""`tipcast evaluate --intervals/--governor` end to end on the synthetic data, with a checkpoint that has (or
lacks) its calibration.json; and `tipcast evaluate` without the flags prints what it printed before."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from tipcast.benchmark.evaluate import Safety, evaluate
from tipcast.cli.main import app
from tipcast.cli.options import load_split
from tipcast.estimators.neural import NeuralEstimator
from tipcast.protocol.streams import fit_streams
from tipcast.safety import BoundConfig, ConformalBound
from tipcast.safety.calibration import CALIBRATION_FILE, reference, save_calibration

torch.set_num_threads(1)
CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "checkpoints" / "informer"
ARGS = ["evaluate", "--estimators", "damped-velocity", "--conditions", "c3", "--traces", "1"]


def _run(*args: str) -> str:
    """The command's output (stdout and stderr), from the first table on (the progress bar is left out)."""
    r = CliRunner().invoke(app, [*ARGS, *args])
    assert r.exit_code == 0, r.output
    return r.output[r.output.index("### "):]


@pytest.mark.slow
def test_checkpoint_calibration_file_is_used(tmp_path) -> None:
    """The checkpoint's calibration.json (here a hand-made bound, online update off) is the bound evaluate
    applies to it: the same radii as the library gives with that bound; limits hold for both rows."""
    ck = tmp_path / "informer"
    shutil.copytree(CHECKPOINT, ck)
    split = load_split(None, "Knot_Tying")
    ref = reference(split)
    # one quantile per GAP_BINS bin (the file's schema refuses a list of another length)
    bound = ConformalBound(ref.gain_, ref.tau_, BoundConfig(gamma=0.0),
                           quantiles=[0.004 * (b + 1) for b in range(11)])
    save_calibration(ck / CALIBRATION_FILE, bound, "synthetic", split)
    out = _run("--checkpoint", str(ck), "--intervals", "0.95", "--governor",
               "--json", str(tmp_path / "a.json"))
    assert "on the fly" not in out
    rows = json.loads((tmp_path / "a.json").read_text())["results"]
    assert [r["estimator"] for r in rows] == ["damped-velocity", "informer", "combined"]
    assert all(r["limit_violations"] == 0 and 0 <= r["coverage_lost"] <= 1 for r in rows)
    est = NeuralEstimator.from_checkpoint(ck).fit(fit_streams(split.train))
    [cell] = evaluate(est, split, ["c3"], traces=1, fit=False, progress=False,
                      safety=Safety(preset={id(est): bound}))
    assert rows[1]["radius_mean_mm"] == pytest.approx(cell.metrics["radius_mean_mm"], rel=1e-9)
    assert rows[1]["coverage_lost"] == cell.metrics["coverage_lost"]


def test_without_flags_the_table_and_json_are_as_before(tmp_path) -> None:
    plain = _run("--json", str(tmp_path / "plain.json"))
    flagged = _run("--intervals", "0.9", "--json", str(tmp_path / "flagged.json"))
    assert "coverage" not in plain
    head = plain.split("### RMSE (mm) by frames")[0]
    assert flagged.startswith(head)  # the old tables, unchanged, then the bound's table
    [p] = json.loads((tmp_path / "plain.json").read_text())["results"]
    [f] = json.loads((tmp_path / "flagged.json").read_text())["results"]
    assert {k: f[k] for k in p} == p
    assert set(f) - set(p) == {"coverage_lost", "radius_mean_mm", "oracle_radius_mm", "coverage_by_gap"}


@pytest.mark.parametrize("args, where", [(["--intervals", "1.5"], "--intervals"),
                                         (["--r-max", "0"], "--r-max")])
def test_bad_flag_is_one_line(args, where) -> None:
    r = CliRunner().invoke(app, [*ARGS, *args])
    assert r.exit_code == 2 and where in r.output and "Traceback" not in r.output
