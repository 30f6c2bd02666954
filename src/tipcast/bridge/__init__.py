"""The robot bridge: ``tipcast patient`` / ``tipcast surgeon`` as two programs, and where the commands go.

- ``sinks``: the ``Sink`` interface (publish one tick) and the file sinks (JSON lines, CSV, none);
- ``live``: the patient's pipeline per tick (receive checks, estimate, bound, governor), a watchdog, and
  the rejoin after a restart (the governor resumes from the last command written to a snapshot);
- ``patient`` / ``surgeon``: the two loops (UDP, the ``runtime.packet`` format, a monotonic clock);
- ``ros`` (``pip install tipcast[ros]``): ROS 2 / CRTK topics over DDS with cyclonedds, and
  ``record``: the patient's run as a ROS 2 bag (rosbags). Nothing in ``tipcast`` outside ``cli.patient``
  imports these two, and this ``__init__`` does not either, so the core never needs cyclonedds.
"""

from tipcast.bridge.sinks import CsvSink, JsonlSink, NullSink, Sink, TickOut

__all__ = ["CsvSink", "JsonlSink", "NullSink", "Sink", "TickOut"]
