"""``tipcast surgeon --ros-input``: a console's (or a PSM's) live pose from ROS 2 as the surgeon's packets.

One DDS reader of ``geometry_msgs/PoseStamped`` per arm (``rt/`` + the topic, ROS 2's default QoS, the
type declared once in ``messages``), read as raw XCDR1 bytes (``ddspy_take``) and decoded by
``poses.unpack_pose``: a malformed or implausible message is a counted drop, not an exception.

Sending: at the topic's own arrival (``rate_hz=None``: one packet per message of the first arm listed,
carrying the latest pose of every arm) or resampled at ``rate_hz`` (the latest poses every 1/rate s,
sample and hold). Nothing is sent before every listed arm has been heard. The channel of the study
(``--condition``) needs the trace's length in advance, so a live input goes through the real network only.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from cyclonedds._clayer import ddspy_take
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from tipcast.bridge.messages import PoseStamped
from tipcast.bridge.poses import PoseFrames
from tipcast.bridge.ros import ROS_DEFAULT_QOS, domain_id, topic_name
from tipcast.runtime.packet import MAX_SEQ, encode

NS = 1_000_000_000
ANY = SampleState.Any | ViewState.Any | InstanceState.Any
BATCH = 64  # samples taken per reader and wake-up


class RosPoseSource:
    """The readers of ``inputs`` [(side, topic)] on one participant; ``poll`` returns what arrived."""

    def __init__(self, inputs: list[tuple[str, str]], participant: DomainParticipant | None = None) -> None:
        self.inputs = inputs
        self.participant = participant or DomainParticipant(domain_id())
        dp, q = self.participant, ROS_DEFAULT_QOS
        self.waitset = WaitSet(dp)
        self.readers = []
        for side, name in inputs:
            reader = DataReader(dp, Topic(dp, topic_name(name), PoseStamped, qos=q), qos=q)
            self.waitset.attach(ReadCondition(reader, ANY))
            self.readers.append((side, reader))
        self.take_errors = 0

    def poll(self, timeout_s: float) -> list[tuple[str, bytes]]:
        """Wait up to ``timeout_s`` for samples; (side, XCDR1 bytes) of each, in reader order."""
        self.waitset.wait(max(0, round(timeout_s * NS)))
        out = []
        for side, reader in self.readers:
            got = ddspy_take(reader._ref, ANY, BATCH)
            if isinstance(got, int):  # a DDS error code: counted, the next wake-up tries again
                self.take_errors += 1
                continue
            out += [(side, data) for data, info in got if info.valid_data]
        return out

    def publishers(self) -> int:
        return min(len(r.get_matched_publications()) for _, r in self.readers)


def send_live(source: RosPoseSource, dest: tuple[str, int], key: bytes | None, rate_hz: float | None = None,
              seconds: float | None = None, first_seq: int = 0, stop: Callable[[], bool] = lambda: False,
              bind: tuple[str, int] = ("0.0.0.0", 0)) -> dict:
    """Send the live poses to ``dest`` (see the module docstring) until ``seconds`` or ``stop()``."""
    frames = PoseFrames([side for side, _ in source.inputs])
    lead = source.inputs[0][0]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(bind)
    start = time.monotonic_ns()
    end = None if seconds is None else start + round(seconds * NS)
    period = None if rate_hz is None else round(NS / rate_hz)
    seq, errors, next_due = first_seq, 0, None
    try:
        while not stop() and (end is None or time.monotonic_ns() < end) and seq < MAX_SEQ:
            now = time.monotonic_ns()
            wait = 0.05 if period is None or next_due is None else max(0.0, (next_due - now) / NS)
            arrived = source.poll(min(wait, 0.05))
            fresh = False
            for side, data in arrived:
                fresh |= frames.update(side, data, time.monotonic_ns()) and side == lead
            if not frames.ready:
                continue
            now = time.monotonic_ns()
            if period is None:
                due = fresh
            else:
                next_due = now if next_due is None else next_due
                due = now >= next_due
                if due:  # the next slot on the grid; slots already past are not made up
                    next_due += period * max(1, (now - next_due) // period + 1)
            if due:
                try:
                    sock.sendto(encode(seq, now, frames.frame(), key), dest)
                except OSError:  # the patient is not there yet (ICMP unreachable): counted
                    errors += 1
                seq += 1
    finally:
        sock.close()
    sent = seq - first_seq
    return {"sent": sent, "first_seq": first_seq, "last_seq": seq - 1, "send_errors": errors,
            "delivered": sent - errors, "dropped": 0, "condition": "none",
            "rate_hz": rate_hz or "arrival", "poses_accepted": frames.accepted,
            "poses_dropped": frames.dropped,
            "take_errors": source.take_errors, "topics": [f"{s}={t}" for s, t in source.inputs]}


__all__ = ["RosPoseSource", "send_live"]
