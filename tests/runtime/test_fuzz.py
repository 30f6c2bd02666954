"""Fuzz: >= 10,000 random and mutated datagrams at the parser and at the live receive loop.

Properties: the parser either returns a well-formed packet or raises ``PacketError`` (never anything
else); the receive loop never raises, its counters add up, every drop is counted under a known reason,
its estimates stay finite, and with a key no mutated, injected (well-formed, unauthenticated, 5 cm off)
or out-of-range (seq >= 2^63) datagram changes a single estimate.
"""

from __future__ import annotations

import hashlib
import hmac
import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tests.runtime.helpers import random_stream

from tipcast.estimators.registry import make_estimator
from tipcast.runtime.inject import forged_frames
from tipcast.runtime.packet import (
    HEADER_SIZE,
    MAX_PACKET_SIZE,
    MAX_SEQ,
    PACKET_SIZE,
    REASONS,
    PacketError,
    decode,
    encode,
)
from tipcast.runtime.receiver import Receiver
from tipcast.runtime.streaming import StreamingEstimator

KEY = b"fuzz-key-0123456789abcdef"
BATCH = 20
EXAMPLES = 520  # x BATCH = 10,400 datagrams per fuzz test
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def raw_packet(seq: int, ts: int, values: np.ndarray, key: bytes | None) -> bytes:
    """``encode`` for any uint64 sequence number (``encode`` itself refuses seq >= 2^63)."""
    if seq <= MAX_SEQ:
        return encode(seq, ts, values, key)
    body = struct.pack("!4sBBHQq", b"TPC1", 1, 1 if key else 0, 76, seq, ts) + values.astype(">f8").tobytes()
    return body + (hmac.new(key, body, hashlib.sha256).digest() if key else b"")


@st.composite
def valid_packet(draw, key: bytes | None) -> bytes:
    """Well-formed on the wire: any uint64 sequence number (beyond 2^63 - 1 it is a ``bad_seq`` drop)."""
    seq = draw(st.integers(0, 2**64 - 1) | st.integers(0, 400) | st.integers(2**63 - 2, 2**63 + 2))
    ts = draw(st.integers(-(2**63), 2**63 - 1))
    values = np.linspace(-1.0, 1.0, 76) * draw(st.floats(-1e3, 1e3))
    return raw_packet(seq, ts, values, key)


@st.composite
def mutated(draw, key: bytes | None) -> bytes:
    original = draw(valid_packet(key))
    data = bytearray(original)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "byte", "truncate", "extend", "header", "nan"]))
        if kind == "flip" and data:
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "byte" and data:
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        elif kind == "truncate":
            del data[draw(st.integers(0, len(data))):]
        elif kind == "extend":
            data += draw(st.binary(min_size=1, max_size=64))
        elif kind == "header" and len(data) >= HEADER_SIZE:  # rewrite a header field wholesale
            i = draw(st.integers(0, HEADER_SIZE - 1))
            chunk = draw(st.binary(min_size=1, max_size=8))
            data[i:i + len(chunk)] = chunk
        elif kind == "nan" and len(data) >= PACKET_SIZE:
            i = HEADER_SIZE + 8 * draw(st.integers(0, 75))
            data[i:i + 8] = draw(st.sampled_from([b"\x7f\xf8" + b"\0" * 6, b"\x7f\xf0" + b"\0" * 6]))
    if data == original:  # every mutation was a no-op (e.g. truncating at the end): make it a real one
        data[-1] ^= 0x01
    return bytes(data)


@st.composite
def injected(draw) -> bytes:
    """The local attacker: a well-formed unauthenticated packet for an upcoming tick, positions 5 cm off."""
    seq = draw(st.integers(0, len(STREAM) - 1))
    return encode(seq, 0, forged_frames(STREAM.trial.frames[seq:seq + 1], 0.05)[0])


def garbage(key: bytes | None) -> st.SearchStrategy[bytes]:
    return st.one_of(
        st.binary(max_size=MAX_PACKET_SIZE + 64),  # random bytes of any plausible size
        st.binary(min_size=PACKET_SIZE, max_size=MAX_PACKET_SIZE),  # right size, random contents
        mutated(key), mutated(None), injected(),
        valid_packet(key).filter(lambda d: len(d) >= 16 and struct.unpack_from("!Q", d, 8)[0] > MAX_SEQ),
    )


def _check_parse(data: bytes, key: bytes | None) -> None:
    try:
        p = decode(data, key)
    except PacketError as exc:
        assert exc.reason in REASONS
        return
    assert p.values.shape == (76,) and np.isfinite(p.values).all()
    assert 0 <= p.seq < 2**64
    assert p.authenticated == (key is not None)


