"""The protocol's metrics on hand-made numbers."""

from __future__ import annotations

import numpy as np
import pytest

from tipcast.kinematics.schema import TARGET_NAMES
from tipcast.protocol.metrics import GAP_BINS, compute_metrics

MEAN, STD = np.zeros(6), np.full(6, 2e-3)


def test_rmse_on_lost_and_all_steps_in_mm_and_unscored_prefix():
    truth = np.zeros((6, 6))
    est = np.zeros((6, 6))
    received = np.array([0, 1, 0, 0, 1, 0], bool)
    est[0] = 1.0  # before the first packet: huge error, must not count
    est[2] = 1e-3  # lost, k=1
    est[3] = 2e-3  # lost, k=2
    est[5] = 3e-3  # lost, k=1
    m = compute_metrics(truth, est, received, MEAN, STD)
    assert m["lost_steps"] == 3 and m["scored_steps"] == 5 and m["steps"] == 6
    assert m["rmse_lost_mm"] == pytest.approx(np.sqrt((1 + 4 + 9) / 3))
    assert m["rmse_all_mm"] == pytest.approx(np.sqrt((1 + 4 + 9) / 5))
    assert m["loss_rate"] == pytest.approx(4 / 6)
    assert m["rmse_by_gap"]["1"] == {"rmse_mm": pytest.approx(np.sqrt(5)), "steps": 2}
    assert m["rmse_by_gap"]["2"] == {"rmse_mm": pytest.approx(2.0), "steps": 1}
    assert m["rmse_by_gap"]["31+"]["steps"] == 0 and np.isnan(m["rmse_by_gap"]["31+"]["rmse_mm"])
    # standardised: errors divided by the training std (2 mm)
    assert m["z_rmse"] == pytest.approx(m["rmse_lost_mm"] / 2.0)
    assert m["z_mse"] == pytest.approx((m["rmse_lost_mm"] / 2.0) ** 2)
    assert m["z_mae"] == pytest.approx((0.5 + 1 + 1.5) / 3)


def test_pooling_is_over_steps_not_a_mean_of_per_stream_numbers():
    rng = np.random.default_rng(0)
    streams = []
    for T in (20, 200):
        truth = rng.normal(0, 1e-2, (T, 6))
        rec = rng.random(T) < 0.5
        rec[0] = True
        streams.append((truth, truth + rng.normal(0, 1e-3 * T / 20, (T, 6)), rec))
    pooled = compute_metrics(*[list(x) for x in zip(*streams, strict=True)], MEAN, STD)
    concat = compute_metrics(*[np.concatenate(x) for x in zip(*streams, strict=True)], MEAN, STD)
    # concatenating is the same pooling here because both streams start with a received packet
    assert pooled["rmse_lost_mm"] == pytest.approx(concat["rmse_lost_mm"])
    per = [compute_metrics(*s, MEAN, STD)["rmse_lost_mm"] for s in streams]
    assert pooled["rmse_lost_mm"] != pytest.approx(np.mean(per), rel=0.05)
    # gaps are counted within a stream: a stream starting lost does not continue the previous one's gap
    t2, e2, r2 = streams[1]
    r2 = r2.copy()
    r2[0] = False
    m = compute_metrics([streams[0][0], t2], [streams[0][1], e2], [streams[0][2], r2], MEAN, STD)
    assert m["scored_steps"] < pooled["scored_steps"]


def test_r2_and_accuracy_per_axis_on_lost_steps():
    rng = np.random.default_rng(1)
    T = 500
    truth = rng.normal(0.05, 1e-2, (T, 6))
    est = truth + rng.normal(0, 1e-3, (T, 6)) * np.arange(1, 7)
    rec = rng.random(T) < 0.6
    rec[0] = True
    m = compute_metrics(truth, est, rec, MEAN, STD)
    lost = ~rec
    for i, name in enumerate(TARGET_NAMES):
        y, e = truth[lost, i], est[lost, i]
        rmse = np.sqrt(((e - y) ** 2).mean())
        assert m["accuracy_axis"][name] == pytest.approx(100 * (1 - rmse / y.std()))
        assert m["r2_axis"][name] == pytest.approx(1 - ((e - y) ** 2).sum() / ((y - y.mean()) ** 2).sum())
    assert m["accuracy_axis"]["psm_left_x"] > m["accuracy_axis"]["psm_right_z"]
    assert set(m["r2_axis_all"]) == set(TARGET_NAMES)
    assert m["metric_steps"] == "lost"


def test_perfect_estimate_and_bins_cover_every_gap():
    rec = np.zeros(100, bool)
    rec[0] = True
    truth = np.random.default_rng(2).normal(0, 1e-2, (100, 6))
    m = compute_metrics(truth, truth, rec, MEAN, STD)
    assert m["rmse_lost_mm"] == 0.0 and all(v == 100.0 for v in m["accuracy_axis"].values())
    assert sum(b["steps"] for b in m["rmse_by_gap"].values()) == m["lost_steps"] == 99
    labels = ["1", "2", "3", "4", "5", "6-7", "8-10", "11-15", "16-20", "21-30", "31+"]
    assert [b[0] for b in GAP_BINS] == labels


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="stream 0"):
        compute_metrics(np.zeros((5, 6)), np.zeros((5, 3)), np.ones(5, bool), MEAN, STD)
    with pytest.raises(ValueError, match="pair up"):
        compute_metrics([np.zeros((5, 6))] * 2, [np.zeros((5, 6))], [np.ones(5, bool)], MEAN, STD)
    with pytest.raises(ValueError, match="train_std"):
        compute_metrics(np.zeros((5, 6)), np.zeros((5, 6)), np.ones(5, bool), MEAN, np.zeros(6))
