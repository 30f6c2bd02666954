"""``tipcast patient --record FILE.mcap``: the patient's run as a ROS 2 bag (rosbags' writer, MCAP storage).

Topics (every message in CDR with its ROS 2 type, so ``ros2 bag``, Foxglove and rosbags read the file):

=========================  ===============================  =============================================
``/tipcast/clock``         std_msgs/msg/UInt8MultiArray     once: int64 wall and monotonic ns at start
``/tipcast/received``      std_msgs/msg/UInt8MultiArray     every datagram read from the socket, as its
                                                            raw bytes (forged or malformed ones too)
``/tipcast/estimate``      std_msgs/msg/Float64MultiArray   per frame tick: the estimate (6)
``/tipcast/bound``         std_msgs/msg/Float64MultiArray   per frame tick: the radius per arm (2)
``/tipcast/state``         std_msgs/msg/UInt8MultiArray     per frame tick: the governor's states (2)
``/tipcast/command``       std_msgs/msg/Float64MultiArray   per frame tick: the governed command (6)
``/PSM1/servo_cp`` ...     geometry_msgs/msg/PoseStamped    every tick: what was sent to the robot
``/PSM1/measured_cp`` ...  geometry_msgs/msg/PoseStamped    with --measured: the robot's own pose, the
                                                            bytes as read from DDS (read between ticks)
=========================  ===============================  =============================================

Log times are one clock for all topics: the wall clock at start plus the monotonic time since, so a
datagram and a tick are in the order the patient saw them, and a datagram's log time gives back its
monotonic arrival time exactly (``/tipcast/clock``: the network features use it). ``replay`` feeds the
recorded datagrams and frame ticks, in that order, to a fresh pipeline: it gives the same commands
(tested).

The file is finalised (MCAP summary written) when the patient exits; a patient killed with -9 leaves an
unfinished recording in ``FILE.mcap.d/`` (rosbags' directory layout, written first and renamed at close).
"""

from __future__ import annotations

import shutil
import struct
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from tipcast.bridge.live import LivePipeline
from tipcast.bridge.messages import PoseStampedPacker
from tipcast.bridge.sinks import TickOut
from tipcast.runtime.streaming import SafeTick

TYPES = get_typestore(Stores.ROS2_HUMBLE)
_F64, _U8 = "std_msgs/msg/Float64MultiArray", "std_msgs/msg/UInt8MultiArray"
_POSE = "geometry_msgs/msg/PoseStamped"
FRAME_TOPICS = {"/tipcast/estimate": _F64, "/tipcast/bound": _F64, "/tipcast/state": _U8,
                "/tipcast/command": _F64}


def _array(kind: str, data: np.ndarray) -> bytes:
    layout = TYPES.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return bytes(TYPES.serialize_cdr(TYPES.types[kind](layout=layout, data=data), kind))


