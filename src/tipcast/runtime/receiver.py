"""The patient side's receive path: datagram -> checks -> streaming estimator, with every drop counted.

``Receiver.handle_datagram`` is the whole per-datagram path of the live loop, socket-free so that tests
and the fuzzer drive it directly. The only ``try`` is around the parse-and-check step, which can fail only
with ``PacketError``: a bad datagram is counted under its reason and logged, any other exception is a bug
and surfaces.

Order of checks (each one before anything trusts the packet):
1. ``decode`` (structure, sequence number in 0 .. 2^63 - 1, tag when a key is set, finite payload);
2. ``too_early``: a sequence number more than ``capacity`` ticks ahead of the clock is refused *before*
   the replay window sees it: without a key, one forged far-future number would otherwise move the
   window and make every genuine packet ``too_old``;
3. ``implausible``: values the estimator's plausibility gate refuses on their own (beyond a physical bound,
   outside the workspace box, too fast; ``tipcast.estimators.gate``), also before the replay window, so an
   absurd copy cannot take a sequence number from the genuine packet;
4. the replay window (duplicates, too old);
5. the streaming buffer: on time (stored) or late (its tick has passed).

So each sequence number is estimated from at most once, whoever sends it: the first valid copy takes the
number (on time, or late when it comes after its tick: a genuine packet after its playout deadline is
``late``, never used), and every later copy — a network duplicate, or a genuine datagram replayed by
someone who captured it, even one the channel had dropped — is ``replayed`` (or ``too_old`` once the window
has moved past it). Each kind has its own counter (``ReceiverStats.as_dict()["rejected_by_kind"]``, every
reason of ``REASONS`` with its count, 0 included).
At its tick, the gate may still refuse a stored packet that jumps too far from the last accepted one
(``step``): it is then moved from ``on_time`` to ``rejected["implausible"]``; ``stats.implausible`` has
every implausible packet by the gate's reason, ``stats.clamped`` the estimates clipped to the box.

A send time is used for the network features (latency, jitter) only if it is sane: within
``SEND_TIME_WINDOW_S`` of the receiver's clock and within ``SEND_TIME_JITTER_S`` of where the sender's clock
(one packet per tick at ``StreamingEstimator.rate_hz``) puts that sequence number (from the last sane
packet). Otherwise the packet is still used, its send time is not (a send time of -2^63 once set the
jitter feature to ~2e9 s for hundreds of ticks).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.network.channel import loss_rate_window
from tipcast.network.stream import FEATURE_NAMES
from tipcast.runtime.packet import REASONS, Packet, PacketError, ReplayWindow, decode
from tipcast.runtime.streaming import LATE, STORED, StreamingEstimator

log = logging.getLogger(__name__)

#: A send time further than this (s) from the receiver's clock is not a latency: another clock, a corrupt or
#: a forged field. Loopback latencies are milliseconds, any real path's well under a second.
SEND_TIME_WINDOW_S = 5.0
#: Send times follow the sequence numbers at the ticks' rate; one further than this (s) from that schedule
#: (extended from the last sane packet) is not sender jitter (a scheduler hiccup is milliseconds).
SEND_TIME_JITTER_S = 1.0
_NS = 1_000_000_000


@dataclass
class ReceiverStats:
    """Counters of the receive path. ``datagrams == on_time + late + sum(rejected.values())`` always.

    Two counts of what never reached ``handle_datagram``: ``sequence_gaps`` (sequence numbers from the
    first tick up to the highest accepted one that were never used: lost in the channel *or* on this
    host, or refused as implausible) and ``kernel_drops`` (datagrams the kernel dropped because the socket
    buffer was full, any sender's; set by the socket layer where the OS reports it, None where it does not).
    """

    datagrams: int = 0
    on_time: int = 0  # valid, new, plausible, arrived before its tick: used
    late: int = 0  # valid and new but its tick had passed: not used
    rejected: Counter[str] = field(default_factory=Counter)  # reason -> count
    sequence_gaps: int = 0
    kernel_drops: int | None = None
    implausible: Counter[str] = field(default_factory=Counter)  # the gate's reason -> count (all in rejected)
    clamped: int = 0  # estimates the gate clipped to the workspace box
    insane_send_times: int = 0  # accepted packets whose send time was ignored for the network features

    @property
    def n_rejected(self) -> int:
        return sum(self.rejected.values())

    def as_dict(self) -> dict:
        return {"datagrams": self.datagrams, "on_time": self.on_time, "late": self.late,
                "rejected": self.n_rejected, "rejected_by_reason": dict(sorted(self.rejected.items())),
                "rejected_by_kind": {reason: self.rejected.get(reason, 0) for reason in REASONS},
                "sequence_gaps": self.sequence_gaps, "kernel_drops": self.kernel_drops,
                "implausible_by_reason": dict(sorted(self.implausible.items())), "clamped": self.clamped,
                "insane_send_times": self.insane_send_times}


class NetworkFeatureTracker:
    """The per-tick network features (``FEATURE_NAMES``), online, with ``network_features``'s definitions.

    ``tipcast.network.network_features`` computes them offline from a channel trace; this is the same
    recursion one tick at a time, from what a live receiver measures:
    - loss_rate: exponentially weighted mean of "packet t not there at tick t", weight (1 - 1/W)^age,
      normalised by the weights' sum (W = ``loss_rate_window(rate_hz)``: 1 s of packets, 30 at 30 Hz);
    - latency_s: one-way latency (arrival - send timestamp) of the newest packet used at its tick;
    - jitter_s: RFC 3550 interarrival jitter J += (|D| - J) / 16 over the packets used, in sequence order.
    Live latency needs sender and receiver on one time base (true on loopback: both use CLOCK_MONOTONIC).
    """

    def __init__(self, rate_hz: float = FRAME_RATE_HZ) -> None:
        self._alpha = 1.0 / loss_rate_window(rate_hz)
        self.reset()

    def reset(self) -> None:
        self._num = 0.0
        self._decay = 1.0  # (1 - alpha)^ticks, for the normaliser 1 - (1 - alpha)^(t + 1)
        self._latency_s = 0.0
        self._jitter_s = 0.0
        self._have_latency = False

    def on_tick(self, received: bool, latency_s: float = 0.0) -> np.ndarray:
        """This tick's features: ``received``: its packet was there; ``latency_s``: its latency (NaN: not
        known, the send time was not sane; latency and jitter then stay as they were)."""
        a = self._alpha
        self._num = a * (not received) + (1.0 - a) * self._num
        self._decay *= 1.0 - a
        if received and not math.isnan(latency_s):
            if self._have_latency:
                self._jitter_s += (abs(latency_s - self._latency_s) - self._jitter_s) / 16.0
            self._latency_s, self._have_latency = latency_s, True
        return np.array([self._num / (1.0 - self._decay), self._latency_s, self._jitter_s])



class Receiver:
    """Checks datagrams, feeds the valid ones to a ``StreamingEstimator``, counts the rest by reason.

    Without a ``key`` any process that can reach the socket can inject positions, so running without one
    must be asked for: ``insecure=True`` (right for offline tools fed by this process: tests, the latency
    benchmark; the live path passes ``DemoConfig.insecure``, i.e. ``tipcast demo --insecure``).
    """

    def __init__(self, streaming: StreamingEstimator, key: bytes | None = None,
                 replay_window: int | None = None, *, insecure: bool = False) -> None:
        if key is None and not insecure:
            raise ValueError("a Receiver without a key accepts forged packets from anyone who can reach it: "
                             "give key=... or ask for it with insecure=True")
        if key is not None and insecure:
            raise ValueError("a key and insecure=True contradict each other: give one")
        self.streaming = streaming
        self.key = key
        self.insecure = insecure
        # The window must cover the whole buffer, so a duplicate of any packet still buffered is caught.
        self.window = ReplayWindow(replay_window or streaming.capacity)
        self.features = NetworkFeatureTracker(streaming.rate_hz)
        self.stats = ReceiverStats()
        self._latency_s = np.zeros(streaming.capacity)  # per ring slot: latency of the buffered packet
        #: latency (s) of the last valid datagram handled (for the demo's latency percentiles)
        self.last_latency_s = 0.0
        self.last_features = np.zeros(len(FEATURE_NAMES))  # what the last tick handed the estimator
        self._send_ref: tuple[int, int] | None = None  # (seq, send_time_ns) of the last sane send time

    def handle_datagram(self, data: bytes, arrival_ns: int = 0) -> str:
        """Process one datagram; return "on_time", "late" or the rejection reason."""
        try:
            packet = decode(data, self.key)
        except PacketError as exc:
            self.stats.datagrams += 1
            self.stats.rejected[exc.reason] += 1
            log.debug("dropped datagram (%d bytes): %s", len(data), exc)
            return exc.reason
        return self.handle_packet(packet, arrival_ns, len(data))

    def handle_packet(self, packet: Packet, arrival_ns: int = 0, size: int = 0) -> str:
        """Process one decoded packet (``handle_datagram`` after ``decode``, or a transport that decodes
        its own messages): the same checks, counters and outcome."""
        self.stats.datagrams += 1
        try:
            if packet.seq >= self.streaming.tick_index + self.streaming.capacity:
                raise PacketError("too_early", f"seq {packet.seq} at tick {self.streaming.tick_index}")
            reason = self.streaming.estimator.implausible(packet.values)
            if reason is not None:
                self.stats.implausible[reason] += 1
                raise PacketError("implausible", f"seq {packet.seq}: {reason}")
            self.window.accept(packet.seq)
        except PacketError as exc:
            self.stats.rejected[exc.reason] += 1
            log.debug("dropped packet (%d bytes): %s", size, exc)
            return exc.reason
        self.last_latency_s = self._latency(packet.seq, packet.send_time_ns, arrival_ns)
        outcome = self.streaming.offer(packet.seq, packet.values)
        # The window already refused duplicates and too-early numbers, so only STORED or LATE can remain.
        assert outcome in (STORED, LATE), outcome
        if outcome == STORED:
            self._latency_s[packet.seq % self.streaming.capacity] = self.last_latency_s
            self.stats.on_time += 1
        else:
            self.stats.late += 1
        self._update_gaps()
        return "on_time" if outcome == STORED else "late"

    def _latency(self, seq: int, send_ns: int, arrival_ns: int) -> float:
        """The packet's latency (s), or NaN if its send time is not sane (see the module docstring)."""
        latency_ns = arrival_ns - send_ns  # Python ints: no overflow whatever the wire says
        sane = abs(latency_ns) <= SEND_TIME_WINDOW_S * _NS
        if sane and self._send_ref is not None:
            ref_seq, ref_ns = self._send_ref
            expected = ref_ns + (seq - ref_seq) * _NS / self.streaming.rate_hz  # one packet per tick
            sane = abs(send_ns - expected) <= SEND_TIME_JITTER_S * _NS
        if not sane:
            self.stats.insane_send_times += 1
            return math.nan
        if self._send_ref is None or seq > self._send_ref[0]:
            self._send_ref = (seq, send_ns)
        return latency_ns * 1e-9

    def _update_gaps(self, last: int | None = None) -> None:
        # Each accepted number is unique (the replay window), so the never-accepted ones up to ``last`` are
        # a subtraction; numbers below the first tick are never expected.
        first = self.streaming.first_tick
        last = self.window.highest if last is None else max(last, self.window.highest)
        self.stats.sequence_gaps = max(0, last + 1 - first - (self.stats.on_time + self.stats.late))

    def expect_up_to(self, last_seq: int) -> None:
        """The sender says it sent every number up to ``last_seq``: count the ones never accepted as gaps
        (the trailing ones too, which the highest accepted number alone cannot reveal)."""
        self._update_gaps(last_seq)

    def tick(self, features: np.ndarray | None = None) -> np.ndarray:
        """Emit the estimate of the current tick. ``features`` overrides the live tracker (offline parity)."""
        t = self.streaming.tick_index
        has = self.streaming.has(t)
        live = self.features.on_tick(has, float(self._latency_s[t % self.streaming.capacity]) if has else 0.0)
        self.last_features = live if features is None else features
        estimate = self.streaming.tick(self.last_features)
        reason = self.streaming.last_rejected
        if reason is not None:  # stored on time, refused at its tick (a jump from the last accepted packet)
            self.stats.on_time -= 1
            self.stats.rejected["implausible"] += 1
            self.stats.implausible[reason] += 1
            self._update_gaps()
        self.stats.clamped = self.streaming.clamped
        return estimate

    def prepare(self) -> None:
        """After the tick's estimate was used, before the next tick: the estimator's precompute step."""
        self.streaming.prepare()


__all__ = ["SEND_TIME_JITTER_S", "SEND_TIME_WINDOW_S", "NetworkFeatureTracker", "Receiver", "ReceiverStats"]
