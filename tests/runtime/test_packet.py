"""The wire format: round trip, every rejection reason, and the replay window."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from tipcast.runtime.packet import (
    HEADER_SIZE,
    MAX_PACKET_SIZE,
    MAX_SEQ,
    PACKET_SIZE,
    PacketError,
    ReplayWindow,
    decode,
    encode,
    load_key,
)

KEY = b"k" * 32
VALUES = np.linspace(-1.0, 1.0, 76)


def reason(data: bytes, key: bytes | None = None) -> str:
    with pytest.raises(PacketError) as info:
        decode(data, key)
    return info.value.reason


def test_round_trip_is_exact_with_and_without_tag() -> None:
    for key in (None, KEY):
        data = encode(12345, 987654321, VALUES, key)
        assert len(data) == (MAX_PACKET_SIZE if key else PACKET_SIZE)
        p = decode(data, key)
        assert p.seq == 12345 and p.send_time_ns == 987654321
        np.testing.assert_array_equal(p.values, VALUES)  # float64 on the wire: bit-exact
        assert p.authenticated == (key is not None)


def test_every_rejection_reason() -> None:
    good = encode(7, 0, VALUES)
    tagged = encode(7, 0, VALUES, KEY)
    assert reason(good[:10]) == "truncated"
    assert reason(good[:-1]) == "truncated"
    assert reason(tagged[:-1], KEY) == "truncated"
    assert reason(good + b"\0") == "oversized"
    assert reason(tagged + b"\0" * 100) == "oversized"
    assert reason(b"XXXX" + good[4:]) == "bad_magic"
    assert reason(good[:4] + b"\x02" + good[5:]) == "bad_version"
    assert reason(good[:5] + b"\x80" + good[6:]) == "bad_flags"
    assert reason(good[:6] + struct.pack("!H", 75) + good[8:]) == "bad_length"
    assert reason(good, KEY) == "missing_tag"
    assert reason(encode(7, 0, VALUES, b"x" * 32), KEY) == "bad_tag"  # forged with another key
    flipped = bytearray(tagged)
    flipped[HEADER_SIZE + 3] ^= 0x01  # one payload bit
    assert reason(bytes(flipped), KEY) == "bad_tag"
    nan = VALUES.copy()
    nan[40] = np.nan
    assert reason(encode(7, 0, nan)) == "non_finite"
    assert reason(encode(7, 0, nan, KEY), KEY) == "non_finite"


def test_error_messages_name_the_problem() -> None:
    with pytest.raises(PacketError, match="header needs 24"):
        decode(b"\0" * 5)
    with pytest.raises(ValueError, match="unknown packet error reason"):
        PacketError("whatever")


def test_encode_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="76 values"):
        encode(0, 0, np.zeros(75))
    with pytest.raises(ValueError, match="out of range"):
        encode(-1, 0, VALUES)
    with pytest.raises(ValueError, match="out of range"):
        encode(MAX_SEQ + 1, 0, VALUES)


def raw(seq: int, values: np.ndarray = VALUES, key: bytes | None = None) -> bytes:
    """A datagram built by hand with any uint64 sequence number (``encode`` refuses the invalid ones)."""
    import hashlib
    import hmac

    body = struct.pack("!4sBBHQq", b"TPC1", 1, 1 if key else 0, 76, seq, 0) + values.astype(">f8").tobytes()
    return body + (hmac.new(key, body, hashlib.sha256).digest() if key else b"")


def test_sequence_numbers_beyond_int64_are_a_counted_drop() -> None:
    from tests.runtime.helpers import random_stream

    from tipcast.estimators.registry import make_estimator
    from tipcast.runtime.receiver import Receiver
    from tipcast.runtime.streaming import StreamingEstimator

    assert raw(MAX_SEQ) == encode(MAX_SEQ, 0, VALUES)  # the hand-built layout is the real one
    for key in (None, KEY):
        for seq in (MAX_SEQ + 1, 2**63 + 12345, 2**64 - 1):
            assert reason(raw(seq, key=key), key) == "bad_seq"
        train = random_stream(seed=1)
        hold = make_estimator("hold-last").fit([train])
        frames = train.trial.frames  # plausible payloads (VALUES' +-1 m positions are outside the workspace)
        r = Receiver(StreamingEstimator(hold, capacity=8), key=key, insecure=key is None)
        for seq in (2**63, 2**64 - 1, MAX_SEQ):  # MAX_SEQ itself is valid on the wire, but far too early
            r.handle_datagram(raw(seq, key=key))
        assert dict(r.stats.rejected) == {"bad_seq": 2, "too_early": 1}
        r.handle_datagram(raw(0, frames[0], key=key))
        assert r.stats.on_time == 1 and r.stats.sequence_gaps == 0
        r.handle_datagram(raw(5, frames[5], key=key))
        assert r.stats.sequence_gaps == 4  # 1..4 never came
        r.expect_up_to(7)
        assert r.stats.sequence_gaps == 6  # nor 6, 7


def test_key_file(tmp_path) -> None:
    (tmp_path / "k").write_bytes(KEY + b"\n")
    (tmp_path / "k").chmod(0o600)  # a key others can read is refused (tests/runtime/test_key_file.py)
    assert load_key(tmp_path / "k") == KEY
    (tmp_path / "short").write_bytes(b"abc")
    with pytest.raises(ValueError, match="at least 16"):
        load_key(tmp_path / "short")
    with pytest.raises(ValueError, match="cannot read"):
        load_key(tmp_path / "missing")


def test_replay_window_accepts_once_and_rejects_old() -> None:
    w = ReplayWindow(size=8)
    for s in (5, 3, 9, 4):
        w.accept(s)
    for s in (5, 3, 9, 4):
        with pytest.raises(PacketError, match="replayed"):
            w.accept(s)
    w.accept(2)  # 9 - 2 = 7 < 8: still inside the window, unseen
    with pytest.raises(PacketError, match="too_old"):
        w.accept(1)  # 9 - 1 = 8: outside
    w.accept(100)  # a jump beyond the window size clears it
    w.accept(93)
    with pytest.raises(PacketError, match="too_old"):
        w.accept(92)
    with pytest.raises(PacketError, match="replayed"):
        w.accept(100)


def test_replay_window_matches_a_set_model() -> None:
    """Against the obvious (unbounded-memory) definition, on random sequences with repeats."""
    rng = np.random.default_rng(0)
    w, seen, highest = ReplayWindow(size=32), set(), -1
    for s in rng.integers(0, 400, 3000).tolist():
        expected = "ok" if s not in seen and (highest < 0 or s > highest - 32) else (
            "replayed" if s in seen and s > highest - 32 else "too_old")
        try:
            w.accept(s)
            got = "ok"
        except PacketError as exc:
            got = exc.reason
        assert got == expected, (s, highest)
        if got == "ok":
            seen.add(s)
            highest = max(highest, s)
