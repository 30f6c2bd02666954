"""`tipcast evaluate --checkpoint DIR` scores the row `combined` beside the bare model's (``--no-combined``:
the bare model only), with the numbers the library gives for the combination fitted as evaluate fits it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from tipcast.benchmark.evaluate import evaluate, fit_estimator
from tipcast.cli.main import app
from tipcast.cli.options import load_split
from tipcast.estimators import make_estimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.protocol.streams import fit_streams

torch.set_num_threads(1)
CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "checkpoints" / "informer"


def _rows(tmp_path: Path, *extra: str) -> list[dict]:
    out = tmp_path / "r.json"
    r = CliRunner().invoke(app, ["evaluate", "--estimators", "", "--checkpoint", str(CHECKPOINT),
                                 "--conditions", "b1", "--traces", "1", "--json", str(out), *extra])
    assert r.exit_code == 0, r.output
    return json.loads(out.read_text())["results"]


def test_checkpoint_gets_a_combined_row_beside_the_bare_model(tmp_path) -> None:
    rows = _rows(tmp_path)
    assert [r["estimator"] for r in rows] == ["informer", "combined"]
    bare, comb = rows
    assert comb["rmse_lost_mm"] != pytest.approx(bare["rmse_lost_mm"], rel=1e-6)  # a different estimator
    assert {"eta_1-1", "discount_1-1"} <= set(comb["params"])
    # the library's number for the combination fitted as evaluate fits it (weights' settings on user C)
    split = load_split(None, "Knot_Tying")
    ce = make_estimator("combined", neural=NeuralEstimator.from_checkpoint(CHECKPOINT))
    fit_estimator(ce, fit_streams(split.train), split)
    assert ce.names_ == ("informer", "damped-velocity")
    [cell] = evaluate(ce, split, ["b1"], traces=1, fit=False, progress=False)
    assert cell.metrics["rmse_lost_mm"] == pytest.approx(comb["rmse_lost_mm"], rel=1e-9)
    assert [r["estimator"] for r in _rows(tmp_path, "--no-combined")] == ["informer"]
