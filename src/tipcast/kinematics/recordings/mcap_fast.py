"""Bulk reading of an MCAP file's messages with numpy, for ROS 2 bags of fixed-size pose messages.

Why by hand: rosbags (and the ``mcap`` package) yield one message at a time from Python, ~25 µs each, so an
hour of two arms at 1 kHz (7.2 M messages) takes minutes. Here each chunk's records are parsed at once
when they are all Message records of one size (the usual case: one writer, one frame id); any other chunk
is walked record by record with ``struct``. Compression: none, zstd (``zstandard``) or lz4 (``lz4``), the
ones rosbag2 writes. Anything unexpected returns None and the caller uses rosbags' own reader.

Layout (MCAP spec, https://mcap.dev/spec): magic, then records ``opcode u8, length u64, content``;
Channel (0x04) ``id u16, schema_id u16, topic str, encoding str, metadata``; Message (0x05) ``channel_id
u16, sequence u32, log_time u64, publish_time u64, data``; Chunk (0x06) ``start u64, end u64,
uncompressed_size u64, crc u32, compression str, records (u64 length + bytes)``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
CHANNEL, MESSAGE, CHUNK, DATA_END = 0x04, 0x05, 0x06, 0x0F
_MSG_HEAD = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log time, publish time


def _string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _decompress(kind: str, data: bytes, size: int) -> bytes | None:
    if kind == "":
        return data
    if kind == "zstd":
        import zstandard  # rosbags' own dependency

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if kind == "lz4":
        import lz4.frame  # rosbags' own dependency

        return lz4.frame.decompress(data)
    return None


class _Out:
    def __init__(self) -> None:
        self.topics: dict[int, str] = {}
        self.parts: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    def add(self, channel: np.ndarray, log: np.ndarray, data: np.ndarray) -> None:
        for cid in np.unique(channel).tolist():
            sel = channel == cid
            self.parts.setdefault(cid, []).append((log[sel], data[sel]))


def _bulk(records: bytes, out: _Out) -> bool:
    """All Message records of one size: parse them at once; False when the chunk is anything else."""
    if len(records) < _MSG_HEAD or records[0] != MESSAGE:
        return False
    (length,) = struct.unpack_from("<Q", records, 1)
    size = 9 + length
    if length < _MSG_HEAD - 9 or len(records) % size:
        return False
    rows = np.frombuffer(records, np.uint8).reshape(-1, size)
    if not (rows[:, 0] == MESSAGE).all() or not (rows[:, 1:9].copy().view("<u8")[:, 0] == length).all():
        return False
    channel = rows[:, 9:11].copy().view("<u2")[:, 0]
    log = rows[:, 15:23].copy().view("<u8")[:, 0].astype(np.int64)
    out.add(channel, log, rows[:, _MSG_HEAD:])
    return True


def _walk(buf: bytes | memoryview, pos: int, end: int, out: _Out, top: bool) -> bool:
    """Record by record from ``pos`` to ``end``; False on a record it cannot read. Inside a chunk, the
    messages from the first one on are tried in bulk first (channels and schemas come before them)."""
    tried = top  # one bulk try per chunk: a failed one must not be retried at every later message
    while pos + 9 <= end:
        op = buf[pos]
        if op == MESSAGE and not tried:
            tried = True
            if _bulk(bytes(buf[pos:end]), out):
                return True
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        body, nxt = pos + 9, pos + 9 + length
        if nxt > end:
            return False
        if op == CHANNEL:
            cid, _schema = struct.unpack_from("<HH", buf, body)
            out.topics[cid], _ = _string(buf, body + 4)
        elif op == MESSAGE:
            cid, _seq, log, _pub = struct.unpack_from("<HIQQ", buf, body)
            data = np.frombuffer(bytes(buf[body + 22:nxt]), np.uint8)[None]
            out.add(np.array([cid]), np.array([log], np.int64), data)
        elif op == CHUNK and top:
            _start, _end, size, _crc = struct.unpack_from("<QQQI", buf, body)
            kind, p = _string(buf, body + 28)
            (n,) = struct.unpack_from("<Q", buf, p)
            records = _decompress(kind, bytes(buf[p + 8:p + 8 + n]), size)
            if records is None:
                return False
            if not _walk(records, 0, len(records), out, top=False):
                return False
        elif op == DATA_END and top:
            return True
        pos = nxt
    return True


def _top_level(f, out: _Out) -> bool:
    """The file's top-level records, one at a time (a chunk is ~1 MB: the file is never all in memory)."""
    while True:
        head = f.read(9)
        if len(head) < 9:
            return True
        op, length = head[0], struct.unpack_from("<Q", head, 1)[0]
        if op == DATA_END:
            return True
        if op not in (CHANNEL, MESSAGE, CHUNK):
            f.seek(length, 1)
            continue
        body = f.read(length)
        if len(body) < length or not _walk(head + body, 0, 9 + length, out, top=True):
            return False


class Topic:
    """One topic's messages as read, in parts; ``arrays`` joins them (and frees the parts), so that only one
    topic at a time exists twice in memory."""

    def __init__(self, parts: list[tuple[np.ndarray, np.ndarray]]) -> None:
        self._parts = parts

    def ends(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The first and the last message as stored, (size,) uint8 each (to check a decoder on), or None."""
        if not self._parts or not len(self._parts[0][1]):
            return None
        return self._parts[0][1][0], self._parts[-1][1][-1]

    def decoded(self, decode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(log times ns, header stamps ns, values) in log-time order, each part decoded by
        ``decode(bytes (m, size)) -> (stamps, values)`` and freed at once: the topic's raw bytes are never
        joined into one more copy (an hour at 1 kHz: 290 MB a topic)."""
        parts, self._parts = self._parts, []
        logs, stamps, values = [], [], []
        while parts:
            log, data = parts.pop(0)
            stamp, value = decode(data)
            logs.append(log)
            stamps.append(stamp)
            values.append(value)
            del data
        log, stamp, value = np.concatenate(logs), np.concatenate(stamps), np.concatenate(values)
        del logs, stamps, values
        if (np.diff(log) < 0).any():  # chunks may overlap in time; rosbags yields by log time
            order = np.argsort(log, kind="stable")
            log, stamp, value = log[order], stamp[order], value[order]
        return log, stamp, value

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(log times ns (n,), message bytes (n, size)) in log-time order."""
        parts, self._parts = self._parts, []
        log = np.concatenate([p[0] for p in parts])
        data = np.concatenate([p[1] for p in parts])
        del parts
        if (np.diff(log) < 0).any():  # chunks may overlap in time; rosbags yields by log time
            order = np.argsort(log, kind="stable")
            log, data = log[order], data[order]
        return log, data


def read_mcap(path: Path) -> dict[str, Topic] | None:
    """topic -> its messages (``Topic.arrays``) for every topic whose messages share one size; None when
    the file is not a plain MCAP this reader handles."""
    out = _Out()
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            return None
        try:
            if not _top_level(f, out):
                return None
        except (struct.error, ValueError, UnicodeDecodeError):
            return None
    result = {}
    for cid, parts in out.parts.items():
        if cid not in out.topics or len({d.shape[1] for _, d in parts}) != 1:
            return None
        result[out.topics[cid]] = Topic(parts)
    return result
