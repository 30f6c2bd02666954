"""The robot bridge: ``tipcast patient`` / ``tipcast surgeon`` as two programs, and where the commands go.

- ``sinks``: the ``Sink`` interface (publish one tick) and the file sinks (JSON lines, CSV, none);
- ``live``: the patient's pipeline per tick (receive checks, estimate, bound, governor), a watchdog, and
  the rejoin after a restart (the governor resumes from the last command written to a snapshot);
- ``patient`` / ``surgeon``: the two loops (UDP, the ``runtime.packet`` format, a monotonic clock);
- ``inputs``: what the surgeon sends (a JIGSAWS root, an imported dataset, a bag, a recording; the trial);
- ``poses``: ROS 2 poses and Bools decoded from their bytes by hand (a malformed one is a counted drop),
  and the surgeon's frames built from live poses; ``realtime``: what a 1 kHz loop asks of the process;
- ``ros`` (``pip install tipcast[ros]``): ROS 2 / CRTK topics over DDS with cyclonedds, ``rosinput``: the
  surgeon's live pose topics, and ``record``: the patient's run as a ROS 2 bag (rosbags). Nothing in
  ``tipcast`` outside ``cli.patient_run`` / ``cli.surgeon_run`` imports these, and this ``__init__`` does
  not either, so the core never needs cyclonedds.
"""

from tipcast.bridge.sinks import CsvSink, JsonlSink, NullSink, Sink, TickOut

__all__ = ["CsvSink", "JsonlSink", "NullSink", "Sink", "TickOut"]
