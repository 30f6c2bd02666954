"""The ROS 2 transport: golden CDR bytes against rosbags, and a separate plain-cyclonedds process receiving.

Skipped with a reason when the ``ros`` extra (cyclonedds, rosbags) is not installed.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from tests.runtime import dds
from tests.runtime.dds import need_dds, start_observer

need_dds()
rosbags_typesys = pytest.importorskip("rosbags.typesys",
                                      reason="rosbags not installed (pip install tipcast[ros])")
dds_env = dds.dds_env  # the fixture

from tipcast.bridge import messages as m  # noqa: E402  (after the skips: needs cyclonedds)
from tipcast.bridge.ros import RosSink, domain_id  # noqa: E402
from tipcast.bridge.sinks import TickOut  # noqa: E402

TS = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_HUMBLE)


def _ros(name: str, **kw: object) -> object:
    return TS.types[name](**kw)


def _ros_pose(stamp_ns: int, frame_id: str, pos: list[float], quat: list[float]) -> object:
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    header = _ros("std_msgs/msg/Header", stamp=_ros("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec),
                  frame_id=frame_id)
    pose = _ros("geometry_msgs/msg/Pose",
                position=_ros("geometry_msgs/msg/Point", x=pos[0], y=pos[1], z=pos[2]),
                orientation=_ros("geometry_msgs/msg/Quaternion", x=quat[0], y=quat[1], z=quat[2], w=quat[3]))
    return _ros("geometry_msgs/msg/PoseStamped", header=header, pose=pose)


def _rosbags_cdr(msg: object) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))  # type: ignore[attr-defined]


def _tick(rng: np.random.Generator, frame_tick: bool = True) -> TickOut:
    q = rng.normal(size=(2, 4))
    return TickOut(t_s=1.25, stamp_ns=1_766_400_000_123_456_789, seq=37, frame_tick=frame_tick,
                   received=True, estimate=rng.normal(size=6), radius=np.array([0.002, np.inf]),
                   command=rng.normal(size=6), state=np.array([1, 3], dtype=np.int8),
                   rotation=q / np.linalg.norm(q, axis=1, keepdims=True))


@pytest.mark.parametrize("frame_id", ["", "a", "PSM1_base", "PSM12_base", "long/frame_name_x"])
def test_pose_bytes_equal_rosbags_and_cyclonedds(frame_id: str) -> None:
    rng = np.random.default_rng(len(frame_id))
    pos, quat, stamp = rng.normal(size=3).tolist(), rng.normal(size=4).tolist(), 1_766_400_000_987_654_321
    packed = m.PoseStampedPacker(frame_id).pack(stamp, pos, quat)
    sec, nsec = divmod(stamp, 1_000_000_000)
    dds = m.PoseStamped(m.Header(m.Time(sec, nsec), frame_id),
                        m.Pose(m.Point(*pos), m.Quaternion(*quat)))
    assert packed == m.cdr(dds) == _rosbags_cdr(_ros_pose(stamp, frame_id, pos, quat))
    assert packed[:4] == b"\x00\x01\x00\x00"  # CDR little endian = XCDR1, what ROS 2 writes


def test_sink_publishes_rosbags_bytes(dds_env: dict[str, str]) -> None:
    sink = RosSink()
    tick = _tick(np.random.default_rng(0))
    for arm, data, (lo, hi) in zip(sink.config.arms, sink.pose_bytes(tick), [(0, 3), (3, 6)], strict=True):
        ros = _ros_pose(tick.stamp_ns, f"{arm}_base", tick.command[lo:hi].tolist(),
                        tick.rotation[lo // 3].tolist())
        assert data == _rosbags_cdr(ros)
    sink.close()


def test_array_and_bool_messages_equal_rosbags() -> None:
    dims = [m.MultiArrayDimension("arm", 2, 6), m.MultiArrayDimension("xyz", 3, 3)]
    f64 = m.Float64MultiArray(m.MultiArrayLayout(dims, 0), [0.1, -2.5, np.inf, 3.0, 4.0, 5.0])
    u8 = m.UInt8MultiArray(m.MultiArrayLayout(dims[:1], 0), [1, 3])
    ros_dims = [_ros("std_msgs/msg/MultiArrayDimension", label=d.label, size=d.size, stride=d.stride)
                for d in dims]
    ros_f64 = _ros("std_msgs/msg/Float64MultiArray",
                   layout=_ros("std_msgs/msg/MultiArrayLayout", dim=ros_dims, data_offset=0),
                   data=np.array(f64.data))
    ros_u8 = _ros("std_msgs/msg/UInt8MultiArray",
                  layout=_ros("std_msgs/msg/MultiArrayLayout", dim=ros_dims[:1], data_offset=0),
                  data=np.array([1, 3], dtype=np.uint8))
    assert m.cdr(f64) == _rosbags_cdr(ros_f64)
    assert m.cdr(u8) == _rosbags_cdr(ros_u8)
    for value in (True, False):
        assert m.cdr(m.Bool(value)) == _rosbags_cdr(_ros("std_msgs/msg/Bool", data=value))
    assert set(m.ROS_NAMES.values()) <= set(TS.types)  # every declared type is a real ROS 2 type


def test_domain_id_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert domain_id() == 0
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert domain_id() == 42
    for bad in ("x", "-1", "300"):
        monkeypatch.setenv("ROS_DOMAIN_ID", bad)
        with pytest.raises(ValueError, match="ROS_DOMAIN_ID"):
            domain_id()


def test_separate_plain_cyclonedds_process_receives(dds_env: dict[str, str], tmp_path) -> None:
    """The observer declares PoseStamped by its ROS 2 name itself, with ROS 2's default QoS, and imports no
    tipcast code; it receives what the sink publishes, value for value."""
    proc = start_observer(dds_env, "rt/PSM1/servo_cp", seconds=20.0, idle=1.0)
    sink = RosSink()
    writer = sink._poses[1]  # PSM1: the right arm
    deadline = time.monotonic() + 10.0
    while not writer.get_matched_subscriptions() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert writer.get_matched_subscriptions(), "the observer's reader never matched the writer"
    rng = np.random.default_rng(1)
    n = 200
    for i in range(n):
        tick = _tick(rng, frame_tick=i % 10 == 0)
        sink.publish(tick)
        sink.flush()
        time.sleep(0.002)
    last = tick.command[3:6].tolist()
    sink.close()
    out, err = proc.communicate(timeout=30)
    doc = json.loads(out.strip().splitlines()[-1])
    assert not doc["tipcast_imported"]
    assert doc["samples"] >= 0.9 * n, doc  # RELIABLE; KEEP_LAST 10 may drop a few if the observer stalls
    assert doc["finite"] == doc["samples"]
    assert doc["frame_ids"] == ["PSM1_base"]
    assert doc["last"] == last


def test_operator_present_is_read_from_its_topic(dds_env: dict[str, str]) -> None:
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from tipcast.bridge.ros import ROS_DEFAULT_QOS, RosConfig

    sink = RosSink(RosConfig(operator_topic="console/operator_present"))
    assert sink.poll_operator() is None  # nothing heard yet
    dp = sink.participant
    writer = DataWriter(dp, Topic(dp, "rt/console/operator_present", m.Bool, qos=ROS_DEFAULT_QOS),
                        qos=ROS_DEFAULT_QOS)
    for value in (False, True, False):
        writer.write(m.Bool(value))
        deadline = time.monotonic() + 5.0
        while sink.poll_operator() is not value and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sink.operator_present is value
    sink.close()


def test_a_refused_write_is_counted_and_the_loop_goes_on(dds_env: dict[str, str], monkeypatch) -> None:
    """A RELIABLE writer that times out (a slow reader's acks) must not stop the patient: counted instead."""
    from cyclonedds.core import DDSException

    import tipcast.bridge.ros as ros

    sink = RosSink()
    tick = _tick(np.random.default_rng(1))
    sink.publish(tick)
    sink.flush()
    assert sink.write_failures == 0
    monkeypatch.setattr(ros, "ddspy_write", lambda ref, data: -1)

    def refuse(self, msg):  # noqa: ANN001, ANN202
        raise DDSException(-10, "timeout")

    monkeypatch.setattr(ros.DataWriter, "write", refuse)
    sink.publish(tick)  # both servo_cp refused
    sink.flush()  # estimate, bound, state refused
    assert sink.write_failures == 5
    sink.close()
