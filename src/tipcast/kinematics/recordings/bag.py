"""ROS bags (via ``rosbags``, no ROS install): ROS 2 (mcap or sqlite3) and ROS 1 ``.bag``, one bag per trial.

Per arm: a ``geometry_msgs/PoseStamped`` or ``TransformStamped`` topic (position and orientation), and
optionally a ``geometry_msgs/TwistStamped`` (linear velocity, angular velocity). The arm is the topic's
first namespace (``/PSM1/measured_cp`` -> ``PSM1``); within a namespace ``measured_cp`` / ``measured_cv``
are preferred (dVRK's names), else the first topic in sorted order. Time is the header stamp; a message
whose stamp is unset (0) gets its log time, and ``notes`` says how many did.

The messages of a ROS 2 bag are decoded in bulk with numpy when every message of a topic has the same
size (one frame id): the CDR layout of these three fixed messages is simple, and rosbags' per-message
deserialisation (~20 µs) would make an hour at 1 kHz take minutes; an mcap file's messages are also read
in bulk (``mcap_fast``). The first and last message of each
topic are checked against rosbags' own decoder; any other case takes that decoder message by message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tipcast.kinematics.recordings.mcap_fast import read_mcap
from tipcast.kinematics.recordings.recording import RecordingError, Track

POSE = "geometry_msgs/msg/PoseStamped"
TRANSFORM = "geometry_msgs/msg/TransformStamped"
TWIST = "geometry_msgs/msg/TwistStamped"
PREFERRED = {"pose": "measured_cp", "twist": "measured_cv"}


def is_bag(path: Path) -> bool:
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or path.suffix.lower() in (".bag", ".mcap",
                                                                                             ".db3")


def _arm_of(topic: str) -> str:
    parts = [p for p in topic.split("/") if p]
    return parts[0] if len(parts) > 1 else parts[0] if parts else topic


def _pick(conns: list, kind: str) -> dict[str, object]:
    """arm -> the connection to read (preferred name first, then sorted by topic)."""
    by_arm: dict[str, list] = {}
    for c in sorted(conns, key=lambda c: c.topic):
        by_arm.setdefault(_arm_of(c.topic), []).append(c)
    return {arm: next((c for c in cs if c.topic.rstrip("/").endswith(PREFERRED[kind])), cs[0])
            for arm, cs in by_arm.items()}


def _cdr_offset(raw: bytes, strings: int) -> int:
    """Offset of the first float64 after the header (and ``strings`` strings) of a little-endian CDR msg."""
    pos = 4 + 8  # encapsulation header, stamp (int32 sec, uint32 nanosec)
    for _ in range(strings):
        pos += (-(pos - 4)) % 4
        pos += 4 + int.from_bytes(raw[pos:pos + 4], "little")
    return pos + (-(pos - 4)) % 8


def _layout(first: bytes, msgtype: str, n_doubles: int) -> int | None:
    """Offset of the doubles in CDR messages laid out as ``first`` (one size: one layout), or None when the
    bulk layout does not apply."""
    if first[:2] != b"\x00\x01":  # CDR little-endian
        return None
    off = _cdr_offset(first, 2 if msgtype == TRANSFORM else 1)
    return off if off + 8 * n_doubles <= len(first) else None


def _fast(buf: np.ndarray, msgtype: str, n_doubles: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(stamps ns, doubles) of ``buf`` ((n, size) uint8 CDR messages) in bulk, or None when the bulk layout
    does not apply."""
    off = _layout(buf[0].tobytes(), msgtype, n_doubles)
    return None if off is None else _fast_at(buf, off, n_doubles)


