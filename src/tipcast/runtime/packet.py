"""The tipcast wire format (version 1): one UDP datagram per 30 Hz kinematic frame.

Layout, network byte order (big-endian), built and parsed with ``struct`` only::

    offset  size  field
    0       4     magic          b"TPC1"  (identifies the protocol; anything else is dropped)
    4       1     version        uint8, = 1 (this document); other versions are rejected, not guessed at
    5       1     flags          uint8; bit 0 = an HMAC-SHA256 tag follows the payload; other bits must be 0
    6       2     n_values       uint16, number of payload values; = 76 (the JIGSAWS frame) in version 1
    8       8     seq            uint64 sequence number = the frame index t (tick t at 30 Hz); only
                                 0 .. 2^63 - 1 is valid (the receiver's buffers are int64): more is
                                 ``bad_seq``, dropped and counted, never an overflow
    16      8     send_time_ns   int64 sender's clock at send, nanoseconds (time.monotonic_ns on loopback)
    24      8*n   payload        n_values float64 (IEEE 754 binary64; float64 so that the receiver sees
                                 exactly the numbers the sender had: a float32 wire would cost ~1e-7
                                 relative precision and break bit-for-bit parity with offline runs)
    24+8n   32    tag            only if flags bit 0: HMAC-SHA256(key, bytes[0 : 24+8n]), i.e. over the
                                 header and the payload

A version-1 datagram is therefore 632 bytes, or 664 with a tag, well inside one UDP datagram on any
path (no IP fragmentation at a 1500-byte MTU).

``decode`` checks, in this order, and raises ``PacketError`` whose ``reason`` is one of ``REASONS``:
``truncated`` (shorter than the header or than the header says), ``oversized`` (longer than the largest
valid datagram, or longer than the header says), ``bad_magic``, ``bad_version``, ``bad_flags`` (unknown
bits), ``bad_length`` (n_values != 76), ``bad_seq`` (seq >= 2^63), ``missing_tag`` (a key is configured
but the datagram has no tag), ``bad_tag`` (the tag does not verify; compared in constant time),
``non_finite`` (NaN or inf in the payload; checked after the tag so a forged packet is reported as forged).

Without a key, a tag that is present is not verified (the receiver has nothing to check it with) and the
packet is accepted as unauthenticated. The live path (``runtime.loopback``) therefore never runs without a
key unless asked to explicitly (``insecure=True``, ``tipcast demo --insecure``); ``decode(data, None)``
itself stays available for offline tools and tests.

Replay protection (``ReplayWindow``) is the sliding bitmap of IPsec (RFC 4303 section 3.4.3,
anti-replay window): a sequence number is accepted once, and only if it is newer than
``highest - size``. It must be updated only with packets whose tag verified, so a forged packet cannot
move the window.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tipcast.io import write_bytes
from tipcast.keyfile import KEY_MAX_BYTES, KEY_MIN_BYTES, load_key  # re-exported (the CLI's light path)
from tipcast.kinematics.schema import N_COLUMNS

MAGIC = b"TPC1"
VERSION = 1
FLAG_HMAC = 0x01
_KNOWN_FLAGS = FLAG_HMAC

_HEADER = struct.Struct("!4sBBHQq")  # magic, version, flags, n_values, seq, send_time_ns
HEADER_SIZE = _HEADER.size  # 24
TAG_SIZE = hashlib.sha256().digest_size  # 32
PAYLOAD_SIZE = 8 * N_COLUMNS
PACKET_SIZE = HEADER_SIZE + PAYLOAD_SIZE  # 632
MAX_PACKET_SIZE = PACKET_SIZE + TAG_SIZE  # 664
_PAYLOAD_DTYPE = np.dtype(">f8")
#: Largest valid sequence number: the wire field is uint64, but receive buffers index with int64.
MAX_SEQ = 2**63 - 1

#: Every reason ``PacketError`` may carry: decode's, the replay window's, and the receiver's ``too_early``
#: (a sequence number implausibly far ahead of the current tick, refused before it could move the window)
#: and ``implausible`` (values the estimator's plausibility gate refuses, ``tipcast.estimators.gate``).
REASONS = (
    "truncated", "oversized", "bad_magic", "bad_version", "bad_flags", "bad_length", "bad_seq",
    "missing_tag", "bad_tag", "non_finite", "replayed", "too_old", "too_early", "implausible",
)


class PacketError(ValueError):
    """A datagram that must be dropped; ``reason`` (one of ``REASONS``) is what the counters count."""

    def __init__(self, reason: str, detail: str = "") -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown packet error reason {reason!r}")
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


@dataclass(frozen=True)
class Packet:
    """One decoded datagram: frame ``seq`` (76 float64 values) sent at ``send_time_ns``."""

    seq: int
    send_time_ns: int
    values: np.ndarray  # (76,) float64
    authenticated: bool = False  # True when the tag was verified with a key


def save_key(path: Path | str, key: bytes) -> Path:
    """Write a key file as ``load_key`` reads it: private (0600, a new folder 0700), atomically."""
    if not KEY_MIN_BYTES <= len(key) <= KEY_MAX_BYTES:
        raise ValueError(f"a key is {KEY_MIN_BYTES}..{KEY_MAX_BYTES} bytes, got {len(key)}")
    return write_bytes(key, path)


def encode(seq: int, send_time_ns: int, values: np.ndarray, key: bytes | None = None) -> bytes:
    """The datagram for frame ``seq``; with ``key``, an HMAC-SHA256 tag is appended."""
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (N_COLUMNS,):
        raise ValueError(f"packet payload must be {N_COLUMNS} values, got shape {values.shape}")
    if not 0 <= seq <= MAX_SEQ:
        raise ValueError(f"sequence number {seq} out of range 0 .. 2^63 - 1")
    flags = FLAG_HMAC if key is not None else 0
    header = _HEADER.pack(MAGIC, VERSION, flags, N_COLUMNS, seq, send_time_ns)
    body = header + values.astype(_PAYLOAD_DTYPE).tobytes()
    if key is None:
        return body
    return body + hmac.new(key, body, hashlib.sha256).digest()


def _check_header(data: bytes) -> tuple[int, int, bool]:
    """The header's checks (structure only, nothing trusted yet): return (seq, send_time_ns, has_tag)."""
    n = len(data)
    if n < HEADER_SIZE:
        raise PacketError("truncated", f"{n} bytes, header needs {HEADER_SIZE}")
    if n > MAX_PACKET_SIZE:
        raise PacketError("oversized", f"{n} bytes, at most {MAX_PACKET_SIZE}")
    magic, version, flags, n_values, seq, send_time_ns = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PacketError("bad_magic", repr(magic))
    if version != VERSION:
        raise PacketError("bad_version", f"version {version}, this receiver speaks {VERSION}")
    if flags & ~_KNOWN_FLAGS:
        raise PacketError("bad_flags", f"flags 0x{flags:02x}")
    if n_values != N_COLUMNS:
        raise PacketError("bad_length", f"{n_values} values, expected {N_COLUMNS}")
    has_tag = bool(flags & FLAG_HMAC)
    expected = PACKET_SIZE + (TAG_SIZE if has_tag else 0)
    if n != expected:
        raise PacketError("truncated" if n < expected else "oversized", f"{n} bytes, header says {expected}")
    if seq > MAX_SEQ:
        raise PacketError("bad_seq", f"seq {seq} > 2^63 - 1")
    return seq, send_time_ns, has_tag


