"""``tipcast patient --measured`` (issue 30, item 2): the robot's own ``PSMn/measured_cp``, published by a
plain-cyclonedds process, is recorded in the bag and compared with the command in the summary."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tests.runtime.bridge_helpers import free_port, key_file, surgeon_thread, synthetic
from tests.runtime.dds import dds_env  # noqa: F401  (a fixture)

from tipcast.bridge.live import LivePipeline
from tipcast.bridge.patient import Patient, PatientConfig
from tipcast.bridge.sinks import FanOut

PUBLISHER = Path(__file__).with_name("ros_pose_publisher.py")


@pytest.mark.slow  # DDS discovery and a few seconds on the patient's clock
def test_measured_cp_is_recorded_and_compared(dds_env: dict[str, str], tmp_path: Path) -> None:  # noqa: F811
    pytest.importorskip("rosbags", reason="rosbags not installed (pip install tipcast[ros])")
    from tipcast.bridge.record import BagRecorder
    from tipcast.bridge.ros import RosConfig, RosSink

    model, trial = synthetic(tmp_path / "pipeline")
    _, key = key_file(tmp_path)
    port = free_port()
    sink = RosSink(RosConfig(measured=True))
    recorder = BagRecorder(tmp_path / "run.mcap")
    pub = subprocess.Popen([sys.executable, "-I", str(PUBLISHER), "--topic", "rt/PSM1/measured_cp",
                            "--rate", "100", "--seconds", "3"], env=dds_env, stderr=subprocess.PIPE,
                           text=True)
    assert pub.stderr is not None and "publisher ready" in pub.stderr.readline()
    thread, _ = surgeon_thread(trial.frames[:120], port, key, None, delay_s=0.3)
    try:
        patient = Patient(PatientConfig(port=port, rate_hz=100.0, seconds=4.0),
                          LivePipeline(model.load(), key), FanOut([sink]), recorder=recorder,
                          measured=sink.poll_measured)
        summary = patient.run()
    finally:
        recorder.close()
        thread.join(timeout=30)
        pub.wait(timeout=30)
    m = summary["measured"]
    assert m["dropped"] == 0 and m["left"]["samples"] == 0  # only PSM1 (tipcast's right arm) published
    assert m["right"]["samples"] > 100
    assert math.isfinite(m["right"]["p99_mm"]) and m["right"]["p50_mm"] <= m["right"]["max_mm"]
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "run.mcap"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/PSM1/measured_cp"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    assert len(msgs) == m["right"]["samples"]
    np.testing.assert_allclose([msgs[0].pose.position.y, msgs[0].pose.position.z], [0.02, 0.03])
