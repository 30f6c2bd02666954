"""``tipcast patient``: the patient side as a program (thin: the loop is in tipcast.bridge.patient).

This module checks the flags and the key with light imports only; ``cli.patient_run`` (numpy, the
estimators, cyclonedds) is imported after that, so a bad flag or key answers in a fraction of a second.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.app import app
from tipcast.cli.checks import parse_address, pin_to_cpu, positive, read_key

_HELP = """Listen for the surgeon's authenticated packets and command the robot, one tick at a time.

Runs the estimator, the error bound and the safety governor on a monotonic clock at --rate Hz (default:
the packets' frame rate, 30 Hz), sends each tick's command to the sink (--ros: ROS 2 / CRTK topics
PSMn/servo_cp over DDS; --jsonl / --csv: a file), and prints a summary on exit (--seconds, SIGINT or
SIGTERM). No valid packet for --watchdog-s: the command brakes and holds. With --ros, --measured
subscribes PSMn/measured_cp (the robot's own pose: recorded, and its distance to the command reported)
and --operator-topic holds while the console says the operator is away.

\b
With --pipeline DIR the fitted pipeline (tipcast.Pipeline.save) is saved there on the first start and
loaded on the next (no refit), and the last command sent is kept in DIR/last_command.bin: a patient
restarted after a crash (kill -9 included) resumes from it with a governed rejoin (estimator and bound
start afresh).
Exit status: 0; 1 if a deadline was missed or a command broke a limit; 2 for a bad option.

Example: tipcast patient --listen 127.0.0.1:47000 --key tipcast.key --rate 100 --seconds 25
"""


def _check(estimator: str | None, checkpoint: Path | None, jsonl: Path | None, csv_path: Path | None,
           *values: float | None) -> None:
    if estimator is not None and checkpoint is not None:
        raise ValueError("give --estimator or --checkpoint, not both")
    if jsonl is not None and csv_path is not None:
        raise ValueError("give --jsonl or --csv, not both")
    for value, name in zip(values, ("--rate", "--seconds", "--watchdog-s", "--frame-rate"), strict=True):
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
    measured: Annotated[bool, typer.Option("--measured", help="with --ros: subscribe PSMn/measured_cp, "
                                           "record it, report the command-vs-measured distance")] = False,
    frame_rate: Annotated[float, typer.Option("--frame-rate", help="the surgeon's packet rate, Hz (its "
                                              "recording's rate)")] = 30.0,
    cpu: Annotated[int | None, typer.Option(min=0, help="run on this CPU only (the surgeon on another)")
                   ] = None,
    spin_us: Annotated[float, typer.Option("--spin-us", min=0, max=1e5, help="spin (not sleep) the last "
                                           "this many µs before each tick: on a core of its own")] = 0.0,
    realtime: Annotated[int | None, typer.Option(min=1, max=99, help="run the loop under SCHED_FIFO at this "
                                                 "priority (Linux; needs CAP_SYS_NICE)")] = None,
) -> None:
    if operator_topic is not None and not ros:
        raise ValueError("--operator-topic needs --ros")
    if measured and not ros:
        raise ValueError("--measured needs --ros")
    _check(estimator, checkpoint, jsonl, csv_path, rate, seconds, watchdog_s, frame_rate)
    host, port = parse_address(listen, "--listen")
    key_bytes = read_key(key)
    pin_to_cpu(cpu)  # before any thread starts (DDS, the prepare worker): they inherit it
    # local: numpy, the estimators and the ROS extra load only once the flags and the key are good
    from tipcast.cli.patient_run import PatientArgs, run

    run(PatientArgs(host=host, port=port, key=key_bytes, key_path=key, rate=rate, frame_rate=frame_rate,
                    ros=ros, jsonl=jsonl, csv_path=csv_path, seconds=seconds, json_path=json_path,
                    record=record, estimator=estimator, checkpoint=checkpoint, backend=backend,
                    pipeline=pipeline, data=data, task=task, watchdog_s=watchdog_s, playout_ms=playout_ms,
                    operator_topic=operator_topic, measured=measured, realtime=realtime, spin_us=spin_us))
