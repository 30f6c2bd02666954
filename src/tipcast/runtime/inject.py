"""A local position injector: the attacker of issue 10 item 1, to test that the live path refuses it.

It sprays well-formed, *unauthenticated* version-1 packets at a patient port on 127.0.0.1 for every
sequence number a stream may still use (cycling over 0 .. frames-1, so the upcoming ones are always
covered), each carrying the trial's true frame with the PSM tool-tip positions moved ``offset_m`` (5 cm):
plausible, well-formed and wrong. Against ``--insecure`` the first copy of each number wins and the
genuine packet is dropped as ``replayed``; against an authenticated patient each one is ``missing_tag``.

Bounded on purpose: loopback only, at most ``MAX_RATE`` datagrams per second for at most ``MAX_SECONDS``.

    python -m tipcast.runtime.inject --port PORT [--seconds 16] [--rate 2000] [--data ROOT --task T]
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time

import numpy as np

from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.kinematics.schema import SCHEMA
from tipcast.runtime.packet import encode

LOOPBACK = "127.0.0.1"
MAX_RATE = 50_000
MAX_SECONDS = 120.0


def forged_frames(frames: np.ndarray, offset_m: float = 0.05) -> np.ndarray:
    """The trial's frames with every PSM tool-tip coordinate moved by ``offset_m``."""
    out = np.array(frames, dtype=np.float64)
    out[:, SCHEMA.psm_position] += offset_m
    return out


def spray(port: int, frames: np.ndarray, seconds: float, rate: float, key: bytes | None = None) -> dict:
    """Send ``rate`` datagrams/s for ``seconds`` to 127.0.0.1:``port``, sequence numbers cycling over the
    frames; return counts. ``key`` (None: unauthenticated) lets a test forge with a wrong key too."""
    if not 0 < port <= 65535:
        raise ValueError(f"port must be in 1..65535, got {port}")
    if not 0 < rate <= MAX_RATE or not 0 < seconds <= MAX_SECONDS:
        raise ValueError(f"rate must be in (0, {MAX_RATE}] and seconds in (0, {MAX_SECONDS}]")
    datagrams = [encode(s, 0, frames[s], key) for s in range(len(frames))]
    sent = errors = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        start = time.monotonic()
        while (elapsed := time.monotonic() - start) < seconds:
            for _ in range(int(rate * elapsed) - sent - errors):  # catch up with the schedule
                try:
                    sock.sendto(datagrams[(sent + errors) % len(datagrams)], (LOOPBACK, port))
                    sent += 1
                except OSError:  # e.g. the port closed (ECONNREFUSED from an earlier ICMP): counted
                    errors += 1
            time.sleep(0.001)
    return {"sent": sent, "errors": errors, "seconds": seconds, "rate": rate}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--seconds", type=float, default=16.0)
    parser.add_argument("--rate", type=float, default=2000.0)
    parser.add_argument("--offset-m", type=float, default=0.05)
    parser.add_argument("--data", default=None, help="JIGSAWS root (default: synthetic, as the demo)")
    parser.add_argument("--task", default="Knot_Tying")
    parser.add_argument("--frames", type=int, default=700, help="sequence numbers 0 .. frames-1")
    args = parser.parse_args(argv)
    trial = split_by_user(load_or_synthesize(args.data, args.task)).test[0]  # the demo's default trial
    try:
        report = spray(args.port, forged_frames(trial.frames[: args.frames], args.offset_m), args.seconds,
                       args.rate)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