class BagRecorder:
    """Records a patient's run (``Patient``'s ``Recorder``): ``received`` per datagram, ``tick`` per tick."""

    def __init__(self, path: Path | str, arms: tuple[str, str] = ("PSM2", "PSM1")) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"--record: {self.path} exists already, not overwriting")
        self._dir = self.path.with_name(self.path.name + ".d")
        if self._dir.exists():
            shutil.rmtree(self._dir)  # an unfinished recording of a killed run with the same name
        self._writer = Writer(self._dir, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        w = self._writer
        self._rx = w.add_connection("/tipcast/received", _U8, typestore=TYPES)
        self._frame = {t: w.add_connection(t, k, typestore=TYPES) for t, k in FRAME_TOPICS.items()}
        self._poses = [w.add_connection(f"/{arm}/servo_cp", _POSE, typestore=TYPES) for arm in arms]
        self._packers = [PoseStampedPacker(f"{arm}_base") for arm in arms]
        self._wall0, self._mono0 = time.time_ns(), time.monotonic_ns()
        clock = w.add_connection("/tipcast/clock", _U8, typestore=TYPES)
        w.write(clock, self._wall0, _array(_U8, np.frombuffer(struct.pack("<qq", self._wall0, self._mono0),
                                                              dtype=np.uint8)))
        self._last = self._wall0
        self._arms = arms
        self._measured: dict[int, object] = {}

    def _now(self) -> int:
        # a tick: strictly after everything recorded before it, so the replay keeps the patient's order
        t = max(self._wall0 + time.monotonic_ns() - self._mono0, self._last + 1)
        self._last = t
        return t

    def received(self, arrival_ns: int, data: bytes) -> None:
        """A datagram read at monotonic time ``arrival_ns``."""
        t = self._wall0 + arrival_ns - self._mono0
        self._last = max(self._last, t)
        self._writer.write(self._rx, t, _array(_U8, np.frombuffer(data, dtype=np.uint8)))

    def measured(self, t_ns: int, arm: int, data: bytes) -> None:
        """A ``measured_cp`` sample of arm ``arm`` (0 left, 1 right) read at monotonic time ``t_ns``."""
        if arm not in (0, 1):
            return
        if arm not in self._measured:
            self._measured[arm] = self._writer.add_connection(f"/{self._arms[arm]}/measured_cp", _POSE,
                                                              typestore=TYPES)
        t = self._wall0 + t_ns - self._mono0
        self._last = max(self._last, t)
        self._writer.write(self._measured[arm], t, bytes(data))

    def frame(self, tick: SafeTick, t: int | None = None) -> None:
        """A frame tick's estimate, bound, state and command."""
        t = self._now() if t is None else t
        for topic, values in (("/tipcast/estimate", tick.estimate), ("/tipcast/bound", tick.radius),
                              ("/tipcast/command", tick.command)):
            self._writer.write(self._frame[topic], t, _array(_F64, np.asarray(values, float)))
        state = np.asarray(tick.state, dtype=np.uint8)
        self._writer.write(self._frame["/tipcast/state"], t, _array(_U8, state))

    def tick(self, out: TickOut, frame_tick: bool) -> None:
        """A tick: what was sent; a frame tick's pipeline output too."""
        t = self._now()
        if frame_tick:
            self.frame(SafeTick(out.estimate, out.radius, out.command, out.state, out.received), t)
        c = out.command.tolist()
        for a, (conn, packer) in enumerate(zip(self._poses, self._packers, strict=True)):
            q = [0.0, 0.0, 0.0, 1.0] if out.rotation is None else out.rotation[a].tolist()
            self._writer.write(conn, t, packer.pack(out.stamp_ns, c[3 * a:3 * a + 3], q))

    def close(self) -> None:
        if self._writer is None:
            return
        self._writer.close()
        self._writer = None  # type: ignore[assignment]
        (self._dir / f"{self._dir.name}.mcap").rename(self.path)
        shutil.rmtree(self._dir)


def read_bag(path: Path | str) -> dict[str, list[tuple[int, np.ndarray]]]:
    """Every recorded message of tipcast's topics: topic -> [(log time ns, data array)] in log-time order."""
    out: dict[str, list[tuple[int, np.ndarray]]] = {}
    with Reader(Path(path)) as reader:
        for conn, t, raw in reader.messages():
            if conn.msgtype in (_F64, _U8):
                msg = TYPES.deserialize_cdr(raw, conn.msgtype)
                out.setdefault(conn.topic, []).append((t, np.asarray(msg.data)))
    return out


def replay(path: Path | str, pipeline: LivePipeline) -> np.ndarray:
    """The (n, 6) commands ``pipeline`` (fresh, same model and key) gives when fed the recorded datagrams
    and frame ticks in their recorded order. The run must not have rejoined mid-way (one start)."""
    bag = read_bag(path)
    wall0, mono0 = struct.unpack("<qq", bytes(bag["/tipcast/clock"][0][1].astype(np.uint8)))
    events = [(t, 0, bytes(d.astype(np.uint8))) for t, d in bag.get("/tipcast/received", [])]
    events += [(t, 1, None) for t, _ in bag.get("/tipcast/command", [])]
    commands = []
    for t, kind, data in sorted(events, key=lambda e: (e[0], e[1])):
        if kind == 0:
            if not pipeline.started:
                seq = pipeline.peek_seq(data)
                if seq is None:
                    pipeline.handle_datagram(data, t - wall0 + mono0)
                    continue
                pipeline.start(seq)
            pipeline.handle_datagram(data, t - wall0 + mono0)
        else:
            commands.append(pipeline.frame_tick().command)
            pipeline.prepare()
    return np.asarray(commands).reshape(-1, 6)


__all__ = ["FRAME_TOPICS", "BagRecorder", "read_bag", "replay"]