def _verify_tag(data: bytes, key: bytes, has_tag: bool, seq: int) -> None:
    if not has_tag:
        raise PacketError("missing_tag", f"seq {seq}")
    tag = hmac.new(key, data[:PACKET_SIZE], hashlib.sha256).digest()
    if not hmac.compare_digest(tag, data[PACKET_SIZE:]):
        raise PacketError("bad_tag", f"seq {seq}")


def decode(data: bytes, key: bytes | None = None) -> Packet:
    """Parse and check one datagram; raise ``PacketError`` (with a reason) for anything not valid v1."""
    seq, send_time_ns, has_tag = _check_header(data)
    if key is not None:
        _verify_tag(data, key, has_tag, seq)
    values = np.frombuffer(data, dtype=_PAYLOAD_DTYPE, count=N_COLUMNS, offset=HEADER_SIZE).astype(np.float64)
    if not np.isfinite(values).all():
        bad = int(np.flatnonzero(~np.isfinite(values))[0])
        raise PacketError("non_finite", f"seq {seq}, value {bad} is {values[bad]}")
    return Packet(seq=seq, send_time_ns=send_time_ns, values=values, authenticated=key is not None)


class ReplayWindow:
    """IPsec-style anti-replay window (RFC 4303 3.4.3): each sequence number once, and only recent ones.

    ``highest`` is the newest accepted sequence number; bit i of the bitmap says ``highest - i`` was seen.
    A number more than ``size - 1`` behind ``highest`` is ``too_old`` (it can no longer be checked),
    one already seen is ``replayed``. O(1) per packet: a Python int is the bitmap, shifted on advance.
    """

    def __init__(self, size: int = 256) -> None:
        if size < 1:
            raise ValueError(f"replay window size must be >= 1, got {size}")
        self.size = size
        self._mask = (1 << size) - 1
        self.highest = -1  # nothing seen yet
        self._bitmap = 0

    def check(self, seq: int) -> None:
        """Raise ``PacketError`` if ``seq`` would be rejected; does not change the window."""
        if self.highest < 0 or seq > self.highest:
            return
        offset = self.highest - seq
        if offset >= self.size:
            raise PacketError("too_old", f"seq {seq}, window starts at {self.highest - self.size + 1}")
        if (self._bitmap >> offset) & 1:
            raise PacketError("replayed", f"seq {seq}")

    def accept(self, seq: int) -> None:
        """Check ``seq`` and, if it passes, mark it seen (advancing the window for a new highest)."""
        self.check(seq)
        if seq > self.highest:
            shift = seq - self.highest if self.highest >= 0 else self.size
            self._bitmap = ((self._bitmap << shift) | 1) & self._mask if shift < self.size else 1
            self.highest = seq
        else:
            self._bitmap |= 1 << (self.highest - seq)


__all__ = [
    "FLAG_HMAC", "HEADER_SIZE", "MAGIC", "MAX_PACKET_SIZE", "MAX_SEQ", "PACKET_SIZE", "REASONS", "TAG_SIZE",
    "VERSION",
    "KEY_MAX_BYTES", "KEY_MIN_BYTES", "Packet", "PacketError", "ReplayWindow", "decode", "encode", "load_key",
    "save_key",
]
