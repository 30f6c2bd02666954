"""ROS 2 / CRTK over DDS (cyclonedds, ``pip install tipcast[ros]``): the patient's ticks as ROS 2 topics.

What a ROS 2 graph sees (DDS topic names carry ROS 2's ``rt/`` prefix; ``ros2 topic list`` drops it):

=========================  ===============================  ==============================================
topic                      type                             content, per tick
=========================  ===============================  ==============================================
``/PSM1/servo_cp``         geometry_msgs/msg/PoseStamped    the governed command of the right arm (dVRK:
                                                            MTMR drives PSM1), metres; orientation from
                                                            the last received frame's rotation
``/PSM2/servo_cp``         geometry_msgs/msg/PoseStamped    the same for the left arm
``/tipcast/estimate``      std_msgs/msg/Float64MultiArray   the estimate, 6 values [left xyz, right xyz]
                                                            (only on ticks that ran the pipeline)
``/tipcast/bound``         std_msgs/msg/Float64MultiArray   the bound's radius per arm [left, right], m;
                                                            inf before the first packet
``/tipcast/state``         std_msgs/msg/UInt8MultiArray     the governor's state per arm [left, right], codes
                                                            of ``tipcast.safety.STATES`` (0 waiting,
                                                            1 tracking, 2 predicting, 3 holding, 4 rejoining)
=========================  ===============================  ==============================================

Header stamp: the wall clock at the tick (what ROS 2 nodes stamp with); frame_id ``<arm>_base``.
QoS as ROS 2's default profile (rmw_qos_profile_default): RELIABLE, VOLATILE, KEEP_LAST 10. The domain
is ``ROS_DOMAIN_ID`` (default 0) and Cyclone reads its configuration (interfaces, peers, ...) from
``CYCLONEDDS_URI`` itself, as rmw_cyclonedds_cpp does, so both sides of a ROS 2 graph agree.

Plain DDS is unauthenticated: anyone on the domain can read these topics or publish on them
(docs/SECURITY.md).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

# the C write under DataWriter.write and the C take under DataReader.take (see RosSink)
from cyclonedds._clayer import ddspy_take, ddspy_write
from cyclonedds.core import DDSException, InstanceState, Policy, Qos, SampleState, ViewState
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from tipcast.bridge.messages import (
    Bool,
    Float64MultiArray,
    MultiArrayDimension,
    MultiArrayLayout,
    PoseStamped,
    PoseStampedPacker,
    UInt8MultiArray,
)
from tipcast.bridge.poses import unpack_bool
from tipcast.bridge.sinks import TickOut

#: ROS 2's default QoS (rmw_qos_profile_default) plus XCDR1, the representation ROS 2 reads
ROS_DEFAULT_QOS = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
                      Policy.History.KeepLast(10),
                      Policy.DataRepresentation(use_cdrv0_representation=True))


def domain_id() -> int:
    """``ROS_DOMAIN_ID`` (0 when unset), as ROS 2 reads it; anything else is one clear error."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID={text!r} is not an integer") from None
    if not 0 <= value <= 232:  # ROS 2's documented range (DDS port arithmetic)
        raise ValueError(f"ROS_DOMAIN_ID={value} is outside 0..232")
    return value


@dataclass(frozen=True)
class RosConfig:
    """Which CRTK arm names get tipcast's left and right arm, and tipcast's own topic prefix."""

    arms: tuple[str, str] = ("PSM2", "PSM1")  # (left, right): dVRK's MTML drives PSM2, MTMR PSM1
    prefix: str = "tipcast"
    operator_topic: str | None = None  # e.g. "console/operator_present": subscribe it (see RosSink)
    measured: bool = False  # subscribe each arm's <arm>/measured_cp, the robot's own pose (see RosSink)


def topic_name(name: str) -> str:
    """The DDS topic of a ROS 2 topic: ``rt/`` + the name without its leading slash."""
    return "rt/" + name.lstrip("/")


IDENTITY = [0.0, 0.0, 0.0, 1.0]
ANY_SAMPLE = SampleState.Any | ViewState.Any | InstanceState.Any
TAKE = 64  # samples taken per reader and poll


def take_raw(reader: DataReader) -> list[bytes] | None:
    """The XCDR1 bytes of the samples waiting in ``reader`` (None on a DDS error: the caller counts it).
    Raw, not ``DataReader.take``: tipcast decodes what others publish itself (``poses``), so that a
    malformed message is a counted drop and never an exception in the patient's loop."""
    got = ddspy_take(reader._ref, ANY_SAMPLE, TAKE)
    if isinstance(got, int):
        return None
    return [data for data, info in got if info.valid_data]


