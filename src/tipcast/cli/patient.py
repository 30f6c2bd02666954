"""``tipcast patient``: the patient side as a program (thin: the loop is in tipcast.bridge.patient)."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path
from typing import Annotated

import typer

from tipcast.bridge.live import CommandSnapshot, LivePipeline, build_pipeline
from tipcast.bridge.patient import Patient, PatientConfig
from tipcast.bridge.sinks import CsvSink, FanOut, JsonlSink, Sink
from tipcast.cli.app import app
from tipcast.cli.options import estimator_name, load_trials, positive
from tipcast.io import write_json
from tipcast.runtime.packet import load_key
from tipcast.runtime.pipeline import PIPELINE_FILE, Pipeline

_HELP = """Listen for the surgeon's authenticated packets and command the robot, one tick at a time.

Runs the estimator, the error bound and the safety governor on a monotonic clock at --rate Hz (default:
the packets' frame rate, 30 Hz), sends each tick's command to the sink (--ros: ROS 2 / CRTK topics
PSMn/servo_cp over DDS; --jsonl / --csv: a file), and prints a summary on exit (--seconds, SIGINT or
SIGTERM). No valid packet for --watchdog-s: the command brakes and holds.

\b
With --pipeline DIR the fitted pipeline (tipcast.Pipeline.save) is saved there on the first start and
loaded on the next (no refit), and the last command sent is kept in DIR/last_command.bin: a patient
restarted after a crash (kill -9 included) resumes from it with a governed rejoin (estimator and bound
start afresh).
Exit status: 0; 1 if a deadline was missed or a command broke a limit; 2 for a bad option.

Example: tipcast patient --listen 127.0.0.1:47000 --key tipcast.key --rate 100 --seconds 25
"""


def parse_address(text: str, option: str) -> tuple[str, int]:
    """HOST:PORT (IPv4 or a name; port 0..65535)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise typer.BadParameter(f"expected HOST:PORT, got {text!r}", param_hint=option)
    return host, int(port)


def _key(path: Path) -> bytes:
    try:
        key = load_key(path)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--key") from exc
    if path.stat().st_mode & 0o077:
        typer.echo(f"warning: key file {path} is readable by other users (chmod 600 {path}): anyone who "
                   "reads it can command the robot", err=True)
    return key


def _model(pipeline: Path | None, estimator: str | None, checkpoint: Path | None, data: Path | None,
           task: str, backend: str) -> Pipeline:
    if pipeline is not None and (pipeline / PIPELINE_FILE).is_file():
        return Pipeline.load(pipeline, backend=None if checkpoint is None else backend)
    model = build_pipeline(load_trials(data, task), estimator,
                           None if checkpoint is None else str(checkpoint), backend)
    if pipeline is not None:
        model.save(pipeline)
    return model


def _ros_extra(option: str):  # noqa: ANN202  (a module)
    try:
        # local: the optional extra tipcast[ros] (cyclonedds, rosbags); only --ros and --record need it
        from tipcast.bridge import rosextra
    except ImportError as exc:
        raise typer.BadParameter(f"needs the ros extra: pip install 'tipcast[ros]' ({exc})",
                                 param_hint=option) from None
    return rosextra


def _sinks(ros: bool, jsonl: Path | None, csv_path: Path | None, operator: str | None) -> list[Sink]:
    sinks: list[Sink] = []
    if ros:
        extra = _ros_extra("--ros")
        sinks.append(extra.RosSink(extra.RosConfig(operator_topic=operator)))
    if jsonl is not None:
        sinks.append(JsonlSink(jsonl))
    if csv_path is not None:
        sinks.append(CsvSink(csv_path))
    return sinks


def _realtime(priority: int) -> None:
    """SCHED_FIFO for this process: a 1 kHz loop on a busy machine is otherwise descheduled for whole
    time slices (milliseconds) by whatever else runs; a robot's control PC would do the same."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        raise RuntimeError(f"--realtime {priority}: cannot switch to SCHED_FIFO ({exc})") from None


def _check(estimator: str | None, checkpoint: Path | None, jsonl: Path | None, csv_path: Path | None,
           *values: float | None) -> None:
    if estimator is not None and checkpoint is not None:
        raise ValueError("give --estimator or --checkpoint, not both")
    if estimator is not None:
        estimator_name(estimator, "--estimator")
    if jsonl is not None and csv_path is not None:
        raise ValueError("give --jsonl or --csv, not both")
    for value, name in zip(values, ("--rate", "--seconds", "--watchdog-s"), strict=True):
        if value is not None:
            positive(value, name)


@app.command("patient", help=_HELP)
def patient_command(
    listen: Annotated[str, typer.Option(help="HOST:PORT to listen on (UDP), e.g. 0.0.0.0:47000")],
    key: Annotated[Path, typer.Option(help="shared HMAC-SHA256 key file (>= 16 bytes, mode 600)")],
    rate: Annotated[float | None, typer.Option(help="tick rate, Hz (default: the packets' rate)")] = None,
    ros: Annotated[bool, typer.Option("--ros", help="publish ROS 2 / CRTK topics over DDS (ROS_DOMAIN_ID, "
                                      "CYCLONEDDS_URI)")] = False,
    jsonl: Annotated[Path | None, typer.Option(help="write every tick as a JSON line here")] = None,
    csv_path: Annotated[Path | None, typer.Option("--csv", help="write every tick as a CSV row here")] = None,
    seconds: Annotated[float | None, typer.Option(help="stop after this long (default: until SIGINT/SIGTERM)")
                       ] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the summary as JSON here")] = None,
    record: Annotated[Path | None, typer.Option(help="record received / estimated / bounded / commanded as "
                                                "a ROS 2 bag (.mcap)")] = None,
    estimator: Annotated[str | None, typer.Option(help="registry name (default damped-velocity)")] = None,
    checkpoint: Annotated[Path | None, typer.Option(help="neural run dir / checkpoint (inside combined)")
                          ] = None,
    backend: Annotated[str, typer.Option(help="for --checkpoint: eager, torchscript or onnx")] = "eager",
    pipeline: Annotated[Path | None, typer.Option(help="saved pipeline folder (created on the first start)")
                        ] = None,
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root to fit and calibrate on (default: "
                                              "synthetic)")] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    watchdog_s: Annotated[float, typer.Option("--watchdog-s", help="hold after this long without a valid "
                                              "packet")] = 0.5,
    playout_ms: Annotated[float, typer.Option("--playout-ms", min=0, help="wait this long for a frame "
                                              "after its expected arrival")] = 20.0,
    operator_topic: Annotated[str | None, typer.Option("--operator-topic", help="with --ros: hold while this "
                                                       "std_msgs/Bool topic says false, e.g. "
                                                       "console/operator_present")] = None,
    realtime: Annotated[int | None, typer.Option(min=1, max=99, help="run the loop under SCHED_FIFO at this "
                                                 "priority (Linux; needs CAP_SYS_NICE)")] = None,
) -> None:
    if operator_topic is not None and not ros:
        raise ValueError("--operator-topic needs --ros")
    _check(estimator, checkpoint, jsonl, csv_path, rate, seconds, watchdog_s)
    host, port = parse_address(listen, "--listen")
    key_bytes = _key(key)
    # (an unknown --backend is refused where the checkpoint is loaded: importing the list loads torch)
    model = _model(pipeline, estimator, checkpoint, data, task, backend)
    config = PatientConfig(host=host, port=port, rate_hz=rate, seconds=seconds, watchdog_s=watchdog_s,
                           playout_s=playout_ms / 1e3)
    snapshot = None if pipeline is None else CommandSnapshot(pipeline / "last_command.bin")
    sinks = _sinks(ros, jsonl, csv_path, operator_topic)
    recorder = None if record is None else _ros_extra("--record").BagRecorder(record)

    def on_listen(address: tuple[str, int]) -> None:
        typer.echo(f"tipcast patient: listening on {address[0]}:{address[1]} (HMAC-SHA256, key from {key}), "
                   f"{config.tick_rate:g} Hz, sink: {', '.join(type(s).__name__ for s in sinks) or 'none'}",
                   err=True)

    if realtime is not None:
        _realtime(realtime)
    presence = sinks[0].poll_operator if operator_topic is not None else None  # type: ignore[attr-defined]
    patient = Patient(config, LivePipeline(model, key_bytes), FanOut(sinks), snapshot, recorder, on_listen,
                      presence)
    # a clean exit with the summary on SIGINT / SIGTERM (the previous handlers come back afterwards)
    previous = {sig: signal.signal(sig, lambda *_: patient.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        summary = patient.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if recorder is not None:
            recorder.close()
        if snapshot is not None:
            snapshot.close()
    typer.echo(json.dumps(summary, indent=2, default=float))
    if json_path is not None:
        write_json({"command": "tipcast " + " ".join(sys.argv[1:]), **summary}, json_path)
    if summary["deadline_misses"] or summary["limit_violations"]:
        raise typer.Exit(code=1)
