"""``tipcast patient`` and ``tipcast surgeon`` on loopback: sinks, counters, watchdog, recording, replay."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np
import pytest
from tests.runtime.bridge_helpers import free_port, key_file, surgeon_thread, synthetic

from tipcast.bridge.live import CommandSnapshot, LivePipeline
from tipcast.bridge.patient import Patient, PatientConfig
from tipcast.bridge.sinks import CSV_COLUMNS, CsvSink, FanOut, JsonlSink
from tipcast.safety import STATES, count_violations

HOLDING = STATES.index("holding")


@pytest.fixture(scope="module")
def model_and_trial(tmp_path_factory: pytest.TempPathFactory):
    return synthetic(tmp_path_factory.mktemp("pipeline"))


def _run(model, trial, tmp_path: Path, seconds: float, send_s: float, rate: float = 100.0, sinks=(),
         condition: str | None = "c3", snapshot=None, recorder=None, watchdog_s: float = 0.5):
    _, key = key_file(tmp_path)
    port = free_port()
    frames = trial.frames[: round(send_s * 30)]
    thread, report = surgeon_thread(frames, port, key, condition, delay_s=0.3)
    cfg = PatientConfig(port=port, rate_hz=rate, seconds=seconds, watchdog_s=watchdog_s)
    patient = Patient(cfg, LivePipeline(model.load(), key), FanOut(list(sinks)), snapshot, recorder)
    summary = patient.run()
    thread.join(timeout=30)
    return summary, patient, report, key


@pytest.mark.slow  # a few seconds of real time on the patient's clock
def test_patient_counts_and_sinks(model_and_trial, tmp_path: Path) -> None:
    model, trial = model_and_trial
    jl, cs = tmp_path / "ticks.jsonl", tmp_path / "ticks.csv"
    # the surgeon stops at about 3.3 s; the patient runs on for the watchdog (0.5 s) to trip, with 1.2 s to
    # spare for a surgeon thread that falls behind on a loaded machine (it shares the GIL with the loop)
    summary, patient, sent, _ = _run(model, trial, tmp_path, seconds=5.0, send_s=3.0,
                                     sinks=[JsonlSink(jl), CsvSink(cs)])
    # every datagram the surgeon's channel delivered was read, and each is accounted for
    assert summary["datagrams"] == sent["delivered"] == sent["sent"] - sent["dropped"]
    assert summary["on_time"] + summary["late"] + summary["rejected"] == summary["datagrams"]
    assert summary["rejected"] == 0
    arrays = patient.arrays()
    assert arrays["received"].sum() <= summary["on_time"]
    assert summary["limit_violations"] == count_violations(arrays["command"], model.limits) == 0
    # one row per published tick, in both files; the file's frame ticks are the pipeline's frames
    rows = [json.loads(line) for line in jl.read_text().splitlines()]
    with cs.open() as f:
        table = list(csv.reader(f))
    assert table[0] == CSV_COLUMNS
    assert len(table) - 1 == len(rows) == summary["ticks"] - summary["skipped_ticks"]
    frame_rows = [r for r in rows if r["frame_tick"]]
    assert len(frame_rows) <= summary["frames"]
    assert all(np.isfinite(r["command"]).all() for r in rows)
    # after the surgeon stops, the watchdog holds
    assert summary["watchdog_trips"] >= 1 and rows[-1]["state"] == ["holding", "holding"]
    # at 100 Hz with 30 Hz frames, about 3.3 ticks per frame
    assert 2.5 < len(rows) / max(len(frame_rows), 1) < 4.5


@pytest.mark.slow  # a few seconds of real time on the patient's clock
def test_between_frames_the_command_moves_along_the_last_step(model_and_trial, tmp_path: Path) -> None:
    model, trial = model_and_trial
    jl = tmp_path / "ticks.jsonl"
    _run(model, trial, tmp_path, seconds=3.0, send_s=2.5, rate=120.0, sinks=[JsonlSink(jl)], condition=None)
    rows = [json.loads(line) for line in jl.read_text().splitlines()]
    lo, hi = model.limits.lo, model.limits.hi
    cmds = np.array([r["command"] for r in rows])
    assert np.all(cmds >= lo - 1e-12) and np.all(cmds <= hi + 1e-12)
    # a tick between frames k and k+1 lies on the segment from c_k towards c_k + (c_k - c_{k-1})
    frames = [i for i, r in enumerate(rows) if r["frame_tick"]]
    checked = 0
    for a, b, c in zip(frames, frames[1:], frames[2:], strict=False):
        step = cmds[b] - cmds[a]
        for i in range(b + 1, c):
            off = cmds[i] - cmds[b]
            consecutive = rows[a]["seq"] + 1 == rows[b]["seq"]  # (a late tick may catch up on a frame)
            if consecutive and np.linalg.norm(step) > 1e-9 and rows[b]["state"] == ["tracking", "tracking"]:
                f = float(off @ step / (step @ step))
                assert -1e-9 <= f <= 1 + 1e-9 and np.allclose(off, f * step, atol=1e-12)
                checked += 1
    assert checked > 20


@pytest.mark.slow  # a few seconds of real time on the patient's clock
def test_record_then_replay_gives_the_same_commands(model_and_trial, tmp_path: Path) -> None:
    pytest.importorskip("rosbags", reason="rosbags not installed (pip install tipcast[ros])")
    from tipcast.bridge.record import BagRecorder, read_bag, replay

    model, trial = model_and_trial
    bag = tmp_path / "run.mcap"
    recorder = BagRecorder(bag)
    summary, patient, _, key = _run(model, trial, tmp_path, seconds=3.5, send_s=3.0, recorder=recorder)
    recorder.close()
    recorded = read_bag(bag)
    live = patient.arrays()
    assert len(recorded["/tipcast/received"]) == summary["datagrams"]
    assert len(recorded["/tipcast/command"]) == summary["frames"] == len(live["command"])
    assert np.array_equal(np.stack([d for _, d in recorded["/tipcast/command"]]), live["command"])
    again = replay(bag, LivePipeline(model.load(), key))
    assert again.shape == live["command"].shape
    assert np.array_equal(again, live["command"])
    # the recordings' bag reader (``tipcast import``) reads the same bag with each arm where it was: the
    # bridge's topic names and the importer share one arm table (dVRK: /PSM1 is the right arm)
    from tipcast.kinematics.recordings.bag import read_bag as import_bag
    from tipcast.kinematics.recordings.recording import BLOCKS

    tracks, _ = import_bag(bag)
    first = live["command"][0]
    assert np.abs(first[:3] - first[3:]).max() > 1e-3  # the two arms are apart: a swap would show
    for arm, cols in (("psm_left", slice(0, 3)), ("psm_right", slice(3, 6))):
        (name,) = [n for n in tracks if BLOCKS[n.lower()] == arm]
        # servo_cp is published every tick (the patient's rate), the live arrays are per frame
        np.testing.assert_array_equal(tracks[name].fields["position"][0], first[cols])


@pytest.mark.slow  # a few seconds of real time on the patient's clock
def test_snapshot_survives_and_rejoin_is_governed(model_and_trial, tmp_path: Path) -> None:
    """A second patient started mid-stream from the first one's snapshot rejoins within the limits."""
    model, trial = model_and_trial
    snap = CommandSnapshot(tmp_path / "last_command.bin")
    assert snap.read() is None
    _, first, _, _ = _run(model, trial, tmp_path, seconds=2.0, send_s=2.0, snapshot=snap)
    seq, last = snap.read(model.limits)
    assert np.array_equal(last, first._out.command)
    snap.close()
    # the restarted patient: the surgeon is 5 s further on in the recording
    later = trial.frames[150:]
    snap2 = CommandSnapshot(tmp_path / "last_command.bin")
    _, key = key_file(tmp_path)
    port = free_port()
    thread, _ = surgeon_thread(later[:90], port, key, None, delay_s=0.3, first_seq=seq + 150)
    second = Patient(PatientConfig(port=port, rate_hz=30.0, seconds=3.0), LivePipeline(model.load(), key),
                     snapshot=snap2)
    summary = second.run()
    thread.join(timeout=30)
    assert summary["started_from_snapshot"]
    cmds = second.arrays()["command"]
    states = second.arrays()["state"]
    assert STATES[int(states[0, 0])] in ("rejoining", "tracking")
    assert (states == STATES.index("rejoining")).any()  # it did not jump: it converged
    assert count_violations(np.vstack([last, cmds]), model.limits) == 0
    snap2.close()


