"""``tipcast surgeon``'s loop: a recording's frames as authenticated packets at its rate, to any address.

Frame t leaves at t0 + t/rate as sequence number ``first_seq + t`` (``runtime.packet``'s v1 format, the
same ``encode`` as the demo's surgeon). Through the study's channel (``condition`` c1..c6, b1..b3 or a
netem string: ``runtime.senders``' channel, the very trace ``transmit`` simulates offline, dropping and
delaying datagrams on this side) or through none (``condition=None``: the network itself loses them).

The surgeon never waits for the patient: UDP has no connection, a patient that is down or restarting
simply misses packets (a send error, e.g. no route yet, is counted, not fatal). A restarted surgeon must
continue the sequence numbers (``first_seq``): the patient's replay window refuses numbers it has seen.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.network import resolve_condition, simulate_trace
from tipcast.runtime.packet import MAX_SEQ, encode
from tipcast.runtime.senders import _Channel

NS = 1_000_000_000


def _sleep_until(deadline_ns: int, stop: Callable[[], bool]) -> None:
    while (rem := deadline_ns - time.monotonic_ns()) > 0 and not stop():
        time.sleep(min(rem / NS, 0.05))


def send_recording(frames: np.ndarray, dest: tuple[str, int], key: bytes | None, condition: str | None,
                   seed: int = 0, name: str = "trace", first_seq: int = 0, rate_hz: float = FRAME_RATE_HZ,
                   stop: Callable[[], bool] = lambda: False, bind: tuple[str, int] = ("0.0.0.0", 0)) -> dict:
    """Send ``frames`` (n, 76) to ``dest`` at ``rate_hz``; return the report (sent, dropped, delivered...)."""
    n = len(frames)
    if not 0 <= first_seq <= MAX_SEQ - n:
        raise ValueError(f"first sequence number {first_seq} out of range")
    tick_ns = NS / rate_hz
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(bind)
    t0 = time.monotonic_ns() + NS // 10
    ch = None
    if condition is not None:
        trace = simulate_trace(resolve_condition(condition), n, seed, name)
        ch = _Channel(trace.lost, np.nan_to_num(trace.delay_s, nan=0.0), key, 0.0, seed, t0)
    sent = errors = 0
    lateness = []
    try:
        for t in range(n):
            due = t0 + round(t * tick_ns)
            while ch is not None and ch.heap and ch.heap[0][0] < due and not stop():
                _sleep_until(ch.heap[0][0], stop)  # deliver delayed datagrams on time between frames
                errors += _send_due(ch, sock, dest)
            _sleep_until(due, stop)
            if stop():
                break
            now = time.monotonic_ns()
            lateness.append(now - due)
            data = encode(first_seq + t, now, frames[t], key)
            sent += 1
            if ch is None:
                errors += _sendto(sock, data, dest)
            else:
                ch.admit(data, now)
                errors += _send_due(ch, sock, dest)
        while ch is not None and ch.heap and not stop():  # the delayed tail
            _sleep_until(ch.heap[0][0], stop)
            errors += _send_due(ch, sock, dest)
    finally:
        sock.close()
    report = {"sent": sent, "first_seq": first_seq, "last_seq": first_seq + sent - 1, "send_errors": errors,
              "rate_hz": rate_hz, "condition": condition or "none",
              "send_lateness_ms_p99": float(np.percentile(lateness, 99) / 1e6) if lateness else 0.0}
    if ch is not None:
        report.update({"dropped": ch.dropped, "delivered": ch.delivered})
    else:
        report.update({"dropped": 0, "delivered": sent - errors})
    return report


def _sendto(sock: socket.socket, data: bytes, dest: tuple[str, int]) -> int:
    try:
        sock.sendto(data, dest)
        return 0
    except OSError:  # e.g. no route or ECONNREFUSED from an earlier ICMP: the patient is not there yet
        return 1


def _send_due(ch: _Channel, sock: socket.socket, dest: tuple[str, int]) -> int:
    try:
        ch.send_due(sock, dest, time.monotonic_ns())
        return 0
    except OSError:
        return 1


__all__ = ["send_recording"]
