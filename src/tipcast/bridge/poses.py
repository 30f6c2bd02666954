"""Poses from ROS 2 as bytes, decoded by hand, and the surgeon's frames built from them (no cyclonedds here).

``unpack_pose`` reads a ``geometry_msgs/PoseStamped`` from its XCDR1 bytes (what ``ddspy_take`` hands
over, encapsulation header included: the layout ``messages.PoseStampedPacker`` writes). It is the one
place where bytes from the DDS domain become numbers in tipcast, and anyone on the domain may publish
(docs/SECURITY.md): anything malformed, truncated, non-finite, beyond the physical bounds or not a unit
quaternion is ``None`` (the caller counts it as a drop), never an exception. Written by hand rather than
by cyclonedds' ``deserialize`` for that reason (its errors are whatever its parser raises) and for speed.

``PoseFrames`` keeps the latest pose of each arm and builds the 76-column frame the packets carry: the
arm's position, rotation matrix and linear velocity (from its own last two samples) in its PSM block
and its master block (a console's MTMR drives the PSM on the same side); a single arm's values are
copied into the other arm's blocks, as ``tipcast import`` does for a recording with one PSM.
"""

from __future__ import annotations

import math
import struct

from tipcast.kinematics.recordings.recording import BLOCKS
from tipcast.kinematics.schema import N_COLUMNS, PHYSICAL_BOUNDS, field

_HEAD = struct.Struct("<iII")  # stamp sec, nanosec, frame_id length (NUL included)
_BODY = struct.Struct("<7d")
MAX_FRAME_ID = 256  # a longer frame_id is refused (ROS 2's are a few bytes: "PSM1_base")
POSITION_LIMIT = PHYSICAL_BOUNDS["position"][0]
SIDES = ("left", "right")
#: a topic's first namespace (case-insensitive) -> tipcast's arm: the recordings' one table (dVRK: MTMR drives
#: PSM1, MTML PSM2), so a bag the patient records imports with its arms where they were
ARM_SIDE = {name: block.rsplit("_", 1)[1] for name, block in BLOCKS.items()}


Pose = tuple[int, tuple[float, float, float], tuple[float, float, float, float]]


def unpack_pose(data: bytes) -> Pose | None:
    """(stamp ns, position xyz, unit quaternion xyzw) of an XCDR1 PoseStamped, or None if it is not one."""
    if len(data) < 4 + _HEAD.size or data[:4] != b"\x00\x01\x00\x00":  # CDR little endian, XCDR1
        return None
    sec, nsec, n = _HEAD.unpack_from(data, 4)
    if not 0 < n <= MAX_FRAME_ID or nsec >= 1_000_000_000 or sec < 0:  # a time before 1970: corrupt
        return None
    end = 4 + _HEAD.size + n
    if end > len(data) or data[end - 1] != 0:
        return None
    start = end + (-(end - 4)) % 8  # the doubles are 8-aligned from the end of the encapsulation header
    if start + _BODY.size > len(data) or len(data) - start - _BODY.size > 7:  # RTPS pads to 4 bytes at most
        return None
    x, y, z, qx, qy, qz, qw = _BODY.unpack_from(data, start)
    if not all(math.isfinite(v) for v in (x, y, z, qx, qy, qz, qw)):
        return None
    if max(abs(x), abs(y), abs(z)) > POSITION_LIMIT:
        return None
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not 0.5 < norm < 1.5:  # the recordings' reader refuses the same (recording._check_finite)
        return None
    return sec * 1_000_000_000 + nsec, (x, y, z), (qx / norm, qy / norm, qz / norm, qw / norm)


def unpack_bool(data: bytes) -> bool | None:
    """A ``std_msgs/Bool`` from its XCDR1 bytes (one byte after the header, 0 or 1), or None."""
    if len(data) < 5 or len(data) > 8 or data[:4] != b"\x00\x01\x00\x00" or data[4] > 1:
        return None
    return data[4] == 1


def parse_ros_inputs(text: str) -> list[tuple[str, str]]:
    """``[left=|right=]TOPIC[,...]`` -> [(side, topic)]: one or two arms; the side defaults to the topic's
    first namespace (MTMR/PSM1 right, MTML/PSM2 left). A bad list is a ``ValueError`` saying why."""
    out: list[tuple[str, str]] = []
    for item in (x.strip() for x in text.split(",") if x.strip()):
        side, sep, topic = item.partition("=")
        if not sep:
            side, topic = ARM_SIDE.get(item.strip("/").split("/")[0].lower(), ""), item
            if not side:
                raise ValueError(f"cannot tell the arm of {item!r}: write left={item} or right={item}")
        if side not in SIDES or not topic.strip("/"):
            raise ValueError(f"expected [left=|right=]TOPIC, got {item!r}")
        out.append((side, topic.strip().lstrip("/")))
    if not 1 <= len(out) <= 2 or len({s for s, _ in out}) != len(out):
        raise ValueError(f"give one topic per arm, one or two arms: {text!r}")
    return out


def _matrix(q: tuple[float, float, float, float]) -> list[float]:
    """Row-major rotation matrix of a unit quaternion xyzw (the JIGSAWS rotation columns' order)."""
    x, y, z, w = q
    return [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]


class PoseFrames:
    """The latest pose of each arm and the frame built from them (see the module docstring)."""

    def __init__(self, sides: list[str]) -> None:
        self.sides = list(sides)
        self.latest: dict[str, tuple[int, tuple, tuple, list[float]]] = {}  # side -> (t, pos, quat, vel)
        self.accepted = 0
        self.dropped = 0

    def update(self, side: str, data: bytes, arrival_ns: int) -> bool:
        """Take one message's bytes for ``side``; False (and counted) when they are not a usable pose."""
        pose = unpack_pose(data)
        if pose is None:
            self.dropped += 1
            return False
        stamp, pos, quat = pose
        t = stamp if stamp > 0 else arrival_ns  # an unset stamp (0): the arrival time instead
        prev = self.latest.get(side)
        vel = [0.0, 0.0, 0.0]
        if prev is not None and t > prev[0]:
            dt = (t - prev[0]) / 1e9
            vel = [(a - b) / dt for a, b in zip(pos, prev[1], strict=True)]
            if max(abs(v) for v in vel) > PHYSICAL_BOUNDS["linear_velocity"][0]:
                vel = prev[3]  # a jump no tool makes (a restarted publisher): keep the last velocity
        elif prev is not None:
            vel = prev[3]
        self.latest[side] = (t, pos, quat, vel)
        self.accepted += 1
        return True

    @property
    def ready(self) -> bool:
        return all(s in self.latest for s in self.sides)

    def frame(self) -> list[float]:
        """The 76 values of a packet from the latest poses (``ready`` must be true)."""
        row = [0.0] * N_COLUMNS
        for side in SIDES:
            _, pos, quat, vel = self.latest[side if side in self.latest else self.sides[0]]
            rot = _matrix(quat)
            for block in (f"psm_{side}", f"master_{side}"):
                for name, values in (("position", pos), ("rotation", rot), ("linear_velocity", vel)):
                    cols = field(block, name)
                    row[cols] = list(values)
        return row


__all__ = ["ARM_SIDE", "PoseFrames", "parse_ros_inputs", "unpack_bool", "unpack_pose"]
