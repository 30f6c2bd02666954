"""The streaming estimator equals the offline ``estimate`` of the same estimator on the same stream.

Packets are delivered in a shuffled arrival order (reordering), with duplicates, and with the lost
packets arriving too late: the streaming path must see exactly ``stream.received``.
"""

from __future__ import annotations

import numpy as np
import pytest
from tests.runtime.helpers import cover, random_stream

from tipcast.estimators.registry import ESTIMATORS, make_estimator
from tipcast.network.stream import ReceivedStream
from tipcast.runtime.packet import encode
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.streaming import DUPLICATE, LATE, STORED, TOO_EARLY, StreamingEstimator


def arrival_schedule(stream: ReceivedStream, rng: np.random.Generator) -> list[tuple[float, int]]:
    """(arrival time in ticks, seq): received packets before their tick, lost ones after, duplicates."""
    events = []
    for s in range(len(stream)):
        if stream.received[s]:
            first = s - rng.uniform(0.0, 6.0)  # up to 6 ticks early: heavy reordering between packets
            events.append((first, s))
            if rng.random() < 0.3:  # a duplicate, any time later (possibly after the tick)
                events.append((first + rng.uniform(0.0, 10.0), s))
        elif rng.random() < 0.5:  # "lost" in the offline sense = not there by tick s; it may still come late
            events.append((s + rng.uniform(0.01, 5.0), s))
    events.sort()
    return events


def run_streaming(estimator, stream: ReceivedStream, seed: int = 0, prepare: bool = False
                  ) -> tuple[np.ndarray, Receiver]:
    """The live loop on a shuffled schedule; ``prepare``: call ``Receiver.prepare`` after every tick."""
    rng = np.random.default_rng(seed)
    events = arrival_schedule(stream, rng)
    receiver = Receiver(StreamingEstimator(estimator, capacity=64), insecure=True)
    out = np.empty((len(stream), 6))
    i = 0
    for t in range(len(stream)):
        while i < len(events) and events[i][0] <= t:  # everything that arrived by tick t's deadline
            s = events[i][1]
            receiver.handle_datagram(encode(s, 0, stream.trial.frames[s]))
            i += 1
        out[t] = receiver.tick(stream.features[t])
        if prepare:
            receiver.prepare()
    return out, receiver


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_streaming_equals_offline_for_every_classical_estimator(name: str) -> None:
    train = [random_stream(seed=s) for s in (1, 2, 3)]
    stream = random_stream(T=400, seed=10)
    estimator = cover(make_estimator(name).fit(train), *train, stream)
    offline = estimator.estimate(stream)
    online, receiver = run_streaming(estimator, stream)
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-6)
    # prepare (the base class's no-op) changes nothing
    np.testing.assert_array_equal(run_streaming(estimator, stream, prepare=True)[0], online)
    # the streaming path saw exactly the offline receive mask; the rest was counted, not used
    assert receiver.stats.on_time == int(stream.received.sum())
    assert receiver.stats.late > 0 and receiver.stats.rejected["replayed"] > 0
    s = receiver.stats
    assert s.datagrams == s.on_time + s.late + s.n_rejected


def test_offer_outcomes_and_bounded_buffer() -> None:
    train = random_stream(seed=1)
    est = make_estimator("hold-last").fit([train])
    s = StreamingEstimator(est, capacity=4)
    frame = train.trial.frames[0]  # plausible (the gate would refuse e.g. np.ones(76): 1 m off the workspace)
    assert s.offer(0, frame) == STORED
    assert s.offer(0, frame) == DUPLICATE
    assert s.offer(4, frame) == TOO_EARLY  # would need tick 0's slot
    assert s.offer(3, frame) == STORED
    s.tick()
    assert s.last_received
    assert s.offer(0, frame) == LATE
    assert s.offer(4, frame) == STORED  # tick 0's slot is free now
    s.tick()
    assert not s.last_received  # packet 1 never came
    assert s._frames.shape == (4, 76)  # no growth


def test_estimator_may_keep_the_frame_it_was_given() -> None:
    """The ring slot is reused; the frame handed to ``step`` must not change under the estimator's feet."""
    from tipcast.kinematics.schema import SCHEMA

    train = random_stream(seed=1)
    s = StreamingEstimator(make_estimator("hold-last").fit([train]), capacity=2)
    a, b = train.trial.frames[0].copy(), train.trial.frames[2].copy()  # plausible: the gate keeps them
    s.offer(0, a)
    np.testing.assert_array_equal(s.tick(), a[SCHEMA.psm_position])
    s.offer(2, b)  # reuses slot 0, which held packet 0
    np.testing.assert_array_equal(s.tick(), a[SCHEMA.psm_position])  # tick 1 lost: still packet 0's position
    np.testing.assert_array_equal(s.tick(), b[SCHEMA.psm_position])


def test_live_features_and_estimates_equal_offline_on_a_timed_channel() -> None:
    """Real timing: packets arrive at send + delay (reordered by jitter), ticks fire at t/30 + deadline.

    The receiver measures the features itself (no offline features passed in); they and the estimates must
    equal ``network_features`` / ``estimate`` of the same channel trace.
    """
    from tipcast.network import network_features, simulate_trace

    base = random_stream(T=300, seed=11)
    condition = "loss gemodel 5% 40% 90% 5% delay 60ms 30ms deadline 70ms"
    trace = simulate_trace(condition, len(base), seed=3, name=base.trial.name)
    assert trace.late.sum() > 10 and trace.lost.sum() > 10  # both ways of missing a tick occur
    stream = ReceivedStream(trial=base.trial, received=trace.received, features=network_features(trace))
    train = random_stream(seed=1)
    estimator = cover(make_estimator("kalman-cv").fit([train]), train, stream)
    offline = estimator.estimate(stream)

    ns = 1_000_000_000
    arrivals = sorted((int(round(trace.arrival_s[s] * ns)), s) for s in np.flatnonzero(~trace.lost))
    receiver = Receiver(StreamingEstimator(estimator, capacity=64), insecure=True)
    online, feats, i = np.empty_like(offline), np.empty_like(stream.features), 0
    for t in range(len(stream)):
        tick_ns = int(round((t / 30 + trace.deadline_s) * ns))
        while i < len(arrivals) and arrivals[i][0] <= tick_ns:
            arrival, s = arrivals[i]
            sent = int(round(trace.send_s[s] * ns))
            receiver.handle_datagram(encode(s, sent, base.trial.frames[s]), arrival)
            i += 1
        online[t] = receiver.tick()
        feats[t] = receiver.last_features
    np.testing.assert_allclose(feats, stream.features, rtol=0, atol=1e-9)
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-6)
    for _arrival, s in arrivals[i:]:  # stragglers after the last tick
        receiver.handle_datagram(encode(s, 0, base.trial.frames[s]))
    assert receiver.stats.late == int(trace.late.sum())
