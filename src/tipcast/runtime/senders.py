"""The demo's two sender processes: the surgeon (one packet per tick) and the network (the channel trace).

Both run in ``spawn``ed children of ``runtime.loopback``; they get their sockets, the frames / trace, the
shared key and the start signal as arguments, and put one report dict on the results queue.
"""

from __future__ import annotations

import heapq
import select
import socket
import time
from typing import Any

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.runtime.garbage import garbage_kinds, make_garbage
from tipcast.runtime.packet import encode

NS = 1_000_000_000
#: one tick at JIGSAWS' 30 Hz in ns; ``tick_ns`` gives it at any rate
TICK_NS = round(NS / FRAME_RATE_HZ)


def tick_ns(rate_hz: float = FRAME_RATE_HZ) -> int:
    """The tick period at ``rate_hz``, in whole nanoseconds (``TICK_NS`` at 30 Hz)."""
    return round(NS / rate_hz)
#: At most this many datagrams are read per wake-up, so a flood cannot hold a tick back.
MAX_BURST = 256


def _wait_until(deadline_ns: int) -> None:
    while (rem := deadline_ns - time.monotonic_ns()) > 0:
        time.sleep(min(rem / NS, 0.05))


def surgeon(sock: socket.socket, dest: tuple[str, int], frames: np.ndarray, key: bytes | None,
             t0_ns: Any, ready: Any, go: Any, results: Any, timeout_s: float,
             period_ns: int = TICK_NS) -> None:
    """Send frame t at t0 + t · ``period_ns`` (the recording's tick; a sleep per packet; lateness is
    measured, not assumed)."""
    ready.set()
    if not go.wait(timeout_s):
        results.put(("surgeon", {"error": "no start signal"}))
        return
    t0 = t0_ns.value
    sent, lateness = 0, []
    for t in range(len(frames)):
        due = t0 + t * period_ns
        _wait_until(due)
        now = time.monotonic_ns()
        lateness.append(now - due)
        sock.sendto(encode(t, now, frames[t], key), dest)
        sent += 1
    sock.close()
    results.put(("surgeon", {"sent": sent, "send_lateness_ms_p99": float(np.percentile(lateness, 99) / 1e6)
                             if lateness else 0.0}))


class _Channel:
    """The network process's state: the trace's verdict per surgeon datagram, a delay heap, garbage times."""

    def __init__(self, lost: np.ndarray, delay_s: np.ndarray, key: bytes | None, garbage_rate: float,
                 seed: int, t0: int, period_ns: int = TICK_NS) -> None:
        self.lost, self.delay_s, self.key, self.n = lost, delay_s, key, len(lost)
        self.rng = np.random.default_rng(seed)
        self.kinds = garbage_kinds(key)
        self.end = t0 + self.n * period_ns
        # Poisson garbage times over the stream's duration
        n_garbage = int(self.rng.poisson(garbage_rate * self.n * period_ns / NS)) if garbage_rate > 0 else 0
        self.garbage_at = sorted((t0 + self.rng.integers(0, max(self.n, 1) * period_ns, n_garbage)).tolist())
        self.heap: list[tuple[int, int, bytes]] = []
        self.k = self.dropped = self.delivered = self.extra = 0
        self.garbage_sent: dict[str, int] = {}
        self.last_delivered: bytes | None = None

    def admit(self, data: bytes, arrival: int) -> None:
        if self.k >= self.n:
            self.extra += 1  # not part of the trace (should not happen): forwarded untouched
            heapq.heappush(self.heap, (arrival, -1, data))
        elif self.lost[self.k]:
            self.dropped += 1
        else:
            heapq.heappush(self.heap, (arrival + round(self.delay_s[self.k] * NS), self.k, data))
        self.k += 1

    def send_due(self, sock: socket.socket, dest: tuple[str, int], now: int) -> None:
        while self.heap and self.heap[0][0] <= now:
            _, _, data = heapq.heappop(self.heap)
            sock.sendto(data, dest)
            self.delivered += 1
            self.last_delivered = data
        while self.garbage_at and self.garbage_at[0] <= now and self.last_delivered is not None:
            self.garbage_at.pop(0)
            kind = self.kinds[int(self.rng.integers(0, len(self.kinds)))]
            sock.sendto(make_garbage(kind, self.last_delivered, self.rng, self.key), dest)
            self.garbage_sent[kind] = self.garbage_sent.get(kind, 0) + 1

    def finished(self, now: int) -> bool:
        return self.k >= self.n and not self.heap and (not self.garbage_at or now > self.end)

    def next_wake(self, default: int) -> int:
        return min(default, self.heap[0][0] if self.heap else default,
                   self.garbage_at[0] if self.garbage_at else default)

    def report(self) -> dict:
        return {"from_surgeon": self.k, "dropped": self.dropped, "delivered": self.delivered,
                "undelivered_at_shutdown": len(self.heap), "extra": self.extra,
                "garbage_sent": sum(self.garbage_sent.values()),
                "garbage_by_kind": dict(sorted(self.garbage_sent.items()))}


def network(sock: socket.socket, dest: tuple[str, int], lost: np.ndarray, delay_s: np.ndarray,
             key: bytes | None, garbage_rate: float, seed: int, t0_ns: Any, ready: Any, go: Any, done: Any,
             results: Any, timeout_s: float, period_ns: int = TICK_NS) -> None:
    """Drop / delay the surgeon's datagrams per the trace, forward them to ``dest``; inject garbage."""
    ready.set()
    if not go.wait(timeout_s):
        results.put(("network", {"error": "no start signal"}))
        return
    ch = _Channel(lost, delay_s, key, garbage_rate, seed, t0_ns.value, period_ns)
    hard_deadline = ch.end + round((float(np.max(delay_s, initial=0.0)) + 2.0) * NS)
    sock.settimeout(0.0)
    while (now := time.monotonic_ns()) < hard_deadline:
        ch.send_due(sock, dest, now)
        if ch.finished(now):
            break
        wait_s = max(0.0, min(ch.next_wake(hard_deadline) - now, 0.05 * NS) / NS)
        if not select.select([sock], [], [], wait_s)[0]:
            continue
        for _ in range(MAX_BURST):
            try:
                data = sock.recv(65536)
            except BlockingIOError:
                break
            ch.admit(data, time.monotonic_ns())
    done.set()
    sock.close()
    results.put(("network", ch.report()))


__all__ = ["MAX_BURST", "NS", "TICK_NS", "network", "surgeon", "tick_ns"]
