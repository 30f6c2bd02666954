"""Where the patient's ticks go: the ``Sink`` interface and its file implementations.

A sink gets every tick's ``TickOut`` (the command is what a robot would be sent) and is closed once at the
end. The ROS 2 sink is ``tipcast.bridge.ros.RosSink`` (optional extra); a zenoh sink could be another
implementation of the same three methods.

The file sinks write one row per tick, flushed by the OS's buffering, not per tick (a flush per tick at
1 kHz is a system call on the tick path); ``close`` flushes.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Protocol

import numpy as np

from tipcast.safety import STATES


@dataclass(frozen=True)
class TickOut:
    """One patient tick: its time, the frame (packet sequence number) it belongs to, and the pipeline's
    output. ``t_s``: seconds since the stream's first frame on the patient's clock; ``stamp_ns``: the wall
    clock (``time.time_ns``) at the tick, the header stamp of the ROS messages; ``frame_tick``: this tick
    ran the pipeline for frame ``seq`` (else it extrapolates the last frame's command, see ``live``)."""

    t_s: float
    stamp_ns: int
    seq: int
    frame_tick: bool
    received: bool
    estimate: np.ndarray  # (6,) metres, [left xyz, right xyz]
    radius: np.ndarray  # (2,) metres, inf before the first packet
    command: np.ndarray  # (6,) metres
    state: np.ndarray  # (2,) int8 codes of ``tipcast.safety.STATES``
    rotation: np.ndarray | None = None  # (2, 4) quaternions (x, y, z, w) per arm from the last frame

    def as_dict(self) -> dict:
        return {"t_s": self.t_s, "stamp_ns": self.stamp_ns, "seq": self.seq, "frame_tick": self.frame_tick,
                "received": self.received, "estimate": self.estimate.tolist(),
                "radius": [r if np.isfinite(r) else None for r in self.radius.tolist()],
                "command": self.command.tolist(), "state": [STATES[int(s)] for s in self.state]}


class Sink(Protocol):
    """Receives each tick: ``publish`` on the tick path (keep it short), ``flush`` between ticks (what can
    wait), ``close`` once at the end (idempotent)."""

    def publish(self, tick: TickOut) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


class NullSink:
    """Sends nothing (the pipeline still runs: e.g. to measure it)."""

    def publish(self, tick: TickOut) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class JsonlSink:
    """One JSON object per tick (``TickOut.as_dict``)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._f: IO[str] | None = self.path.open("w", encoding="utf-8")

    def publish(self, tick: TickOut) -> None:
        assert self._f is not None, "JsonlSink is closed"
        self._f.write(json.dumps(tick.as_dict()) + "\n")

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


CSV_COLUMNS = (["t_s", "stamp_ns", "seq", "frame_tick", "received"]
               + [f"estimate_{i}" for i in range(6)] + ["radius_0", "radius_1"]
               + [f"command_{i}" for i in range(6)] + ["state_0", "state_1"])


class CsvSink:
    """One CSV row per tick (``CSV_COLUMNS``; metres, state names; no radius before the first packet)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._f: IO[str] | None = self.path.open("w", encoding="utf-8", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(CSV_COLUMNS)

    def publish(self, tick: TickOut) -> None:
        assert self._f is not None, "CsvSink is closed"
        radius = [repr(r) if np.isfinite(r) else "" for r in tick.radius.tolist()]
        self._w.writerow([repr(tick.t_s), tick.stamp_ns, tick.seq, int(tick.frame_tick), int(tick.received),
                          *map(repr, tick.estimate.tolist()), *radius, *map(repr, tick.command.tolist()),
                          *(STATES[int(s)] for s in tick.state)])

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class FanOut:
    """Several sinks as one (e.g. ROS and a CSV file)."""

    def __init__(self, sinks: list[Sink]) -> None:
        self.sinks = sinks

    def publish(self, tick: TickOut) -> None:
        for s in self.sinks:
            s.publish(tick)

    def flush(self) -> None:
        for s in self.sinks:
            s.flush()

    @property
    def write_failures(self) -> int:
        """Messages a sink could not write (counted by the sinks that can fail a write: ROS)."""
        return sum(getattr(s, "write_failures", 0) for s in self.sinks)

    def close(self) -> None:
        for s in self.sinks:
            s.close()


__all__ = ["CSV_COLUMNS", "CsvSink", "FanOut", "JsonlSink", "NullSink", "Sink", "TickOut"]
