"""Several trials in one bag (``--trials-by``): by a gap in time, or by the dVRK console's
``/console/operator_present`` (Bool, or Joy as dVRK 2 publishes it), in a bag written here with rosbags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tests.recordings.helpers import path_at
from typer.testing import CliRunner

from tipcast.cli.main import app

RATE = 50.0
#: three trials of 4 s, 10 s apart (the operator away in between)
STARTS = (0.0, 14.0, 28.0)


def _write(path: Path, flag: str = "Bool") -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    M = ts.types

    def stamp(t: float):
        ns = int(round(t * 1e9))
        return ns, M["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    t = np.concatenate([s + np.arange(int(4 * RATE)) / RATE for s in STARTS])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        ftype = "std_msgs/msg/Bool" if flag == "Bool" else "sensor_msgs/msg/Joy"
        fconn = w.add_connection("/console/operator_present", ftype, typestore=ts)
        for s in STARTS:  # pressed just before the trial, released just after it
            for when, on in ((s - 0.05, True), (s + 4.05, False)):
                ns, st = stamp(max(when, 0.0))
                head = M["std_msgs/msg/Header"](stamp=st, frame_id="")
                buttons = np.array([int(on)], np.int32)
                msg = (M[ftype](data=on) if flag == "Bool" else
                       M[ftype](header=head, axes=np.zeros(0, np.float32), buttons=buttons))
                w.write(fconn, ns, ts.serialize_cdr(msg, ftype))
        pose_t = M["geometry_msgs/msg/PoseStamped"]
        for k, arm in enumerate(("PSM1", "PSM2")):
            conn = w.add_connection(f"/{arm}/measured_cp", pose_t.__msgtype__, typestore=ts)
            for ti, p in zip(t, path_at(t, k), strict=True):
                ns, st = stamp(ti)
                point = M["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])
                quat = M["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1)
                pose = M["geometry_msgs/msg/Pose"](position=point, orientation=quat)
                msg = pose_t(header=M["std_msgs/msg/Header"](stamp=st, frame_id="base"), pose=pose)
                w.write(conn, ns, ts.serialize_cdr(msg, pose_t.__msgtype__))
    return path


def _import(bag: Path, out: Path, *flags: str) -> dict:
    res = CliRunner().invoke(app, ["import", str(bag), "--out", str(out), "--user", "B", *flags])
    assert res.exit_code == 0, res.output
    return json.loads((out / "manifest.json").read_text())


@pytest.mark.parametrize("how,flag", [("gap:5", "Bool"), ("topic:/console/operator_present", "Bool"),
                                      ("topic:/console/operator_present", "Joy")])
def test_three_trials(tmp_path: Path, how: str, flag: str) -> None:
    bag = _write(tmp_path / "session", flag)
    doc = _import(bag, tmp_path / "ds", "--trials-by", how)
    assert [e["name"] for e in doc["trials"]] == ["session.t1", "session.t2", "session.t3"]
    assert [e["ticks"] for e in doc["trials"]] == [200, 200, 200]
    assert [round(e["t0_s"], 6) for e in doc["trials"]] == list(STARTS)
    assert {e["user"] for e in doc["trials"]} == {"B"} and doc["pauses"] == []


def test_without_it_the_gaps_are_pauses(tmp_path: Path) -> None:
    doc = _import(_write(tmp_path / "session"), tmp_path / "ds")
    assert [e["name"] for e in doc["trials"]] == ["session.s1", "session.s2", "session.s3"]
    assert len(doc["pauses"]) == 2


@pytest.mark.parametrize("how,words", [("gap:-1", "gap:S needs S > 0"), ("every:3", "expected gap:SECONDS"),
                                       ("topic:/nope", "no topic /nope"),
                                       ("topic:/PSM1/measured_cp", "expected one of std_msgs/msg/Bool")])
def test_bad_trials_by_is_one_line(tmp_path: Path, how: str, words: str) -> None:
    bag = _write(tmp_path / "session")
    res = CliRunner().invoke(app, ["import", str(bag), "--out", str(tmp_path / "ds"), "--trials-by", how])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], res.output
