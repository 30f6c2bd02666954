"""Fuzz the bridge's input readers (issue 30, item 3), as tests/test_readers_fuzz.py does for files:

- the patient's datagram path (``Patient._use``: the first-packet and rejoin logic around the receiver,
  then the tick) fed random, mutated and valid datagrams: never an exception, every datagram counted under
  a known outcome, the commands finite and within the limits;
- the ROS 2 messages decoded by hand (``poses.unpack_pose`` / ``unpack_bool``, what ``--measured``,
  ``--operator-topic`` and ``surgeon --ros-input`` read from the domain): a usable value or ``None``
  (a counted drop), never an exception; a valid message decodes to what was published.

No hang: every example has a deadline.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tests.runtime.bridge_helpers import synthetic
from tests.runtime.test_fuzz import garbage, raw_packet

from tipcast.bridge.live import LivePipeline
from tipcast.bridge.patient import Patient, PatientConfig
from tipcast.bridge.poses import PoseFrames, unpack_bool, unpack_pose
from tipcast.runtime.packet import REASONS
from tipcast.safety import count_violations

KEY = b"fuzz-key-0123456789abcdef"
FAST = settings(max_examples=150, deadline=5000, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
NS = 1_000_000_000


@pytest.fixture(scope="module")
def model_and_trial(tmp_path_factory: pytest.TempPathFactory):
    return synthetic(tmp_path_factory.mktemp("pipeline"))


def test_the_patient_datagram_path_never_raises_and_counts_everything(model_and_trial) -> None:
    model, trial = model_and_trial
    frames = trial.frames

    @FAST
    @given(st.lists(garbage(KEY) | st.integers(0, 200), min_size=5, max_size=40))
    def run(items: list) -> None:
        patient = Patient(PatientConfig(rate_hz=100.0), LivePipeline(model.load(), KEY))
        now, n = 1_000 * NS, 0
        for item in items:
            now += NS // 100
            data = raw_packet(item, now, frames[item], KEY) if isinstance(item, int) else item
            patient._use(data, now)  # the receive path the socket loop drives (sockets left out)
            n += 1
            if patient.anchor is not None:
                patient._tick(now, 0.0)
                if patient.pipe.last is not None and patient._ran_now:
                    patient.pipe.prepare(patient.pipe.last_seq)
        assert sum(patient.outcomes.values()) == n
        assert set(patient.outcomes) <= {"on_time", "late", *REASONS}
        cmds = patient.arrays()["command"]
        assert np.isfinite(cmds).all() and count_violations(cmds, model.limits) == 0

    run()


def _pose_bytes(stamp_ns: int, frame_id: bytes, values: list[float]) -> bytes:
    name = frame_id + b"\0"
    pad = -(12 + len(name)) % 8
    sec, nsec = divmod(stamp_ns, NS)
    head = b"\x00\x01\x00\x00"
    return struct.pack(f"<4siII{len(name)}s{pad}x7d", head, sec, nsec, len(name), name, *values)


finite = st.floats(-20, 20, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True)


@st.composite
def pose_messages(draw) -> bytes:
    values = draw(st.lists(finite | anything, min_size=7, max_size=7))
    frame = draw(st.binary(max_size=12).filter(lambda b: b"\0" not in b))
    data = bytearray(_pose_bytes(draw(st.integers(0, 2**31 - 1)) * NS, frame, values))
    for _ in range(draw(st.integers(0, 3))):
        kind = draw(st.sampled_from(["flip", "truncate", "extend", "length"]))
        if kind == "flip":
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
        elif kind == "truncate":
            del data[draw(st.integers(0, len(data))):]
        elif kind == "extend":
            data += draw(st.binary(min_size=1, max_size=16))
        elif len(data) >= 16:  # the frame_id's length word, the one field an offset depends on
            data[12:16] = struct.pack("<I", draw(st.integers(0, 2**32 - 1)))
    return bytes(data)


@FAST
@given(pose_messages() | st.binary(max_size=200))
def test_a_pose_from_the_domain_is_usable_or_none(data: bytes) -> None:
    # (found by this test: a flipped sign bit of the stamp's seconds gave a stamp before 1970; refused now)
    pose = unpack_pose(data)
    if pose is not None:
        stamp, pos, quat = pose
        assert stamp >= 0 and all(math.isfinite(v) and abs(v) <= 10 for v in pos)
        assert abs(math.hypot(*quat) - 1) < 1e-9
    frames = PoseFrames(["right"])
    assert frames.update("right", data, 1) == (pose is not None)
    assert frames.accepted + frames.dropped == 1
    if frames.ready:
        assert all(math.isfinite(v) for v in frames.frame())


@FAST
@given(st.lists(finite, min_size=3, max_size=3), st.lists(st.floats(-1, 1), min_size=4, max_size=4),
       st.integers(0, 2**31 - 1), st.binary(max_size=20).filter(lambda b: b"\0" not in b))
def test_a_valid_pose_decodes_to_what_was_published(pos: list[float], quat: list[float], sec: int,
                                                    frame: bytes) -> None:
    data = _pose_bytes(sec * NS + 5, frame, pos + quat)
    pose = unpack_pose(data)
    norm = math.hypot(*quat)
    if max(abs(v) for v in pos) > 10 or not 0.5 < norm < 1.5:
        assert pose is None
        return
    assert pose is not None and pose[0] == sec * NS + 5 and list(pose[1]) == pos
    np.testing.assert_allclose(pose[2], [q / norm for q in quat])


@FAST
@given(st.binary(max_size=12))
def test_a_bool_from_the_domain_is_a_bool_or_none(data: bytes) -> None:
    value = unpack_bool(data)
    assert value in (None, True, False)
    if data[:4] == b"\x00\x01\x00\x00" and len(data) in (5, 8) and data[4] in (0, 1):
        assert value is bool(data[4])


def test_the_golden_bytes_of_cyclonedds_decode() -> None:
    pytest.importorskip("cyclonedds", reason="cyclonedds not installed (pip install tipcast[ros])")
    from tipcast.bridge import messages as m

    msg = m.PoseStamped(m.Header(m.Time(7, 9), "PSM1_base"),
                        m.Pose(m.Point(0.1, -0.2, 0.3), m.Quaternion(0.0, 0.6, 0.0, 0.8)))
    assert unpack_pose(m.cdr(msg)) == (7 * NS + 9, (0.1, -0.2, 0.3), (0.0, 0.6, 0.0, 0.8))
    assert unpack_bool(m.cdr(m.Bool(True))) is True and unpack_bool(m.cdr(m.Bool(False))) is False
