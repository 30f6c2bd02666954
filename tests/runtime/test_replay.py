"""Replays: each sequence number is estimated from at most once; a genuine datagram after its tick is late,
a second copy a replay; replays of genuine datagrams the channel dropped are counted and leave the demo's
bookkeeping and exit status as they were."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
from tests.runtime.helpers import cover, random_stream

from tipcast.estimators.registry import make_estimator
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.network import resolve_condition, simulate_trace
from tipcast.runtime.demo import DemoConfig, invariants, loopback_session
from tipcast.runtime.packet import REASONS, encode
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.streaming import StreamingEstimator

KEY = b"replay-key-0123456789abcdef"


def _run(stream, events: dict[int, list[int]]) -> tuple[Receiver, np.ndarray]:
    """Before tick t, the datagrams of ``events[t]`` (sequence numbers, genuine frames) arrive."""
    fit_on = random_stream(T=200, loss=0.3, seed=1)  # a lossy stream to fit the velocity gain on
    est = cover(make_estimator("damped-velocity").fit([fit_on]), fit_on, stream)
    rx = Receiver(StreamingEstimator(est, capacity=256), key=KEY)
    frames = stream.trial.frames
    out = []
    for t in range(len(stream)):
        for seq in events.get(t, []):
            rx.handle_datagram(encode(seq, 0, frames[seq], KEY))
        out.append(rx.tick())
        rx.prepare()
    return rx, np.array(out)


def test_a_late_genuine_datagram_is_late_and_every_second_copy_a_replay() -> None:
    stream = random_stream(T=40, loss=0.0, seed=3)
    dropped = {10, 11, 12}  # the channel lost these
    base = {t: [t] for t in range(40) if t not in dropped}
    rx0, plain = _run(stream, base)
    assert rx0.stats.on_time == 37 and rx0.stats.late == 0
    # 10 replayed before its tick (its first copy: used, once), 11 after its tick (late), 12 twice after;
    # and copies of packets already used, before and after their ticks
    events = {t: list(v) for t, v in base.items()}
    events[5] = [4, 5, 4, 10]  # 4 already used; 5 twice before tick 5
    events[13] = [13, 11, 12, 12, 10]
    events[20] = [20, 5, 13]
    rx, est = _run(stream, events)
    s = rx.stats.as_dict()
    assert s["on_time"] == 38 and s["late"] == 2  # 10 used; 11 and 12 late
    assert s["rejected_by_kind"]["replayed"] == 6  # 4, 5, 12, 10, 5, 13: each second copy
    assert set(s["rejected_by_kind"]) == set(REASONS) and s["rejected"] == 6
    assert s["datagrams"] == s["on_time"] + s["late"] + s["rejected"]
    same = np.ones(40, bool)
    same[[11, 12]] = False  # the receive pattern: 10 came in time, 11 and 12 did not
    np.testing.assert_array_equal(est[same], stream.trial.psm_position[:40][same])
    assert np.array_equal(est[:10], plain[:10])  # the copies of used packets changed nothing


def test_replays_change_neither_the_identities_nor_the_exit_status_offline() -> None:
    """The bookkeeping of a run where every packet the channel dropped came as a replay, twice."""
    live = {"n_ticks": 10, "authenticated": True, "received": np.ones(10, bool),
            "surgeon": {"sent": 10},
            "network": {"dropped": 3, "delivered": 7, "undelivered_at_shutdown": 0, "garbage_sent": 0},
            "receiver": {"datagrams": 13, "on_time": 10, "late": 0, "rejected": 3, "kernel_drops": 0,
                         "sequence_gaps": 0, "rejected_by_reason": {"replayed": 3},
                         "implausible_by_reason": {}}}
    assert all(invariants(live).values()), invariants(live)
    # a replay that came before the network's own copy: that copy is the one counted as replayed
    live["receiver"]["datagrams"] = 14
    live["receiver"]["rejected"] = 4
    live["receiver"]["rejected_by_reason"] = {"replayed": 4}
    assert all(invariants(live).values()), invariants(live)


@pytest.mark.slow
def test_demo_with_the_dropped_genuine_datagrams_replayed_keeps_its_exit_status() -> None:
    cond, seconds = "c4", 3.0
    trial = split_by_user(load_or_synthesize(None, "Knot_Tying")).test[0]  # the demo's default trial
    n = int(round(seconds * 30))
    trace = simulate_trace(resolve_condition(cond), len(trial), 0, trial.name)
    dropped = [int(s) for s in np.flatnonzero(trace.lost[:n])]
    assert dropped
    threads: list[threading.Thread] = []

    def replay(address: tuple[str, int], _cfg: DemoConfig) -> None:
        def send() -> None:  # two copies of each dropped genuine datagram, before the run starts
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                for _ in range(2):
                    for seq in dropped:
                        sock.sendto(encode(seq, 0, trial.frames[seq], KEY), address)

        threads.append(threading.Thread(target=send))
        threads[-1].start()

    s = loopback_session(condition=cond, config=DemoConfig(seconds=seconds, key=KEY), on_listen=replay)
    for th in threads:
        th.join(timeout=10)
    p = s["packets"]
    assert s["all_counters_add_up"], s["counters_add_up"]
    assert not [f for f in s["failures"] if "deadline" not in f], s["failures"]  # a loaded machine may miss
    if p["kernel_drops"] == 0:
        assert p["replayed"] == len(dropped) and p["rejected_by_kind"]["replayed"] == len(dropped)
        assert p["foreign"] == 2 * len(dropped)
    a = s["arrays"]
    np.testing.assert_allclose(a["estimate"], a["offline_same_pattern"], rtol=0, atol=1e-12)