class RosSink:
    """Publishes each tick on the CRTK and tipcast topics above (one DomainParticipant).

    ``publish`` (on the tick path) writes the two servo_cp poses: packed by ``PoseStampedPacker`` and
    handed to Cyclone's C writer directly (``ddspy_write``, what ``DataWriter.write`` calls after its own
    ~22 µs Python serialisation). ``flush`` (between ticks) writes tipcast's estimate, bound and state of
    a tick that ran the pipeline, with the ordinary ``DataWriter.write``.
    """

    def __init__(self, config: RosConfig | None = None, participant: DomainParticipant | None = None) -> None:
        self.config = config or RosConfig()
        self.participant = participant or DomainParticipant(domain_id())
        dp, q = self.participant, ROS_DEFAULT_QOS
        self._poses = [DataWriter(dp, Topic(dp, topic_name(f"{arm}/servo_cp"), PoseStamped, qos=q), qos=q)
                       for arm in self.config.arms]
        self.packers = [PoseStampedPacker(f"{arm}_base") for arm in self.config.arms]
        pre = self.config.prefix

        def writer(name: str, kind: type) -> DataWriter:
            return DataWriter(dp, Topic(dp, topic_name(f"{pre}/{name}"), kind, qos=q), qos=q)

        self._estimate = writer("estimate", Float64MultiArray)
        self._bound = writer("bound", Float64MultiArray)
        self._state = writer("state", UInt8MultiArray)
        arms = MultiArrayLayout([MultiArrayDimension("arm", 2, 2)], 0)
        self._estimate_msg = Float64MultiArray(MultiArrayLayout([MultiArrayDimension("arm", 2, 6),
                                                                 MultiArrayDimension("xyz", 3, 3)], 0), [])
        self._bound_msg = Float64MultiArray(arms, [])
        self._state_msg = UInt8MultiArray(arms, [])
        self._pending: TickOut | None = None
        self._reader = None
        self.operator_present: bool | None = None  # None: not subscribed, or nothing heard yet
        self.dropped = 0  # messages read from the domain that were not a usable Bool / PoseStamped
        # writes Cyclone refused (a RELIABLE writer that timed out waiting for a slow reader's acks): counted,
        # never raised, since an exception here would stop the live loop and the robot's command stream
        self.write_failures = 0
        if self.config.operator_topic:
            topic = Topic(dp, topic_name(self.config.operator_topic), Bool, qos=q)
            self._reader = DataReader(dp, topic, qos=q)
        measured_arms = self.config.arms if self.config.measured else ()
        self._measured = [DataReader(dp, Topic(dp, topic_name(f"{arm}/measured_cp"), PoseStamped, qos=q),
                                     qos=q) for arm in measured_arms]

    def pose_bytes(self, tick: TickOut) -> list[bytes]:
        """The XCDR1 bytes of the tick's two PoseStamped (what goes on the wire; the golden test's input)."""
        c = tick.command.tolist()
        out = []
        for a, packer in enumerate(self.packers):
            q = IDENTITY if tick.rotation is None else tick.rotation[a].tolist()
            out.append(packer.pack(tick.stamp_ns, c[3 * a:3 * a + 3], q))
        return out

    def publish(self, tick: TickOut) -> None:
        for writer, data in zip(self._poses, self.pose_bytes(tick), strict=True):
            if ddspy_write(writer._ref, data) < 0:
                self.write_failures += 1
        if tick.frame_tick:
            self._pending = tick

    def flush(self) -> None:
        """Between ticks: the estimate, bound and state of the last tick that ran the pipeline."""
        tick, self._pending = self._pending, None
        if tick is None:
            return
        self._estimate_msg.data = tick.estimate.tolist()
        self._bound_msg.data = tick.radius.tolist()
        self._state_msg.data = [int(s) for s in tick.state]
        for writer, msg in ((self._estimate, self._estimate_msg), (self._bound, self._bound_msg),
                            (self._state, self._state_msg)):
            try:
                writer.write(msg)
            except DDSException:
                self.write_failures += 1

    def subscribers(self) -> int:
        """How many readers the servo_cp writers are matched with (the fewer of the two)."""
        return min(len(w.get_matched_subscriptions()) for w in self._poses) if self._poses else 0

    def poll_operator(self) -> bool | None:
        """The last ``operator_present`` heard (None if never): read between ticks, off the tick path."""
        if self._reader is not None:
            for data in take_raw(self._reader) or []:
                value = unpack_bool(data)
                if value is None:
                    self.dropped += 1
                else:
                    self.operator_present = value
        return self.operator_present

    def poll_measured(self) -> list[tuple[int, bytes]]:
        """(arm index 0 left / 1 right, XCDR1 bytes) of each ``measured_cp`` sample since the last poll
        (the patient decodes, records and compares them, between ticks)."""
        out = []
        for a, reader in enumerate(self._measured):
            out += [(a, data) for data in take_raw(reader) or []]
        return out

    def close(self) -> None:
        self.flush()
        # cyclonedds deletes the entities with the participant when it is garbage collected
        self._poses, self._reader, self._measured = [], None, []


__all__ = ["ROS_DEFAULT_QOS", "RosConfig", "RosSink", "domain_id", "topic_name"]
