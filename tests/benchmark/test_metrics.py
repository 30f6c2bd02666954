"""The protocol's metrics on hand-computed numbers and against scikit-learn (independent oracles)."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import r2_score

from tipcast.kinematics.schema import TARGET_NAMES
from tipcast.protocol.metrics import GAP_BINS, compute_metrics, gap_bin_ms, gap_bins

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


def test_r2_and_accuracy_on_a_hand_computed_case():
    # tick 0 received (exact), ticks 1..4 lost. Axis i: truth (i+1)·[0, 2, 4, 6], error [1, −1, 1, −1].
    # On the lost steps: mean 3(i+1), SST = 20(i+1)², SSE = 4, so R² = 1 − 1/(5(i+1)²); population std
    # √5·(i+1) and RMSE 1, so accuracy = 100·(1 − 1/(√5·(i+1))). Axis 0: R² = 0.8, accuracy = 55.2786 %.
    scale = np.arange(1, 7)
    truth = np.vstack([np.full(6, 9.0), np.outer([0.0, 2, 4, 6], scale)])
    est = truth + np.array([0.0, 1, -1, 1, -1])[:, None]
    m = compute_metrics(truth, est, np.array([1, 0, 0, 0, 0], bool), MEAN, np.ones(6))
    r2, acc = list(m["r2_axis"].values()), list(m["accuracy_axis"].values())
    assert r2[0] == pytest.approx(0.8, rel=1e-12) and acc[0] == pytest.approx(55.278640450004206, rel=1e-12)
    for i in range(6):
        assert r2[i] == pytest.approx(1 - 1 / (5 * (i + 1) ** 2), rel=1e-12)
        assert acc[i] == pytest.approx(100 * (1 - 1 / (5**0.5 * (i + 1))), rel=1e-12)
    # on all scored steps (tick 0 too, error 0): axis 0 is 9, 0, 2, 4, 6 (mean 4.2, SST 48.8), SSE 4
    first = TARGET_NAMES[0]
    assert m["r2_axis_all"][first] == pytest.approx(1 - 4 / 48.8, rel=1e-12)
    assert m["accuracy_axis_all"][first] == pytest.approx(100 * (1 - (4 / 5) ** 0.5 / (48.8 / 5) ** 0.5))


def test_r2_and_accuracy_per_axis_agree_with_scikit_learn():
    rng = np.random.default_rng(1)
    T = 500
    truth = rng.normal(0.05, 1e-2, (T, 6))
    est = truth + rng.normal(0, 1e-3, (T, 6)) * np.arange(1, 7)
    rec = rng.random(T) < 0.6
    rec[0] = True
    m = compute_metrics(truth, est, rec, MEAN, STD)
    lost = ~rec
    r2 = r2_score(truth[lost], est[lost], multioutput="raw_values")
    # accuracy = 100·(1 − RMSE/STD) = 100·(1 − √(1 − R²)), since R² = 1 − MSE/VAR on the same steps
    accuracy = 100 * (1 - np.sqrt(1 - r2))
    for i, name in enumerate(TARGET_NAMES):
        assert m["r2_axis"][name] == pytest.approx(r2[i], rel=1e-10)
        assert m["accuracy_axis"][name] == pytest.approx(accuracy[i], rel=1e-10)
    r2_all = r2_score(truth, est, multioutput="raw_values")  # all scored steps: tick 0 is received
    assert list(m["r2_axis_all"].values()) == pytest.approx(r2_all, rel=1e-10)
    assert m["accuracy_axis"]["psm_left_x"] > m["accuracy_axis"]["psm_right_z"]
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


def test_gap_bins_in_seconds_are_the_jigsaws_bins_at_30_hz_and_scaled_at_250():
    old = (("1", 1, 1), ("2", 2, 2), ("3", 3, 3), ("4", 4, 4), ("5", 5, 5), ("6-7", 6, 7), ("8-10", 8, 10),
           ("11-15", 11, 15), ("16-20", 16, 20), ("21-30", 21, 30), ("31+", 31, np.iinfo(np.int64).max))
    assert gap_bins(30.0) == GAP_BINS == old
    fast = gap_bins(250.0)
    assert [b[0] for b in fast] == [b[0] for b in old]  # the same bins (names), in ticks of 4 ms
    assert [hi for _, _, hi in fast[:-1]] == [round(hi * 250 / 30) for _, _, hi in old[:-1]]
    assert fast[-1][1] == 251
    assert all(lo == prev[2] + 1 for prev, (_, lo, _) in zip(fast, fast[1:], strict=False))
    assert gap_bin_ms(250.0)[-1] == "> 1000 ms" and gap_bin_ms(30.0)[0] == "≤33 ms"
    assert [lo for _, lo, _ in gap_bins(10.0)] == list(range(1, 12))  # below 30 Hz: one tick at least
    # a 1 s burst at 250 Hz is scored in the bins a 1 s burst at 30 Hz is, not all in the open one
    rec = np.ones(400, bool)
    rec[100:350] = False
    y = np.zeros((400, 6))
    m = compute_metrics(y, y + 1e-3, rec, np.zeros(6), np.ones(6), rate_hz=250.0)
    assert m["rmse_by_gap"]["31+"]["steps"] == 0 and m["rmse_by_gap"]["21-30"]["steps"] == 250 - 167
