"""A console's pose topic for the tests: plain cyclonedds, NO tipcast import (run as a script).

Publishes ``geometry_msgs/PoseStamped`` (the observer's declarations) on ``--topic`` at ``--rate`` Hz for
``--seconds``: position ``(0.01 i, 0.02, 0.03)`` metres at message i, identity orientation, the header
stamped with the wall clock, ROS 2's default QoS on ``ROS_DOMAIN_ID``.

    python tests/runtime/ros_pose_publisher.py --topic rt/MTMR/measured_cp --rate 100 --seconds 5
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # the observer's types (run with -I)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402
from ros_observer import Header, Point, Pose, PoseStamped, Quaternion, Time  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--topic", default="rt/MTMR/measured_cp")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--wait", type=float, default=5.0, help="wait this long for a subscriber first")
    args = ap.parse_args()
    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
              Policy.History.KeepLast(10), Policy.DataRepresentation(use_cdrv0_representation=True))
    writer = DataWriter(dp, Topic(dp, args.topic, PoseStamped, qos=qos), qos=qos)
    print("publisher ready", file=sys.stderr, flush=True)
    deadline = time.monotonic() + args.wait
    while not writer.get_matched_subscriptions() and time.monotonic() < deadline:
        time.sleep(0.01)
    t0 = time.monotonic()
    i = 0
    while time.monotonic() - t0 < args.seconds:
        ns = time.time_ns()
        msg = PoseStamped(Header(Time(ns // 10**9, ns % 10**9), "MTMR"),
                          Pose(Point(0.01 * (i % 100), 0.02, 0.03), Quaternion(0.0, 0.0, 0.0, 1.0)))
        writer.write(msg)
        i += 1
        time.sleep(max(0.0, t0 + i / args.rate - time.monotonic()))
    print(f"published {i}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
