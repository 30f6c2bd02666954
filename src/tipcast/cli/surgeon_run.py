"""``tipcast surgeon`` after its light checks (``cli.surgeon``): read the recording (or subscribe the live
topic) and send."""

from __future__ import annotations

import json
import signal
from dataclasses import dataclass
from pathlib import Path

import typer

from tipcast.bridge.inputs import choose_trial, load_recording
from tipcast.bridge.poses import parse_ros_inputs
from tipcast.bridge.surgeon import send_recording
from tipcast.cli.options import condition as check_condition
from tipcast.io import write_json
from tipcast.kinematics import KinematicsError
from tipcast.kinematics.schema import ticks


@dataclass(frozen=True)
class SurgeonArgs:
    dest: tuple[str, int]
    key: bytes
    data: Path | None
    task: str
    trial: str | None
    ros_input: str | None
    rate: float | None
    channel: str | None
    seconds: float | None
    seed: int
    first_seq: int
    json_path: Path | None


def _live(a: SurgeonArgs, stop: list[bool]) -> dict:
    try:
        inputs = parse_ros_inputs(a.ros_input or "")
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--ros-input") from None
    try:
        # local: the optional extra tipcast[ros] (cyclonedds), for --ros-input only
        from tipcast.bridge.rosinput import RosPoseSource, send_live
    except ImportError as exc:
        raise typer.BadParameter(f"needs the ros extra: pip install 'tipcast[ros]' ({exc})",
                                 param_hint="--ros-input") from None
    source = RosPoseSource(inputs)
    typer.echo(f"tipcast surgeon: {', '.join(f'{s}={t}' for s, t in inputs)} -> {a.dest[0]}:{a.dest[1]}, "
               f"{'at arrival' if a.rate is None else f'{a.rate:g} Hz'}", err=True)
    return send_live(source, a.dest, a.key, a.rate, a.seconds, a.first_seq, stop=lambda: bool(stop))


def _recording(a: SurgeonArgs, stop: list[bool]) -> dict:
    if a.channel is not None:
        check_condition(a.channel)
    try:
        trials = load_recording(a.data, a.task)
    except KinematicsError as exc:
        raise typer.BadParameter(str(exc), param_hint="--data") from None
    try:
        chosen = choose_trial(trials, a.trial)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--trial") from None
    rate = chosen.rate_hz
    n = len(chosen) if a.seconds is None else min(len(chosen), ticks(a.seconds, rate, minimum=1))
    typer.echo(f"tipcast surgeon: {chosen.name} ({n} frames at {rate:g} Hz, {n / rate:.1f} s) -> "
               f"{a.dest[0]}:{a.dest[1]}, condition {a.channel or 'none'}", err=True)
    report = send_recording(chosen.frames[:n], a.dest, a.key, a.channel, seed=a.seed, name=chosen.name,
                            first_seq=a.first_seq, rate_hz=rate, stop=lambda: bool(stop))
    report["trial"] = chosen.name
    return report


def run(a: SurgeonArgs) -> None:
    """Send, then print (and with --json write) the report; SIGINT / SIGTERM stop it cleanly."""
    stopped: list[bool] = []
    previous = {sig: signal.signal(sig, lambda *_: stopped.append(True))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        report = _live(a, stopped) if a.ros_input is not None else _recording(a, stopped)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    typer.echo(json.dumps(report, indent=2))
    if a.json_path is not None:
        write_json(report, a.json_path)
