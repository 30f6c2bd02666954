"""Conditions in time (``c3@time``): the preset's burst and gap lengths read as durations at 30 Hz."""

import numpy as np
import pytest

from tipcast.network.channel import _simulate, resolve_condition
from tipcast.network.conditions import CONDITIONS
from tipcast.network.metrics import trace_statistics


def test_at_30_hz_a_condition_in_time_is_the_preset():
    cfg = resolve_condition("c3@time")
    assert cfg.key == "c3@time"  # the report's condition column says which reading was used
    m, ref = cfg.loss_at(1 / 30), CONDITIONS["c3"].model()
    assert (m.p_gap_to_burst, m.p_burst_to_gap, m.loss_in_gap, m.loss_in_burst) == pytest.approx(
        (ref.p_gap_to_burst, ref.p_burst_to_gap, ref.loss_in_gap, ref.loss_in_burst))


def test_at_300_hz_the_periods_hold_ten_times_the_packets_and_the_loss_rate_stays():
    m = resolve_condition("c5@time").loss_at(1 / 300)
    assert 1 / m.p_burst_to_gap == pytest.approx(10 * CONDITIONS["c5"].burst_length)
    assert 1 / m.p_gap_to_burst == pytest.approx(10 * CONDITIONS["c5"].gap_length)
    # a burst that loses every packet (b1): its outages last as long in seconds, many more packets (the
    # mean run is diluted by the gaps' single losses, 1 % of 10x as many packets)
    a, b = (trace_statistics(_simulate(resolve_condition(c), 300_000, np.random.default_rng(0), 1 / 300).lost)
            for c in ("b1", "b1@time"))
    assert b["mean_loss_run"] > 2 * a["mean_loss_run"]
    assert b["loss_rate"] == pytest.approx(a["loss_rate"], abs=0.03)


def test_durations_in_ms():
    cfg = resolve_condition("burstgap 0.5 0.85 200ms 200ms")
    ref = CONDITIONS["c3"]  # 6 packets of 1/30 s = 200 ms
    m = cfg.loss_at(1 / 100)
    assert 1 / m.p_burst_to_gap == pytest.approx(20) and 1 / m.p_gap_to_burst == pytest.approx(20)
    assert cfg.loss_rate == pytest.approx(ref.loss_rate)
    for bad in ("burstgap 0.5 0.85 200 200", "burstgap 0.5 0.85 1ms 200ms", "burstgap x 0.85 200ms 200ms"):
        with pytest.raises(ValueError, match="burstgap|30 Hz packet"):
            resolve_condition(bad)


def test_an_unknown_time_condition_names_the_suffix():
    with pytest.raises(ValueError, match="@time"):
        resolve_condition("c9@time")
