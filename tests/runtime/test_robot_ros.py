"""Must reach: ``tipcast patient --ros`` fed by the surgeon's packets; an outside plain-cyclonedds observer
(PoseStamped declared by its ROS 2 name, ROS 2 default QoS, the same ROS_DOMAIN_ID and CYCLONEDDS_URI)
receives ``rt/PSM1/servo_cp`` at the tick rate with finite positions."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tests.runtime import dds
from tests.runtime.bridge_helpers import free_port, key_file, surgeon_thread
from tests.runtime.dds import need_dds, start_observer
from typer.testing import CliRunner

from tipcast.cli.main import app
from tipcast.kinematics import load_or_synthesize, split_by_user

need_dds()
dds_env = dds.dds_env  # the fixture

RATE = 100.0


def _observe(dds_env: dict[str, str], tmp_path: Path, data: Path | None) -> tuple[dict, dict, dict]:
    key_path, key = key_file(tmp_path)
    port = free_port()
    trial = split_by_user(load_or_synthesize(data, "Knot_Tying")).test[0]
    observer = start_observer(dds_env, "rt/PSM1/servo_cp", seconds=120.0, idle=3.0)
    # the patient's start-up (fit and calibration) takes seconds: the surgeon starts once it listens
    thread, sent = surgeon_thread(trial.frames[:180], port, key, "c3", wait_for_patient=True)
    args = ["patient", "--listen", f"127.0.0.1:{port}", "--key", str(key_path), "--ros", "--rate", str(RATE),
            "--seconds", "10", "--json", str(tmp_path / "patient.json")]
    if data is not None:
        args += ["--data", str(data)]
    result = CliRunner().invoke(app, args)
    thread.join(timeout=30)
    out, _ = observer.communicate(timeout=60)
    assert result.exit_code in (0, 1), result.output  # 1: a deadline missed on this loaded machine
    summary = json.loads((tmp_path / "patient.json").read_text())
    return json.loads(out.strip().splitlines()[-1]), summary, sent


@pytest.mark.slow
def test_outside_observer_receives_servo_cp_at_the_tick_rate(dds_env, tmp_path: Path) -> None:
    seen, summary, sent = _observe(dds_env, tmp_path, None)
    assert not seen["tipcast_imported"]
    published = summary["ticks"] - summary["skipped_ticks"]
    assert seen["samples"] >= 500 and seen["samples"] >= 0.95 * published, (seen, summary)
    assert seen["finite"] == seen["samples"]
    assert seen["stamp_rate_hz"] == pytest.approx(RATE, rel=0.25)  # the header stamps: one per tick
    assert summary["datagrams"] == sent["delivered"] and summary["limit_violations"] == 0


@pytest.mark.slow
@pytest.mark.jigsaws
def test_outside_observer_jigsaws(dds_env, tmp_path: Path, jigsaws_root: Path) -> None:
    seen, summary, _ = _observe(dds_env, tmp_path, jigsaws_root)
    assert seen["samples"] >= 500 and seen["finite"] == seen["samples"], (seen, summary)
