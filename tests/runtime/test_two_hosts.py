"""Two hosts: surgeon and patient in two network namespaces joined by a veth pair; kill -9 and restart.

The surgeon (namespace S, 10.231.0.2) streams a synthetic test trial through the study's channel c3 (the
kernel here has no netem qdisc, so the built-in channel drops packets; with netem the channel could be
``tc`` on the veth). The patient (namespace P, 10.231.0.1) publishes ROS 2 topics over DDS inside P, where
a plain-cyclonedds observer sees them. Mid-run the patient is killed with SIGKILL and restarted from its
saved pipeline: the surgeon keeps sending, the restarted patient resumes from the command snapshot with a
governed rejoin (0 limit violations across the restart), and the time from restart to first command is
measured. Skipped with the reason where namespaces cannot be made.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from tests.runtime import netns
from tests.runtime.bridge_helpers import key_file, synthetic
from tests.runtime.dds import OBSERVER, cyclone_xml, need_dds

import tipcast
from tipcast.bridge.live import CommandSnapshot
from tipcast.bridge.record import read_bag
from tipcast.safety import STATES, count_violations

need_dds()
REASON = netns.unavailable()
pytestmark = [pytest.mark.slow, pytest.mark.skipif(REASON is not None, reason=f"two hosts: {REASON}")]
SRC = str(Path(tipcast.__file__).resolve().parents[1])
PORT = 47310


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def _wait_lines(path: Path, n: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") >= n:
            return True
        time.sleep(0.1)
    return False


def test_two_namespaces_kill_and_restart(tmp_path: Path) -> None:
    state = tmp_path / "pipeline"
    model, _ = synthetic(state)
    key_path, _ = key_file(tmp_path)
    env = {**os.environ, "PYTHONPATH": SRC, "OMP_NUM_THREADS": "1", "ROS_DOMAIN_ID": "7",
           "CYCLONEDDS_URI": cyclone_xml(tmp_path / "cyclone.xml")}
    robot = [sys.executable, "-m", "tipcast.cli.robot"]

    def patient(name: str, seconds: float) -> subprocess.Popen:
        argv = robot + ["patient", "--listen", f"{netns.PATIENT_ADDR}:{PORT}", "--key", str(key_path),
                        "--pipeline", str(state), "--rate", "100", "--ros", "--seconds", str(seconds),
                        "--jsonl", str(tmp_path / f"{name}.jsonl"), "--json", str(tmp_path / f"{name}.json"),
                        "--record", str(tmp_path / f"{name}.mcap")]
        return subprocess.Popen(hosts.exec("patient", argv), env=env, stdout=subprocess.DEVNULL,
                                stderr=open(tmp_path / f"{name}.err", "w"))  # noqa: SIM115

    with netns.TwoHosts() as hosts:
        observer = subprocess.Popen(hosts.exec("patient", [sys.executable, "-I", str(OBSERVER), "--seconds",
                                                           "150", "--idle", "20"]),
                                    env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        first = patient("run1", 120)
        surgeon = subprocess.Popen(hosts.exec("surgeon", robot + [
            "surgeon", "--to", f"{netns.PATIENT_ADDR}:{PORT}", "--key", str(key_path), "--condition", "c3",
            "--seconds", "25", "--json", str(tmp_path / "surgeon.json")]), env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            assert _wait_lines(tmp_path / "run1.jsonl", 400, 90), (tmp_path / "run1.err").read_text()
            first.send_signal(signal.SIGKILL)
            first.wait(10)
            killed = CommandSnapshot(state / "last_command.bin").read(model.limits)
            assert killed is not None
            restart_wall = time.time_ns()
            second = patient("run2", 10)
            assert second.wait(120) in (0, 1), (tmp_path / "run2.err").read_text()
            assert surgeon.wait(120) == 0  # the surgeon never noticed the patient's absence
            observer.terminate()  # it prints its summary on SIGTERM
            out, _ = observer.communicate(timeout=30)
        finally:
            for p in (first, surgeon, observer):
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
        seen = json.loads(out.strip().splitlines()[-1])
    summary = json.loads((tmp_path / "run2.json").read_text())
    rows = _rows(tmp_path / "run2.jsonl")
    assert summary["started_from_snapshot"] and summary["datagrams"] > 0
    assert summary["limit_violations"] == 0
    # every frame the governor stepped (the bag has the ones a late tick caught up on, which were never
    # published on their own tick), from the last command before the kill on
    bag = read_bag(tmp_path / "run2.mcap")
    cmds = np.stack([d for _, d in bag["/tipcast/command"]])
    states = [STATES[int(s)] for _, d in bag["/tipcast/state"][:30] for s in d]
    assert "rejoining" in states  # converged on the received position, did not jump there
    assert count_violations(np.vstack([killed[1], cmds]), model.limits) == 0
    to_first_ms = (rows[0]["stamp_ns"] - restart_wall) / 1e6
    print(f"restart -> first command {to_first_ms:.0f} ms (process start, imports and pipeline load "
          f"included); first packet -> first command {summary['ms_first_packet_to_first_command']:.1f} ms")
    assert seen["samples"] > 500 and seen["finite"] == seen["samples"]
