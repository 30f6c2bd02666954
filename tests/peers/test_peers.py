"""The peers (tipcast[peers]): causal as a forecaster must be, the step loop equal to the batched estimate,
neuralforecast's numbers through the fast path equal to its own predict, and the experiment's tiny run.

filterpy is a dev dependency (installed everywhere); neuralforecast only with the extra: its tests are
skipped without it, with the reason.
"""

from __future__ import annotations

import copy
import importlib.util
import runpy
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tipcast.kinematics import split_by_user, synthetic_task
from tipcast.kinematics.schema import SCHEMA
from tipcast.kinematics.synthetic import SyntheticConfig
from tipcast.network.stream import last_received_index
from tipcast.peers import make_peer
from tipcast.peers.forecast import ForecastPeer, anchor_windows
from tipcast.protocol.streams import fit_streams, make_streams

REPO = Path(__file__).resolve().parents[2]
HAS_NF = importlib.util.find_spec("neuralforecast") is not None
needs_nf = pytest.mark.skipif(not HAS_NF, reason="neuralforecast is not installed (pip install "
                              "'tipcast[peers]'); CI does not install the extra")


@pytest.fixture(scope="module")
def split():
    return split_by_user(synthetic_task(0, trials_per_user=1, config=SyntheticConfig(min_frames=300,
                                                                                     max_frames=400)))


class Drift(ForecastPeer):
    fill = "anchor"

    """A forecaster with a visible use of its whole window: anchor + k × (mean 1-step motion of the
    received pairs in the window)."""

    name = "drift"
    input_size, horizon = 8, 5

    def __init__(self) -> None:
        pass

    def _forecast_windows(self, values, mask):
        both = mask[:, 1:] * mask[:, :-1]
        d = (np.diff(values, axis=1) * both[..., None]).sum(1) / np.maximum(both.sum(1), 1)[:, None]
        return values[:, -1:, :] + np.arange(1, self.horizon + 1)[None, :, None] * d[:, None, :]


def test_window_gaps_hold_the_anchor_with_mask_zero() -> None:
    pos = np.arange(10.0)[:, None] * np.ones((1, 6))
    rec = np.array([1, 1, 0, 0, 1, 0, 1, 1, 0, 0], bool)
    vals, mask = anchor_windows(pos, rec, np.array([1, 7]), 4)
    assert mask.tolist() == [[0, 0, 1, 1], [1, 0, 1, 1]]  # ticks -2, -1 (before the stream) and 5 (lost)
    assert vals[0, :, 0].tolist() == [1, 1, 0, 1] and vals[1, :, 0].tolist() == [4, 7, 6, 7]
    vals, mask = anchor_windows(pos, rec, np.array([4, 7]), 5, "hold")
    # tick 3 of the second window: no received tick before it inside the window, so the next one's (4)
    assert mask.min() == 1 and vals[:, :, 0].tolist() == [[0, 1, 1, 1, 4], [4, 4, 4, 6, 7]]
    vals, _ = anchor_windows(pos, rec, np.array([4, 7]), 5, "interp")
    assert np.allclose(vals[:, :, 0], [[0, 1, 2, 3, 4], [4, 4, 5, 6, 7]])


@pytest.mark.parametrize("fill", ["anchor", "hold", "interp"])
def test_forecast_peer_step_equals_estimate_and_is_causal(split, fill) -> None:
    est = Drift().fit(fit_streams(split.train, ["c3"]))
    est.fill = fill
    for cond in ("c3", "b2"):
        s = make_streams(split.test[:1], cond, [0])[0]
        batched = est.estimate(s)
        est.reset()
        stepped = np.stack([est.step(s.trial.frames[t] if s.received[t] else None) for t in range(len(s))])
        np.testing.assert_allclose(stepped, batched, rtol=0, atol=1e-15)
        lost = ~s.received & (last_received_index(s.received) >= 0)
        assert est.forwards == int((s.received[:-1] & ~s.received[1:]).sum())  # one forecast per outage
        # a lost tick k after its anchor is forecast step min(k, H) from the anchor's window
        t = int(np.flatnonzero(lost)[0])
        anchor = int(last_received_index(s.received)[t])
        vals, mask = anchor_windows(s.trial.frames[:, SCHEMA.psm_position], s.received, np.array([anchor]),
                                    est.input_size, fill)
        k = min(t - anchor, est.horizon)
        np.testing.assert_allclose(batched[t], est._forecast_windows(vals, mask)[0, k - 1], atol=1e-15)
        # causality: scrambling every frame after t changes nothing up to t
        frames = s.trial.frames.copy()
        frames[t + 1:] = frames[t + 1:][::-1]
        other = replace(s, trial=replace(s.trial, frames=frames))
        np.testing.assert_array_equal(est.estimate(other)[: t + 1], batched[: t + 1])


