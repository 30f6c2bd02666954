"""The bulk MCAP reader gives rosbags' own messages, byte for byte, in the same order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tests.recordings.helpers import path_at, write_bag

from tipcast.kinematics.recordings.mcap_fast import read_mcap


def test_bulk_reader_equals_rosbags(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    t = np.arange(3000) / 500.0
    bag = write_bag(tmp_path / "b", t, {"PSM1": path_at(t), "PSM2": path_at(t, 1)})
    bulk = read_mcap(next(bag.glob("*.mcap")))
    with AnyReader([bag]) as reader:
        for conn in reader.connections:
            pairs = [(log, raw) for _c, log, raw in reader.messages(connections=[conn])]
            logs, raws = [p[0] for p in pairs], [p[1] for p in pairs]
            got_logs, got = bulk[conn.topic].arrays()
            assert list(got_logs) == list(logs)
            assert [r.tobytes() for r in got] == list(raws)


def test_not_mcap_is_none(tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    assert read_mcap(tmp_path / "x.mcap") is None


def test_chunk_by_chunk_decoding_equals_the_per_message_decoder(tmp_path: Path, monkeypatch) -> None:
    """``Topic.decoded`` (each chunk decoded and freed) gives what rosbags' own decoder gives, over several
    chunks (20,000 messages a topic: ~1.6 MB, more than one of rosbag2's 1 MB chunks)."""
    from tipcast.kinematics.recordings import bag as bag_module

    t = np.arange(20_000) / 1000.0
    bag = write_bag(tmp_path / "b", t, {"PSM1": path_at(t), "PSM2": path_at(t, 1)})
    chunks = [len(p) for p in read_mcap(next(bag.glob("*.mcap")))["/PSM1/measured_cp"]._parts]
    assert len(chunks) > 1
    fast, _ = bag_module.read_bag(bag)
    monkeypatch.setattr(bag_module, "_bulk_mcap", lambda path: None)  # rosbags' reader ...
    monkeypatch.setattr(bag_module, "_fast", lambda *args: None)  # ... and its decoder, message by message
    slow, _ = bag_module.read_bag(bag)
    for arm in ("PSM1", "PSM2"):
        np.testing.assert_array_equal(fast[arm].t, slow[arm].t)
        for name in ("position", "orientation"):
            np.testing.assert_array_equal(fast[arm].fields[name], slow[arm].fields[name])
    np.testing.assert_array_equal(fast["PSM1"].fields["position"], path_at(t))
