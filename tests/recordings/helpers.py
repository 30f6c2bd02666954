"""Tiny recordings for the tests: a smooth two-arm path sampled at any times, written as CSV or a bag."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def path_at(t: np.ndarray, arm: int = 0) -> np.ndarray:
    """(n, 3) a smooth tool-tip path in metres (a slow Lissajous curve, ~2 cm across)."""
    return np.column_stack([0.05 + 0.01 * np.sin(1.3 * t + arm), 0.04 + 0.01 * np.cos(0.7 * t),
                            -0.02 + 0.005 * np.sin(2.1 * t + 2 * arm)])


def write_csv(path: Path, t: np.ndarray, arms: dict[str, np.ndarray], header: bool = True, sep: str = ",",
              time_name: str = "t") -> Path:
    cols = [time_name] + [f"{a}_{c}" for a in arms for c in "xyz"]
    data = np.column_stack([t, *arms.values()])
    lines = [sep.join(cols)] if header else []
    lines += [sep.join(repr(float(v)) for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_bag(path: Path, t: np.ndarray, arms: dict[str, np.ndarray], storage: str = "mcap",
              extra_string_topic: bool = False) -> Path:
    """A ROS 2 bag (``storage`` mcap or sqlite3) or, for a ``.bag`` path, a ROS 1 bag of PoseStamped."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = path.suffix == ".bag"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    M = ts.types
    pose_t = M["geometry_msgs/msg/PoseStamped"]
    if ros1:
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
    with writer as w:
        if extra_string_topic:
            conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
            msg = M["std_msgs/msg/String"](data="hello")
            w.write(conn, 1, ts.serialize_ros1(msg, "std_msgs/msg/String") if ros1
                    else ts.serialize_cdr(msg, "std_msgs/msg/String"))
        for arm, pos in arms.items():
            conn = w.add_connection(f"/{arm}/measured_cp", pose_t.__msgtype__, typestore=ts)
            for ti, p in zip(t, pos, strict=True):
                ns = int(round(ti * 1e9))
                stamp = M["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
                head = (M["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="base") if ros1
                        else M["std_msgs/msg/Header"](stamp=stamp, frame_id="base"))
                point = M["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])
                quat = M["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1)
                msg = pose_t(header=head, pose=M["geometry_msgs/msg/Pose"](position=point, orientation=quat))
                serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
                raw = serialize(msg, pose_t.__msgtype__)
                w.write(conn, ns, raw)
    return path
