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
