"""transmit, traces, delay/deadline, causal features, RFC 3611 and RFC 3550 estimators."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tipcast.kinematics.trial import Trial
from tipcast.network import (
    CONDITIONS,
    FEATURE_NAMES,
    ChannelConfig,
    DelayConfig,
    network_features,
    resolve_condition,
    simulate_trace,
    transmit,
)
from tipcast.network.loss import BernoulliLoss
from tipcast.network.metrics import rfc3550_jitter, rfc3611_burst_gap, run_lengths, trace_statistics


def _trial(name: str = "Knot_Tying_B001", n: int = 600) -> Trial:
    rng = np.random.default_rng(0)
    return Trial(name=name, task="Knot_Tying", user="B", frames=rng.normal(size=(n, 76)))


@pytest.mark.parametrize("cid", list(CONDITIONS))
def test_transmit_presets(cid):
    s = transmit(_trial(), cid, seed=0)
    assert s.received.dtype == bool and s.features.shape == (600, len(FEATURE_NAMES))
    assert s.condition == cid and s.seed == 0
    # presets are loss-only: latency and jitter columns are zero
    assert (s.features[:, 1:] == 0).all()
    assert (s.observed[~s.received] == 0).all()


def test_traces_are_reproducible_and_distinct():
    a, b = transmit(_trial(), "c3", 1), transmit(_trial(), "c3", 1)
    assert (a.received == b.received).all() and (a.features == b.features).all()
    assert not (transmit(_trial(), "c3", 2).received == a.received).all()
    assert not (transmit(_trial("Knot_Tying_B002"), "c3", 1).received == a.received).all()
    assert not (transmit(_trial(), "c4", 1).received == a.received).all()
    # transmit uses exactly simulate_trace(condition, len(trial), seed, trial.name)
    tr = simulate_trace("c3", 600, 1, name="Knot_Tying_B001")
    assert (tr.received == a.received).all()


def test_adding_delay_keeps_the_loss_pattern():
    lossy = simulate_trace("loss state 5% 30% 10% 20% 1%", 2000, 3)
    text = "loss state 5% 30% 10% 20% 1%"
    cfg = ChannelConfig(loss=resolve_condition(text).loss, delay=DelayConfig(0.05, 0.01), name=text)
    delayed = simulate_trace(cfg, 2000, 3)
    assert (lossy.lost == delayed.lost).all()


def test_deadline_makes_late_packets_lost_and_reordering_is_by_sequence():
    cfg = ChannelConfig(delay=DelayConfig(0.05, 0.04), deadline_s=0.06, name="late")
    tr = simulate_trace(cfg, 20_000, 0)
    late = tr.delay_s > 0.06
    assert (tr.received == ~late).all() and tr.late.sum() == late.sum()
    # uniform on [10, 90) ms: 3/8 of the packets are later than 60 ms
    assert late.mean() == pytest.approx(3 / 8, abs=0.02)
    # packets overtake each other (40 ms jitter > 33 ms spacing), yet `received` is indexed by sequence
    assert (np.diff(np.argsort(tr.arrival_s)) < 0).any()


def test_delay_distributions():
    rng = np.random.default_rng(0)
    u = DelayConfig(0.05, 0.01).sample(200_000, rng)
    assert u.min() >= 0.04 and u.max() < 0.06 and u.std() == pytest.approx(0.01 / np.sqrt(3), rel=0.02)
    g = DelayConfig(0.05, 0.01, distribution="normal").sample(200_000, rng)
    assert g.mean() == pytest.approx(0.05, abs=2e-4) and g.std() == pytest.approx(0.01, rel=0.03)
    c = DelayConfig(0.05, 0.01, correlation=0.9).sample(50_000, rng)
    assert np.corrcoef(c[:-1], c[1:])[0, 1] > 0.8
    assert (DelayConfig(0.005, 0.02, distribution="normal").sample(10_000, rng) >= 0).all()


def test_features_are_causal():
    """Changing anything about packets after t (fate, arrival) leaves features at ticks <= t unchanged."""
    cfg = ChannelConfig(loss=BernoulliLoss(0.2), delay=DelayConfig(0.05, 0.02), deadline_s=0.065, name="f")
    tr = simulate_trace(cfg, 500, 0)
    f0 = network_features(tr)
    rng = np.random.default_rng(1)
    for t in (0, 17, 250, 498):
        arrival = tr.arrival_s.copy()
        arrival[t + 1:] += rng.uniform(-0.02, 0.05, 500 - t - 1)
        received = tr.received.copy()
        received[t + 1:] = rng.random(500 - t - 1) < 0.5
        f1 = network_features(dataclasses.replace(tr, arrival_s=arrival, received=received))
        assert np.array_equal(f0[: t + 1], f1[: t + 1]), t
        assert not np.array_equal(f0[t + 1:], f1[t + 1:])


def test_feature_values():
    cfg = ChannelConfig(delay=DelayConfig(0.05, 0.0), name="const")
    f = network_features(simulate_trace(cfg, 100, 0))
    assert np.allclose(f[:, 0], 0) and np.allclose(f[:, 1], 0.05) and np.allclose(f[:, 2], 0)
    tr = simulate_trace("loss 50%", 5000, 0)
    f = network_features(tr)
    assert f[0, 0] == float(~tr.received[0])  # the running rate starts as a plain mean
    assert f[:, 0].mean() == pytest.approx(0.5, abs=0.03) and f[:, 0].min() >= 0 and f[:, 0].max() <= 1


def test_loss_rate_time_constant_is_one_second_at_any_rate():
    """The running loss rate forgets over 1 s: 30 packets at 30 Hz (as always), 250 at 250 Hz; a step from
    no loss to all lost reaches 1 − 1/e after 1 s at both rates; the live tracker agrees."""
    from tipcast.network.channel import loss_rate_window
    from tipcast.runtime.receiver import NetworkFeatureTracker

    assert loss_rate_window(30.0) == 30 and loss_rate_window(250.0) == 250
    for rate in (30.0, 250.0):
        n = int(20 * rate)
        tr = simulate_trace(ChannelConfig(name="none"), n, 0)
        tr = dataclasses.replace(tr, received=np.arange(n) < 10 * rate)  # 10 s received, then all lost
        f = network_features(tr, rate)[:, 0]
        assert f[int(11 * rate) - 1] == pytest.approx(1 - np.exp(-1), abs=0.01)
        live = NetworkFeatureTracker(rate)
        np.testing.assert_allclose([live.on_tick(bool(r))[0] for r in tr.received], f, rtol=1e-12, atol=1e-15)


def test_rfc3550_jitter_known_case():
    """Transit times alternating 10 ms / 30 ms: |D| = 20 ms each step, J -> 20 ms, J_1 = 20/16 ms."""
    send = np.arange(200) / 30
    transit = np.where(np.arange(200) % 2 == 0, 0.010, 0.030)
    J = rfc3550_jitter(send, send + transit)
    assert J[0] == 0 and J[1] == pytest.approx(0.020 / 16)
    assert J[2] == pytest.approx(0.020 / 16 + (0.020 - 0.020 / 16) / 16)
    assert J[-1] == pytest.approx(0.020, rel=1e-4)
    # constant transit: no jitter; lost packets (nan) are skipped
    arr = send + 0.05
    arr[::3] = np.nan
    assert np.allclose(rfc3550_jitter(send, arr), 0)
    # the feature column uses the same recurrence
    cfg = ChannelConfig(delay=DelayConfig(0.05, 0.01), name="j")
    tr = simulate_trace(cfg, 300, 0)
    assert network_features(tr)[-1, 2] == pytest.approx(rfc3550_jitter(tr.send_s, tr.arrival_s)[-1])


def _rfc3611_reference(lost, gmin=16):
    """RFC 3611 Appendix A.2, one packet at a time (the reference the vectorised version must match)."""
    c = dict.fromkeys(("c11", "c13", "c14", "c22", "c23", "c33"), 0)
    pkt = lost_n = 0
    for x in lost:
        if not x:
            pkt += 1
            continue
        if pkt >= gmin:
            if lost_n == 1:
                c["c14"] += 1
            else:
                c["c13"] += 1
            lost_n = 1
            c["c11"] += pkt
        else:
            lost_n += 1
            if pkt == 0:
                c["c33"] += 1
            else:
                c["c23"] += 1
                c["c22"] += pkt - 1
        pkt = 0
    return c


@pytest.mark.parametrize("condition", ["c1", "c6", "b2", "loss random 3%", "loss state 5% 30% 10% 20% 1%"])
def test_rfc3611_counts_match_the_reference_algorithm(condition):
    lost = simulate_trace(condition, 20_000, 0).lost
    assert rfc3611_burst_gap(lost).counts == _rfc3611_reference(lost)


def test_rfc3611_on_a_clean_burst_gap_trace():
    """Gaps of 100 received packets with one isolated loss in the middle; bursts of 10 packets, 6 lost."""
    gap = [0] * 50 + [1] + [0] * 49
    burst = [1, 1, 0, 1, 1, 0, 1, 0, 0, 1]
    lost = np.array((gap + burst) * 50 + gap, dtype=bool)
    m = rfc3611_burst_gap(lost)
    assert m.burst_density == pytest.approx(0.6, abs=0.01)
    assert m.gap_density == pytest.approx(1 / 100, rel=0.05)
    assert m.burst_duration_packets == pytest.approx(10, rel=0.05)
    assert m.gap_duration_packets == pytest.approx(100, rel=0.05)
    assert m.burst_duration_ms == pytest.approx(m.burst_duration_packets * 1000 / 30)


def test_trace_statistics_and_runs():
    lost = np.array([0, 1, 1, 0, 0, 0, 1, 0, 1, 1, 1], dtype=bool)
    loss_runs, recv_runs = run_lengths(lost)
    assert loss_runs.tolist() == [2, 1, 3] and recv_runs.tolist() == [1, 3, 1]
    s = trace_statistics(lost)
    assert s["loss_rate"] == pytest.approx(6 / 11)
    assert s["p_loss_after_loss"] == pytest.approx(3 / 5)  # after the 5 losses that have a successor
    assert s["p_loss_after_received"] == pytest.approx(3 / 5)
