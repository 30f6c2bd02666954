"""Everything of the optional extra ``tipcast[ros]`` in one import: the ROS 2 sink (cyclonedds) and the bag
recorder (rosbags). ``cli.patient`` imports this module only when --ros or --record asks for it."""

from tipcast.bridge.record import BagRecorder
from tipcast.bridge.ros import RosConfig, RosSink

__all__ = ["BagRecorder", "RosConfig", "RosSink"]