def test_quaternion_matches_scipy() -> None:
    from scipy.spatial.transform import Rotation

    from tipcast.bridge.live import quaternion

    half_turns = [Rotation.from_euler(axis, 180, degrees=True) for axis in "xyz"]
    for r in [*Rotation.random(200, random_state=0), Rotation.identity(), *half_turns]:
        q = np.array(quaternion(r.as_matrix().ravel().tolist()))
        ref = r.as_quat()
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-12  # q and -q are one rotation
    assert quaternion([0.0] * 9) is None and quaternion([float("nan")] * 9) is None


@pytest.mark.slow  # a few seconds of real time on the patient's clock
def test_a_restarted_patient_refuses_the_old_run_s_packets(model_and_trial, tmp_path: Path) -> None:
    """Packets recorded from the first run, replayed to the restarted patient, are refused (replayed or
    too old); the genuine stream that continues after them is used."""
    model, trial = model_and_trial
    snap = CommandSnapshot(tmp_path / "last_command.bin")
    snap.write(200, trial.psm_position[200])
    _, key = key_file(tmp_path)
    port = free_port()
    old, _ = surgeon_thread(trial.frames[:60], port, key, None, delay_s=0.3)  # seq 0..59: an old recording
    new, _ = surgeon_thread(trial.frames[201:261], port, key, None, delay_s=2.5, first_seq=201)
    patient = Patient(PatientConfig(port=port, rate_hz=30.0, seconds=5.0), LivePipeline(model.load(), key),
                      snapshot=snap)
    summary = patient.run()
    old.join(timeout=30)
    new.join(timeout=30)
    refused = summary["rejected_by_reason"]
    assert refused.get("too_old", 0) + refused.get("replayed", 0) == 60
    assert patient.arrays()["seq"][0] == 201 and summary["on_time"] > 0
    snap.close()


