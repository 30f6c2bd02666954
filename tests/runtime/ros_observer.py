"""An outside observer of tipcast's ROS 2 topics: plain cyclonedds, NO tipcast import (run as a script).

It declares geometry_msgs/PoseStamped by its ROS 2 DDS name, as any ROS 2 node with rmw_cyclonedds would
see it, subscribes with ROS 2's default QoS on ``ROS_DOMAIN_ID`` (Cyclone reads ``CYCLONEDDS_URI``
itself), and prints one JSON summary line: samples, rate, finite positions, the first and last samples.

    python tests/runtime/ros_observer.py --topic rt/PSM1/servo_cp --seconds 10 [--expect N] [--out F]
"""

# no `from __future__ import annotations`: cyclonedds resolves the field types from the class itself

import argparse
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass

import cyclonedds.idl.types as t
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32
    nanosec: t.uint32


@final
@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@final
@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64
    y: t.float64
    z: t.float64


@final
@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64
    y: t.float64
    z: t.float64
    w: t.float64


@final
@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@final
@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--topic", default="rt/PSM1/servo_cp")
    ap.add_argument("--seconds", type=float, default=10.0, help="stop after this long")
    ap.add_argument("--idle", type=float, default=0.0, help="stop after this long without a sample, once "
                    "one was received (0: never)")
    ap.add_argument("--expect", type=int, default=0, help="stop after this many samples (0: never)")
    ap.add_argument("--out", default=None, help="write the summary here too")
    args = ap.parse_args()
    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
              Policy.History.KeepLast(10))
    reader = DataReader(dp, Topic(dp, args.topic, PoseStamped, qos=qos), qos=qos)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))  # stop early, still print the summary
    print("observer ready", file=sys.stderr, flush=True)
    arrivals, stamps, first, last, finite, frames = [], [], None, None, 0, set()
    end = time.monotonic() + args.seconds
    while time.monotonic() < end and not stop and not (args.expect and len(arrivals) >= args.expect):
        if args.idle and arrivals and time.monotonic() - arrivals[-1] > args.idle:
            break
        for s in reader.take(N=256):
            if not isinstance(s, PoseStamped):  # an InvalidSample: the writer went away
                continue
            p = s.pose.position
            arrivals.append(time.monotonic())
            stamps.append(s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec)
            finite += all(math.isfinite(v) for v in (p.x, p.y, p.z))
            frames.add(s.header.frame_id)
            last = [p.x, p.y, p.z]
            first = first or last
        time.sleep(0.002)
    span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else 0.0
    stamp_span = stamps[-1] - stamps[0] if len(stamps) > 1 else 0.0
    doc = {"topic": args.topic, "samples": len(arrivals), "finite": finite,
           "rate_hz": (len(arrivals) - 1) / span if span > 0 else 0.0,
           "stamp_rate_hz": (len(stamps) - 1) / stamp_span if stamp_span > 0 else 0.0,
           "frame_ids": sorted(frames), "first": first, "last": last,
           "tipcast_imported": any(m.split(".")[0] == "tipcast" for m in sys.modules)}
    print(json.dumps(doc), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(doc, f)


if __name__ == "__main__":
    main()
