"""``tipcast surgeon``: a recording, or a live ROS 2 pose, as authenticated packets (thin: tipcast.bridge).

This module checks the flags and the key with light imports only; ``cli.surgeon_run`` (numpy, the
recordings' readers, cyclonedds for --ros-input) is imported after that.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.app import app
from tipcast.cli.checks import parse_address, pin_to_cpu, positive, read_key

_HELP = """Send a recording's frames to a patient at the recording's rate, as HMAC-authenticated packets.

--data: a JIGSAWS root (with --task), an imported dataset (tipcast import), a ROS bag (run.mcap, .db3,
.bag or a bag folder) or a table tipcast import reads; --trial picks the trial. --ros-input TOPIC[,TOPIC]
sends a live geometry_msgs/PoseStamped topic instead (a console's MTMR/measured_cp, a PSM's
setpoint_cp; left=/right= names the arm), one packet per message or resampled at --rate.
--condition c1..c6 / b1..b3 or a netem string: the study's channel (loss and delay) is applied here,
before sending; --condition none: nothing is dropped here (the network itself loses packets). The
surgeon never waits for the patient; a restarted surgeon continues with --first-seq (the patient refuses
sequence numbers it has seen). The patient's --frame-rate must be the rate sent.

Example: tipcast surgeon --to 127.0.0.1:47000 --key tipcast.key --condition c3 --seconds 20
"""


@app.command("surgeon", help=_HELP)
def surgeon_command(
    to: Annotated[str, typer.Option(help="the patient's HOST:PORT")],
    key: Annotated[Path, typer.Option(help="shared HMAC-SHA256 key file (>= 16 bytes, mode 600)")],
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root, dataset folder, bag or recording; "
                                              "default: synthetic")] = None,
    task: Annotated[str, typer.Option(help="task folder under a JIGSAWS --data")] = "Knot_Tying",
    trial: Annotated[str | None, typer.Option(help="trial name; default: the first test-user trial")] = None,
    ros_input: Annotated[str | None, typer.Option("--ros-input", help="live PoseStamped topic(s), e.g. "
                                                  "MTMR/measured_cp or left=MTML/measured_cp,right=...")
                         ] = None,
    rate: Annotated[float | None, typer.Option(help="with --ros-input: resample at this rate, Hz (default: "
                                               "one packet per message)")] = None,
    condition: Annotated[str, typer.Option(help="c1..c6, b1..b3, a netem string, or none")] = "none",
    seconds: Annotated[float | None, typer.Option(help="send at most this much of the trial")] = None,
    seed: Annotated[int, typer.Option(help="channel trace seed")] = 0,
    first_seq: Annotated[int, typer.Option("--first-seq", min=0, help="sequence number of the first frame")
                         ] = 0,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the report as JSON here")] = None,
    cpu: Annotated[int | None, typer.Option(min=0, help="run on this CPU only (the patient on another)")
                   ] = None,
) -> None:
    dest = parse_address(to, "--to")
    channel = None if condition.strip().lower() == "none" else condition
    if ros_input is not None and (data is not None or trial is not None):
        raise ValueError("give --ros-input or --data/--trial, not both")
    if ros_input is not None and channel is not None:
        raise ValueError("--ros-input sends through the real network only: use --condition none")
    if rate is not None and ros_input is None:
        raise ValueError("--rate is for --ros-input (a recording is sent at its own rate)")
    for value, name in ((seconds, "--seconds"), (rate, "--rate")):
        if value is not None:
            positive(value, name)
    key_bytes = read_key(key)
    pin_to_cpu(cpu)
    # local: numpy, the readers and cyclonedds load only once the flags and the key are good
    from tipcast.cli.surgeon_run import SurgeonArgs, run

    run(SurgeonArgs(dest=dest, key=key_bytes, data=data, task=task, trial=trial, ros_input=ros_input,
                    rate=rate, channel=channel, seconds=seconds, seed=seed, first_seq=first_seq,
                    json_path=json_path))