def test_forecast_peer_lost_tables_equal_the_step_tables(split) -> None:
    est = Drift().fit(fit_streams(split.train, ["c3"]))
    s = make_streams(split.test[:1], "c4", [1])[0]
    fast = est.lost_tables(s, 9)
    est.reset()
    for t in range(len(s)):
        est.step(s.trial.frames[t] if s.received[t] else None)
        if s.received[t]:
            np.testing.assert_allclose(est.lost_table(9), fast[t], atol=1e-15)
            twin = copy.deepcopy(est)  # the table is what stepping lost ticks would give
            np.testing.assert_allclose(np.stack([twin.step(None) for _ in range(9)]), fast[t], atol=1e-15)
        else:
            assert np.isnan(fast[t]).all()


def test_kalman_peer_grid_is_scored_on_the_validation_streams(split) -> None:
    train, val = fit_streams(split.train, ["c2", "c4"]), fit_streams(split.val, ["c2", "c4"])
    est = make_peer("peer-kalman-cv").fit(train, weight_streams=val)
    grid = est.tuning_
    assert len(grid) > 4 and (est.q_, est.r_) == min(((g["q"], g["r"]) for g in grid),
                                                     key=lambda qr: next(g["rmse_lost_mm"] for g in grid
                                                                         if (g["q"], g["r"]) == qr))
    # the scores are the validation user's: rerunning one grid point on them gives the same number
    g = grid[0]
    sq = n = 0
    for s in val:
        e = est._run(s, g["q"], g["r"]) - s.truth
        sq, n = sq + (e[~s.received] ** 2).sum(), n + (~s.received).sum() * 6
    assert np.isclose(1e3 * np.sqrt(sq / n), g["rmse_lost_mm"])


@pytest.mark.parametrize("name", ["peer-kalman-cv", "peer-kalman-ca"])
def test_kalman_peer_lost_table_is_its_own_prediction(split, name) -> None:
    est = make_peer(name, q=1e-9, r=1e-12).fit(fit_streams(split.train, ["c3"]))
    s = make_streams(split.test[:1], "c3", [0])[0]
    est.reset()
    for t in range(60):
        est.step(s.trial.frames[t] if s.received[t] else None)
    twin = copy.deepcopy(est)
    np.testing.assert_allclose(est.lost_table(7), np.stack([twin.step(None) for _ in range(7)]), atol=1e-12)
    # a received tick's filtered position is near its measurement (r is tiny)
    t = 60 + int(np.flatnonzero(s.received[60:])[0])
    for u in range(60, t + 1):
        out = est.step(s.trial.frames[u] if s.received[u] else None)
    assert np.abs(out - s.trial.frames[t, SCHEMA.psm_position]).max() < 1e-4


@needs_nf
@pytest.mark.slow
@pytest.mark.parametrize("model", ["NHITS", "PatchTST"])
def test_nf_fast_path_equals_neuralforecast_predict(split, model) -> None:
    import torch

    from tipcast.peers.nf import MM, NFPeer, training_frame

    est = NFPeer(model, max_steps=2, input_size=16, horizon=6).fit(fit_streams(split.train, ["c3"]))
    trial = split.test[0]
    df = training_frame([trial])
    df = df[df.ds < 100]
    torch.manual_seed(0)
    pred = est.nf_.predict(df=df)
    col = next(c for c in pred.columns if c not in ("unique_id", "ds"))
    theirs = np.stack([pred[pred.unique_id == f"{trial.name}:{a}"][col].to_numpy() for a in range(6)], 1)
    mine = est._forecast_windows(trial.frames[None, 84:100][..., SCHEMA.psm_position], np.ones((1, 16)))
    np.testing.assert_allclose(mine[0] * MM, theirs, rtol=1e-5, atol=1e-4)  # mm (float32 inside)
    s = make_streams(split.test[:1], "c3", [0])[0]
    est.reset()
    stepped = np.stack([est.step(s.trial.frames[t] if s.received[t] else None) for t in range(len(s))])
    np.testing.assert_allclose(stepped, est.estimate(s), atol=1e-9)


@needs_nf
@pytest.mark.slow
def test_tiny_experiment_prints_the_table(capsys) -> None:
    argv = sys.argv
    sys.argv = ["run.py", "--tiny"]
    try:
        runpy.run_path(str(REPO / "experiments" / "peers" / "run.py"), run_name="__main__")
    finally:
        sys.argv = argv
    out = capsys.readouterr().out
    assert "| estimator | c3 | b1 |" in out and "peer-nhits" in out and "peer-kalman-cv" in out
