"""``tipcast surgeon``: a recording as authenticated packets at its rate (thin: tipcast.bridge.surgeon)."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Annotated

import typer

from tipcast.bridge.surgeon import send_recording
from tipcast.cli.app import app
from tipcast.cli.options import condition as check_condition
from tipcast.cli.options import load_trials, positive
from tipcast.cli.patient import _key, parse_address
from tipcast.io import write_json
from tipcast.kinematics import split_by_user
from tipcast.kinematics.schema import ticks
from tipcast.runtime.session import pick_trial

_HELP = """Send a recording's frames to a patient at the recording's rate, as HMAC-authenticated packets.

--condition c1..c6 / b1..b3 or a netem string: the study's channel (loss and delay) is applied here,
before sending; --condition none: nothing is dropped here (the network itself loses packets). The
surgeon never waits for the patient; a restarted surgeon continues with --first-seq (the patient refuses
sequence numbers it has seen).

Example: tipcast surgeon --to 127.0.0.1:47000 --key tipcast.key --condition c3 --seconds 20
"""


@app.command("surgeon", help=_HELP)
def surgeon_command(
    to: Annotated[str, typer.Option(help="the patient's HOST:PORT")],
    key: Annotated[Path, typer.Option(help="shared HMAC-SHA256 key file (>= 16 bytes, mode 600)")],
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root (holding <task>/); default: synthetic")
                    ] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    trial: Annotated[str | None, typer.Option(help="trial name; default: the first test-user trial")] = None,
    condition: Annotated[str, typer.Option(help="c1..c6, b1..b3, a netem string, or none")] = "none",
    seconds: Annotated[float | None, typer.Option(help="send at most this much of the trial")] = None,
    seed: Annotated[int, typer.Option(help="channel trace seed")] = 0,
    first_seq: Annotated[int, typer.Option("--first-seq", min=0, help="sequence number of the first frame")
                         ] = 0,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the report as JSON here")] = None,
) -> None:
    dest = parse_address(to, "--to")
    key_bytes = _key(key)
    channel = None if condition.strip().lower() == "none" else condition
    if channel is not None:
        check_condition(channel)
    if seconds is not None:
        positive(seconds, "--seconds")
    trials = load_trials(data, task)
    chosen = pick_trial(trials, split_by_user(trials).test, trial)
    rate = chosen.rate_hz  # the recording's own rate: its packets are its frames
    n = len(chosen) if seconds is None else min(len(chosen), ticks(seconds, rate, minimum=1))
    stopped: list[bool] = []
    previous = {sig: signal.signal(sig, lambda *_: stopped.append(True))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    typer.echo(f"tipcast surgeon: {chosen.name} ({n} frames, {n / rate:.1f} s) -> "
               f"{dest[0]}:{dest[1]}, condition {condition}", err=True)
    try:
        report = send_recording(chosen.frames[:n], dest, key_bytes, channel, seed=seed, name=chosen.name,
                                first_seq=first_seq, rate_hz=rate, stop=lambda: bool(stopped))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    report["trial"] = chosen.name
    typer.echo(json.dumps(report, indent=2))
    if json_path is not None:
        write_json(report, json_path)
