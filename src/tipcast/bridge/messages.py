"""ROS 2 message types declared once for cyclonedds, under their ROS 2 DDS type names.

A ROS 2 node with rmw_cyclonedds_cpp matches a DDS topic when the type *name* is the ROS 2 one
(``<pkg>::msg::dds_::<Msg>_``) and the bytes are its CDR: ROS 2 IDL types are @final and rmw_cyclonedds
writes XCDR1 (plain CDR, little endian, 4-byte encapsulation header 00 01 00 00). @appendable (the
cyclonedds Python default) would add XCDR2 delimiters that ROS 2 does not read, hence ``@final`` on every
type and ``DataRepresentation(XCDR1)`` on the writers (``tipcast.bridge.ros``). The golden test compares
these bytes with rosbags' ROS 2 CDR serialisation of the same messages.

Field names and order are those of the .msg files (std_msgs, geometry_msgs, builtin_interfaces of ROS 2
Humble/Jazzy; the same since Foxy).

Written by hand because no package on PyPI ships the ROS 2 message types for cyclonedds-python without a
ROS install (the IDL compiler needs the .idl files of a ROS distribution).
"""

# no `from __future__ import annotations`: cyclonedds resolves the field types from the class itself

import struct
from dataclasses import dataclass, field

import cyclonedds.idl.types as t
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final


@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@final
@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@final
@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@final
@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@final
@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@final
@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@final
@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: t.uint32 = 0
    stride: t.uint32 = 0


@final
@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: t.sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: t.uint32 = 0


@final
@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: t.sequence[t.float64] = field(default_factory=list)


@final
@dataclass
class UInt8MultiArray(IdlStruct, typename="std_msgs::msg::dds_::UInt8MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: t.sequence[t.uint8] = field(default_factory=list)


@final
@dataclass
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    data: bool = False


#: ROS 2 name (as rosbags and ``ros2 topic`` spell it) of each declared type
ROS_NAMES = {
    Time: "builtin_interfaces/msg/Time", Header: "std_msgs/msg/Header", Point: "geometry_msgs/msg/Point",
    Quaternion: "geometry_msgs/msg/Quaternion", Pose: "geometry_msgs/msg/Pose",
    PoseStamped: "geometry_msgs/msg/PoseStamped", MultiArrayDimension: "std_msgs/msg/MultiArrayDimension",
    MultiArrayLayout: "std_msgs/msg/MultiArrayLayout", Float64MultiArray: "std_msgs/msg/Float64MultiArray",
    UInt8MultiArray: "std_msgs/msg/UInt8MultiArray", Bool: "std_msgs/msg/Bool",
}


def cdr(msg: IdlStruct) -> bytes:
    """The XCDR1 serialisation of ``msg``: what a tipcast writer (``DataRepresentation(XCDR1)``) sends.
    (``DataWriter.write`` then pads the payload with zeros to a multiple of 4 bytes, as RTPS requires; a
    reader ignores the padding.)"""
    return msg.serialize(use_version_2=False)


class PoseStampedPacker:
    """XCDR1 bytes of a PoseStamped with a fixed frame_id, by one ``struct.pack`` (~1 µs instead of the
    ~22 µs of cyclonedds' generic Python serialiser: it is on the 1 kHz tick path). Written by hand for that
    reason only; the golden test checks its bytes against both cyclonedds' serialiser and rosbags'.

    Layout (little endian, offsets from the end of the 4-byte encapsulation header 00 01 00 00): int32 sec,
    uint32 nanosec, uint32 len(frame_id) + 1, the frame_id bytes and a NUL, zero padding to 8 bytes, then
    7 float64 (position xyz, orientation xyzw).
    """

    def __init__(self, frame_id: str) -> None:
        name = frame_id.encode("utf-8") + b"\0"
        pad = -(12 + len(name)) % 8
        self._struct = struct.Struct(f"<4siII{len(name)}s{pad}x7d")
        self._name = name

    def pack(self, stamp_ns: int, position: list[float], orientation: list[float]) -> bytes:
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return self._struct.pack(b"\x00\x01\x00\x00", sec, nsec, len(self._name), self._name,
                                 *position, *orientation)


__all__ = ["ROS_NAMES", "Bool", "Float64MultiArray", "Header", "MultiArrayDimension", "MultiArrayLayout",
           "Point",
            "Pose", "PoseStamped", "PoseStampedPacker", "Quaternion", "Time", "UInt8MultiArray", "cdr"]