@pytest.mark.slow  # a few seconds of real time on the patient's clock
def test_operator_away_holds_while_packets_arrive_then_rejoins(model_and_trial, tmp_path: Path) -> None:
    model, trial = model_and_trial
    _, key = key_file(tmp_path)
    port = free_port()
    thread, _ = surgeon_thread(trial.frames[:150], port, key, None, delay_s=0.3)
    started: list[float] = []

    def present() -> bool | None:  # unknown at first, then away from 1.5 s to 3 s after the first call
        if not started:
            started.append(time.monotonic())
        dt = time.monotonic() - started[0]
        return None if dt < 0.5 else not (1.5 <= dt < 3.0)

    patient = Patient(PatientConfig(port=port, rate_hz=30.0, seconds=5.5), LivePipeline(model.load(), key),
                      operator=present)
    summary = patient.run()
    thread.join(timeout=30)
    a = patient.arrays()
    names = [STATES[int(s)] for s in a["state"][:, 0]]
    held = [i for i, n in enumerate(names) if n == "holding"]
    assert summary["operator_away_events"] == 1 and len(held) >= 30  # ~1.5 s of holding at 30 Hz
    # packets kept arriving meanwhile (the surgeon sends 5 s), and afterwards the command rejoined
    assert "rejoining" in names[held[-1]:]
    assert count_violations(a["command"], model.limits) == 0


def test_command_between_frames_equals_numpy_s_clip(model_and_trial) -> None:
    """``command_at`` computes in plain floats (the tick path); the numbers are numpy's, bit for bit."""
    from tipcast.runtime.packet import encode

    model, trial = model_and_trial
    key = b"k" * 32
    pipe = LivePipeline(model.load(), key)
    pipe.start(0)
    for seq in range(40):
        pipe.handle_datagram(encode(seq, 0, trial.frames[seq], key), 10**9 + seq * 33_000_000)
        pipe.frame_tick()
        pipe.prepare(seq)
        last, prev = pipe.last.command, pipe.prev_command
        for f in (0.0, 0.25, 0.5, 0.99, 1.0, 3.0):
            want = (last if f <= 0 or prev is None or np.any(pipe.last.state == 0)
                    else np.clip(last + min(f, 1.0) * (last - prev), pipe.limits.lo, pipe.limits.hi))
            np.testing.assert_array_equal(pipe.command_at(f), want)