def _fast_at(buf: np.ndarray, off: int, n_doubles: int) -> tuple[np.ndarray, np.ndarray]:
    sec = buf[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = buf[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    values = buf[:, off:off + 8 * n_doubles].copy().view("<f8")
    return sec * 1_000_000_000 + nsec, values


def _values(msg: object, msgtype: str) -> list[float]:
    if msgtype == POSE:
        p, q = msg.pose.position, msg.pose.orientation
        return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
    if msgtype == TRANSFORM:
        p, q = msg.transform.translation, msg.transform.rotation
        return [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
    lin, ang = msg.twist.linear, msg.twist.angular
    return [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]


def _messages(reader, conn, where: str, bulk: dict | None) -> tuple[np.ndarray, np.ndarray | list[bytes]]:
    """(log times ns, messages: (n, size) uint8 when they share one size, else a list of bytes)."""
    if bulk is not None and conn.topic in bulk:
        return bulk.pop(conn.topic).arrays()  # popped: each topic's bytes are freed once decoded
    raws, logs = [], []
    for _c, log_ns, raw in reader.messages(connections=[conn]):
        raws.append(raw)
        logs.append(log_ns)
    if raws and len({len(r) for r in raws}) == 1:
        return np.array(logs, np.int64), np.frombuffer(b"".join(raws), np.uint8).reshape(len(raws), -1)
    return np.array(logs, np.int64), raws


def _agrees(reader, conn, rows: np.ndarray, fast: tuple[np.ndarray, np.ndarray]) -> bool:
    """The bulk layout's (stamps, values) of ``rows`` are rosbags' own."""
    for i in range(len(rows)):
        msg = reader.deserialize(rows[i].tobytes(), conn.msgtype)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if stamp != fast[0][i] or not np.array_equal(np.array(_values(msg, conn.msgtype)), fast[1][i]):
            return False
    return True


def _bulk_decoded(reader, conn, cdr: bool, bulk: dict | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(header stamps ns, log times ns, values) of an mcap topic decoded part by part (``Topic.decoded``),
    when the bulk layout applies and agrees with rosbags on its first and last message; else None."""
    topic = bulk.get(conn.topic) if cdr and bulk is not None else None
    ends = None if topic is None else topic.ends()
    if ends is None:
        return None
    n_doubles = 6 if conn.msgtype == TWIST else 7
    off = _layout(ends[0].tobytes(), conn.msgtype, n_doubles)
    rows = np.stack(ends)
    if off is None or not _agrees(reader, conn, rows, _fast_at(rows, off, n_doubles)):
        return None
    logs, stamps, values = bulk.pop(conn.topic).decoded(lambda buf: _fast_at(buf, off, n_doubles))
    return stamps, logs, values


def _decode(reader, conn, where: str, cdr: bool, bulk: dict | None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(header stamps ns, log times ns, values) of one topic."""
    done = _bulk_decoded(reader, conn, cdr, bulk)
    if done is not None:
        return done
    logs, raws = _messages(reader, conn, where, bulk)
    if len(raws) == 0:
        raise RecordingError(f"{where}, topic {conn.topic}: no messages (empty)")
    n_doubles = 6 if conn.msgtype == TWIST else 7
    fast = _fast(raws, conn.msgtype, n_doubles) if cdr and isinstance(raws, np.ndarray) else None
    ends = np.array([0, len(raws) - 1])
    if fast is not None and not _agrees(reader, conn, raws[ends], (fast[0][ends], fast[1][ends])):
        fast = None  # the bulk layout must agree with rosbags' decoder
    if fast is None:
        stamps, rows = [], []
        for i, raw in enumerate(raws):
            try:
                msg = reader.deserialize(bytes(raw), conn.msgtype)
            except Exception as e:  # rosbags raises several types for a malformed message
                raise RecordingError(f"{where}, topic {conn.topic}, message {i + 1}: cannot be decoded "
                                     f"({type(e).__name__}: {e})") from None
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            rows.append(_values(msg, conn.msgtype))
        fast = (np.array(stamps, np.int64), np.array(rows, float))
    return fast[0], logs, fast[1]


def _bulk_mcap(path: Path) -> dict | None:
    files = [path] if path.suffix.lower() == ".mcap" else sorted(path.glob("*.mcap")) if path.is_dir() else []
    return read_mcap(files[0]) if len(files) == 1 else None


def _times(stamps: np.ndarray, logs: np.ndarray, notes: list[str], topic: str) -> np.ndarray:
    if (stamps == 0).all():  # a zero stamp may be a genuine t = 0; all zero is an unset header
        notes.append(f"{topic}: no header stamps (all 0); the log times are used")
        stamps = logs
    ns = stamps
    return (ns // 1_000_000_000).astype(float) + (ns % 1_000_000_000) * 1e-9


def read_bag(path: Path) -> tuple[dict[str, Track], list[str]]:
    """The arm tracks of one bag, and notes (which time source, what was ignored)."""
    from rosbags.highlevel import AnyReader  # imported here: only bag users pay for it
    from rosbags.typesys import Stores, get_typestore

    where, notes, cdr = str(path), [], path.suffix.lower() != ".bag"
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            conns = reader.connections
            poses = _pick([c for c in conns if c.msgtype in (POSE, TRANSFORM)], "pose")
            if not poses:
                topics = ", ".join(sorted(f"{c.topic} ({c.msgtype})" for c in conns)) or "none"
                raise RecordingError(f"{where}: no PoseStamped or TransformStamped topic (topics: {topics})")
            twists = _pick([c for c in conns if c.msgtype == TWIST], "twist")
            bulk = _bulk_mcap(path) if cdr else None
            tracks = {}
            for arm, conn in poses.items():
                stamps, logs, v = _decode(reader, conn, where, cdr, bulk)
                fields = {"position": v[:, :3], "orientation": v[:, 3:7]}
                track_t = _times(stamps, logs, notes, conn.topic)
                if arm in twists:
                    ts, tl, tv = _decode(reader, twists[arm], where, cdr, bulk)
                    tt = _times(ts, tl, notes, twists[arm].topic)
                    if len(tt) != len(track_t) or not np.array_equal(tt, track_t):
                        notes.append(f"{twists[arm].topic}: stamps differ from {conn.topic}; "
                                     "velocity ignored")
                    else:
                        fields["linear_velocity"] = tv[:, :3]
                        fields["angular_velocity"] = tv[:, 3:6]
                tracks[arm] = Track(t=track_t, fields=fields, source=f"{where}, topic {conn.topic}",
                                    row_word="message")
    except RecordingError:
        raise
    except Exception as e:  # rosbags' ReaderError, struct errors, ... for a corrupt or unknown bag
        raise RecordingError(f"{where}: not a readable ROS bag ({type(e).__name__}: {e})") from None
    return tracks, notes