def test_parser_fuzz() -> None:
    seen = [0]

    @FUZZ
    @given(st.lists(garbage(None), min_size=BATCH // 2, max_size=BATCH // 2),
           st.lists(garbage(KEY), min_size=BATCH // 2, max_size=BATCH // 2))
    def run(plain: list[bytes], keyed: list[bytes]) -> None:
        for data in plain:
            _check_parse(data, None)
        for data in keyed:
            _check_parse(data, KEY)
            try:  # with a key, a datagram is accepted only if it is bit-for-bit an encode() with that key
                p = decode(data, KEY)
            except PacketError:
                continue
            assert encode(p.seq, p.send_time_ns, p.values, KEY) == data
        seen[0] += len(plain) + len(keyed)

    run()
    assert seen[0] >= 10_000


STREAM = random_stream(T=60, loss=0.3, seed=5)
DAMPED = make_estimator("damped-velocity").fit([random_stream(seed=1)])


def _clean_run(key: bytes | None) -> np.ndarray:
    r = Receiver(StreamingEstimator(DAMPED, capacity=64), key=key, insecure=key is None)
    out = []
    for t in range(len(STREAM)):
        if STREAM.received[t]:
            r.handle_datagram(encode(t, t, STREAM.trial.frames[t], key), t)
        out.append(r.tick())
    return np.array(out)


CLEAN = {None: _clean_run(None), KEY: _clean_run(KEY)}


def test_receive_loop_fuzz() -> None:
    """Garbage interleaved with the genuine stream, tick by tick, through the live receive path."""
    seen = [0]

    @FUZZ
    @given(st.lists(garbage(KEY), min_size=BATCH, max_size=BATCH), st.booleans(),
           st.lists(st.integers(0, len(STREAM) - 1), min_size=BATCH, max_size=BATCH))
    def run(junk: list[bytes], keyed: bool, when: list[int]) -> None:
        key = KEY if keyed else None
        r = Receiver(StreamingEstimator(DAMPED, capacity=64), key=key, insecure=key is None)
        by_tick: dict[int, list[bytes]] = {}
        for data, t in zip(junk, when, strict=True):
            by_tick.setdefault(t, []).append(data)
        out = np.empty((len(STREAM), 6))
        for t in range(len(STREAM)):
            for data in by_tick.get(t, []):  # garbage first: a forged copy of packet t must not win
                r.handle_datagram(data, t)
            if STREAM.received[t]:
                r.handle_datagram(encode(t, t, STREAM.trial.frames[t], key), t)
            out[t] = r.tick()
        s = r.stats
        assert s.datagrams == len(junk) + int(STREAM.received.sum())
        assert s.datagrams == s.on_time + s.late + s.n_rejected
        assert set(s.rejected) <= set(REASONS)
        assert np.isfinite(out).all()
        if keyed:  # authenticated: garbage is rejected, every estimate is the clean run's
            assert s.n_rejected == len(junk)
            assert s.on_time == int(STREAM.received.sum())
            np.testing.assert_array_equal(out, CLEAN[KEY])
            last = int(np.flatnonzero(STREAM.received)[-1])  # gaps: numbers up to the highest never accepted
            assert s.sequence_gaps == last + 1 - int(STREAM.received.sum())
        seen[0] += len(junk)

    run()
    assert seen[0] >= 10_000


def test_each_foreign_kind_is_counted_under_its_reason() -> None:
    """Seeded: every kind of foreign datagram, with a key, lands under the one reason it must."""
    from tipcast.runtime.garbage import garbage_kinds, make_garbage

    expected = {"random": None, "truncated": "truncated", "oversized": "oversized", "bad_magic": "bad_magic",
                "bad_version": "bad_version", "non_finite": "non_finite", "too_early": "too_early",
                "replay": "replayed", "forged": "bad_tag", "bit_flip": "bad_tag"}
    rng = np.random.default_rng(0)
    fitted = make_estimator("damped-velocity").fit([random_stream(seed=1)])
    r = Receiver(StreamingEstimator(fitted, capacity=64), key=KEY)
    forged = forged_frames(STREAM.trial.frames, 0.05)
    counts: dict[str, int] = {}
    for t in range(len(STREAM)):
        genuine = encode(t, t, STREAM.trial.frames[t], KEY)
        r.handle_datagram(genuine, t)
        for kind in garbage_kinds(KEY):
            got = r.handle_datagram(make_garbage(kind, genuine, rng, KEY), t)
            assert got in REASONS and (expected[kind] is None or got == expected[kind]), (kind, got)
            counts[got] = counts.get(got, 0) + 1
        for data in (encode(t + 1, 0, forged[min(t + 1, len(STREAM) - 1)]),  # injected, unauthenticated
                     raw_packet(2**63 + t, 0, forged[t], KEY), raw_packet(2**64 - 1 - t, 0, forged[t], KEY)):
            got = r.handle_datagram(data, t)
            counts[got] = counts.get(got, 0) + 1
        r.tick()
    assert counts["missing_tag"] == len(STREAM) and counts["bad_seq"] == 2 * len(STREAM)
    assert r.stats.on_time == len(STREAM) and r.stats.sequence_gaps == 0
    assert dict(r.stats.rejected) == {k: v for k, v in counts.items() if k in REASONS}
