"""``tipcast surgeon``'s inputs (issue 30, item 1): an imported dataset, a bag read directly, ``--trial``,
each sent at the recording's rate; and a live ROS 2 pose topic from a plain-cyclonedds publisher."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from tests.recordings.helpers import path_at, write_bag
from tests.runtime.bridge_helpers import key_file
from tests.runtime.dds import dds_env  # noqa: F401  (a fixture)
from typer.testing import CliRunner

from tipcast.bridge.inputs import choose_trial, load_recording
from tipcast.cli.main import app
from tipcast.kinematics.recordings import ImportOptions, import_dataset
from tipcast.kinematics.schema import field
from tipcast.runtime.packet import decode

PUBLISHER = Path(__file__).with_name("ros_pose_publisher.py")
RATE = 50.0  # the recording's own rate (not JIGSAWS' 30 Hz)


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    pytest.importorskip("rosbags", reason="rosbags not installed (pip install tipcast[ros])")
    t = np.arange(0, 4, 1 / RATE)
    folder = write_bag(tmp_path / "run", t, {"PSM1": path_at(t, 0), "PSM2": path_at(t, 1)})
    return next(folder.glob("*.mcap"))  # the .mcap file itself, as `tipcast patient --record` writes one


class Listener:
    """A UDP socket that collects the datagrams of one run (the patient's side, reduced to a list)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.got: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.got.append((time.monotonic(), self.sock.recv(4096)))
            except TimeoutError:
                continue

    def close(self) -> list[tuple[float, bytes]]:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()
        return self.got


def test_a_bag_is_read_directly_and_an_import_of_it_is_the_same(bag: Path, tmp_path: Path) -> None:
    direct = load_recording(bag, "Knot_Tying")
    assert len(direct) == 1 and direct[0].rate_hz == pytest.approx(RATE)
    folder = load_recording(bag.parent, "Knot_Tying")  # the bag folder (metadata.yaml) reads the same
    np.testing.assert_array_equal(folder[0].frames, direct[0].frames)
    out = tmp_path / "dataset"
    import_dataset(bag, out, ImportOptions())
    imported = load_recording(out, "Knot_Tying")
    assert [t.name for t in imported] == [t.name for t in direct]
    np.testing.assert_allclose(imported[0].frames, direct[0].frames, atol=1e-6)
    assert imported[0].rate_hz == pytest.approx(RATE)


def test_an_unknown_trial_lists_the_choices(bag: Path) -> None:
    trials = load_recording(bag, "Knot_Tying")
    with pytest.raises(ValueError, match=f"choose one of {trials[0].name}"):
        choose_trial(trials, "nope")
    assert choose_trial(trials, None) is trials[0]  # one user: no protocol split, the first trial


@pytest.mark.parametrize("kind", ["bag", "dataset"])
def test_surgeon_sends_a_bag_or_dataset_at_its_rate(kind: str, bag: Path, tmp_path: Path) -> None:
    key_path, key = key_file(tmp_path)
    data = bag
    if kind == "dataset":
        data = tmp_path / "dataset"
        import_dataset(bag, data, ImportOptions())
    trial = load_recording(data, "Knot_Tying")[0]
    rx = Listener()
    res = CliRunner().invoke(app, ["surgeon", "--to", f"127.0.0.1:{rx.port}", "--key", str(key_path),
                                   "--data", str(data), "--trial", trial.name, "--seconds", "1"])
    time.sleep(0.2)
    got = rx.close()
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout[res.stdout.index("{"):])
    assert report["rate_hz"] == pytest.approx(RATE) and report["sent"] == 50 and report["trial"] == trial.name
    assert len(got) == 50
    packets = [decode(d, key) for _, d in got]
    np.testing.assert_allclose(packets[0].values, trial.frames[0], rtol=1e-6, atol=1e-6)
    span = got[-1][0] - got[0][0]
    assert 49 / RATE * 0.8 < span < 49 / RATE * 1.5  # 50 Hz, not 30 Hz


def test_surgeon_with_a_wrong_trial_is_one_line_listing_choices(bag: Path, tmp_path: Path) -> None:
    key_path, _ = key_file(tmp_path)
    res = CliRunner().invoke(app, ["surgeon", "--to", "127.0.0.1:9", "--key", str(key_path),
                                   "--data", str(bag), "--trial", "nope"])
    assert res.exit_code == 2, res.output
    last = [line for line in res.output.splitlines() if line.strip()][-1]
    assert last.startswith("error: ") and "--trial" in last and "choose one of run" in last, res.output


def _publisher(env: dict[str, str], topic: str, rate: float, seconds: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-I", str(PUBLISHER), "--topic", topic, "--rate", str(rate),
                             "--seconds", str(seconds)], env=env, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    assert "publisher ready" in proc.stderr.readline()
    return proc


@pytest.mark.slow  # DDS discovery and a few seconds of a live topic
@pytest.mark.parametrize("rate", [None, 200.0])
def test_surgeon_sends_a_live_ros_topic(rate: float | None, dds_env: dict[str, str],  # noqa: F811
                                        tmp_path: Path) -> None:
    from tipcast.bridge.rosinput import RosPoseSource, send_live

    _, key = key_file(tmp_path)
    source = RosPoseSource([("right", "MTMR/measured_cp")])
    rx = Listener()
    pub = _publisher(dds_env, "rt/MTMR/measured_cp", 100.0, 3.0)
    try:
        report = send_live(source, ("127.0.0.1", rx.port), key, rate_hz=rate, seconds=4.0)
    finally:
        pub.wait(timeout=30)
        got = rx.close()
    assert "published" in (pub.stderr.read() if pub.stderr else "")
    assert report["poses_dropped"] == 0 and report["poses_accepted"] > 150
    packets = [decode(d, key) for _, d in got]
    assert len(packets) == report["sent"] > 0
    assert [p.seq for p in packets] == list(range(len(packets)))
    pos = np.array([p.values[field("psm_right", "position")] for p in packets])
    assert np.allclose(pos[:, 1:], [0.02, 0.03]) and set(np.round(pos[:, 0] / 0.01)) <= set(range(100))
    # one arm: the left arm's blocks copy it; the master block carries it too
    np.testing.assert_allclose(packets[-1].values[field("psm_left", "position")], pos[-1])
    np.testing.assert_allclose(packets[-1].values[field("master_right", "position")], pos[-1])
    times = np.array([t for t, _ in got])
    busy = times[(times > times[0] + 0.5) & (times < times[0] + 2.5)]
    hz = (len(busy) - 1) / (busy[-1] - busy[0])
    assert (80 < hz < 120) if rate is None else (150 < hz < 230), hz  # the topic's 100 Hz, or --rate 200
