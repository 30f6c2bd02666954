"""The plausibility gate on the live receive path: implausible packets are dropped and counted by reason,
never handed to the estimator, live = offline; insane send times are ignored for the network features; a
receiver without a key must be asked for; the demo's invariants count the implausible packets."""

from __future__ import annotations

import numpy as np
import pytest

from tipcast.estimators import make_estimator
from tipcast.kinematics import Trial, split_by_user, synthetic_task
from tipcast.kinematics.schema import SCHEMA
from tipcast.network import transmit
from tipcast.network.stream import ReceivedStream
from tipcast.runtime.packet import REASONS, encode
from tipcast.runtime.receiver import SEND_TIME_WINDOW_S, Receiver
from tipcast.runtime.session import invariants
from tipcast.runtime.streaming import StreamingEstimator

KEY = b"gate-live-key-0123456789abcdef"
POS = SCHEMA.psm_position
NS = 1_000_000_000
TICK_NS = NS // 30

_SPLIT = split_by_user(synthetic_task(seed=1, n_users=8, trials_per_user=1))
TRAIN = [transmit(Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:300].copy()), "c3", 0)
         for t in _SPLIT.train]
TRIAL = Trial(name="E", task="t", user="E", frames=_SPLIT.test[0].frames[:150].copy())
STREAM = transmit(TRIAL, "c2", 4)


def _fitted(name: str = "damped-velocity"):
    return make_estimator(name).fit(TRAIN)


def _run(est, frames: np.ndarray, extra: dict[int, list[tuple[bytes, int]]] | None = None,
         send_ns: dict[int, int] | None = None) -> tuple[np.ndarray, Receiver, dict[str, np.ndarray]]:
    """Tick by tick: ``extra[t]`` datagrams (bytes, arrival_ns) before packet t; packet t carries
    ``frames[t]`` sent at its 30 Hz time (or ``send_ns[t]``) and arrives 5 ms later. Returns the
    estimates, the receiver and what the live loop records per tick (``received``, ``features``)."""
    r = Receiver(StreamingEstimator(est, capacity=64), key=KEY)
    out = np.empty((len(STREAM), 6))
    rec = {"received": np.zeros(len(STREAM), bool), "features": np.zeros((len(STREAM), 3))}
    for t in range(len(STREAM)):
        arrival = t * TICK_NS + 5_000_000
        for data, when in (extra or {}).get(t, []):
            r.handle_datagram(data, when)
        if STREAM.received[t]:
            sent = (send_ns or {}).get(t, t * TICK_NS)
            r.handle_datagram(encode(t, sent, frames[t], KEY), arrival)
        out[t] = r.tick()
        rec["received"][t], rec["features"][t] = r.streaming.last_received, r.last_features
    return out, r, rec


def _identity(r: Receiver) -> None:
    s = r.stats
    assert s.datagrams == s.on_time + s.late + s.n_rejected
    assert set(s.rejected) <= set(REASONS)
    assert s.rejected["implausible"] == sum(s.implausible.values())


def test_absurd_packets_are_dropped_on_arrival_and_the_genuine_copy_still_wins() -> None:
    est = _fitted()
    clean, _, _ = _run(est, TRIAL.frames)
    forged = {}
    rx = np.flatnonzero(STREAM.received)
    for i, t in enumerate(rx[5:25]):  # a correctly tagged absurd copy of packet t arrives first
        bad = TRIAL.frames[t].copy()
        kind = i % 3
        if kind == 0:
            bad[POS[0]] = 1e308  # beyond the physical bound
        elif kind == 1:
            bad[POS[4]] = est.gate_.high[4] + 1e-4  # just outside the workspace box
        else:
            bad[SCHEMA.psm_velocity[2]] = 50.0  # far beyond any training speed
        forged[int(t)] = [(encode(int(t), int(t) * TICK_NS, bad, KEY), int(t) * TICK_NS)]
    out, r, _ = _run(est, TRIAL.frames, forged)
    np.testing.assert_array_equal(out, clean)  # never handed to the estimator, the genuine copy used
    assert r.stats.on_time == int(STREAM.received.sum())
    assert r.stats.implausible == {"physical": 7, "box": 7, "speed": 6}
    assert r.stats.rejected["implausible"] == 20 and "replayed" not in r.stats.rejected
    _identity(r)


def test_a_jump_is_refused_at_its_tick_counted_and_live_equals_offline() -> None:
    est = _fitted()
    frames = TRIAL.frames.copy()
    rx = np.flatnonzero(STREAM.received)
    jumps = rx[[10, 40, 41, 70]]
    frames[jumps[:, None], POS] += 0.03  # in the box, but 3 cm within a frame or two: a step failure
    out, r, rec = _run(est, frames)
    # offline on the same (attacked) stream: the gate makes the same decisions, the estimates are equal
    attacked = ReceivedStream(trial=Trial(name="E", task="t", user="E", frames=frames),
                              received=STREAM.received, features=rec["features"])
    np.testing.assert_array_equal(out, est.estimate(attacked))
    assert est.gate_counts["step"] == r.stats.implausible["step"] > 0
    assert r.streaming.implausible == r.stats.implausible  # all of them refused at their tick
    assert r.stats.on_time == STREAM.received.sum() - r.stats.implausible["step"] == rec["received"].sum()
    _identity(r)
    # and on the receive mask the live loop had (what the demo compares against), gated again: the same
    same = ReceivedStream(trial=attacked.trial, received=rec["received"], features=rec["features"])
    np.testing.assert_array_equal(out, est.estimate(same))
    assert "step" not in est.gate_counts  # nothing left to refuse: the gate is idempotent
    # treated as lost: up to the first refused tick, the estimates are those without that packet at all
    without = ReceivedStream(trial=TRIAL, received=STREAM.received.copy(), features=rec["features"])
    without.received[jumps[0]] = False
    np.testing.assert_array_equal(out[: jumps[0] + 1], est.estimate(without)[: jumps[0] + 1])


def test_insane_send_times_are_ignored_for_the_network_features() -> None:
    est = _fitted()
    rx = np.flatnonzero(STREAM.received)
    corrupt = {int(rx[20]): -(2**63), int(rx[30]): 2**63 - 1, int(rx[40]): int(rx[40]) * TICK_NS - 2 * NS,
               int(rx[50]): int(rx[50]) * TICK_NS + int((SEND_TIME_WINDOW_S + 1) * NS)}
    _, clean, _ = _run(est, TRIAL.frames)
    _, r, rec = _run(est, TRIAL.frames, send_ns=corrupt)
    assert r.stats.insane_send_times == 4 and clean.stats.insane_send_times == 0
    assert r.stats.on_time == int(STREAM.received.sum())  # the packets themselves are used
    # latency stays the genuine 5 ms, jitter 0 (not ~2e9 s)
    np.testing.assert_allclose(rec["features"][rx[0]:, 1], 0.005, rtol=0, atol=1e-12)
    assert np.abs(rec["features"][:, 2]).max() < 1e-12


def test_a_receiver_without_a_key_must_be_asked_for() -> None:
    est = _fitted("hold-last")
    with pytest.raises(ValueError, match="insecure=True"):
        Receiver(StreamingEstimator(est))
    with pytest.raises(ValueError, match="contradict"):
        Receiver(StreamingEstimator(est), key=KEY, insecure=True)
    r = Receiver(StreamingEstimator(est), insecure=True)
    assert r.handle_datagram(encode(0, 0, TRIAL.frames[0])) == "on_time"


def test_the_demo_invariants_count_implausible_packets() -> None:
    """A tagged (genuine-sender) stream with absurd packets: every bookkeeping identity of the demo holds."""
    est = _fitted()
    frames = TRIAL.frames.copy()
    rx = np.flatnonzero(STREAM.received)
    frames[rx[5], 0] = 1e6  # refused on arrival
    frames[rx[60], POS] += 0.03  # refused at its tick
    _, r, rec = _run(est, frames)
    r.expect_up_to(len(STREAM) - 1)
    sent, delivered = len(STREAM), int(STREAM.received.sum())
    live = {"surgeon": {"sent": sent}, "network": {"dropped": sent - delivered, "delivered": delivered},
            "receiver": r.stats.as_dict(), "authenticated": True, "n_ticks": len(STREAM),
            "received": rec["received"]}
    checks = invariants(live)
    assert all(checks.values()), checks
    assert r.stats.implausible == {"physical": 1, "step": 1}
    assert any("implausible" in name for name in checks)
    # a delivered packet counted nowhere breaks them; without the implausible ones' count, so would these
    live["network"]["delivered"] = delivered + 1
    assert not all(invariants(live).values())
    live["network"]["delivered"] = delivered
    live["receiver"] = {**live["receiver"], "rejected_by_reason": {}, "implausible_by_reason": {}}
    assert not all(invariants(live).values())
