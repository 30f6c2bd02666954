"""``tipcast patient`` after its light checks (``cli.patient``): fit or load the pipeline, open the sinks,
run the loop. Imported only once the flags and the key are known to be good: it loads numpy, the
estimators and (for --ros / --record) cyclonedds and rosbags."""

from __future__ import annotations

import json
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

import typer

from tipcast.bridge.live import CommandSnapshot, LivePipeline, build_pipeline
from tipcast.bridge.patient import Patient, PatientConfig
from tipcast.bridge.sinks import CsvSink, FanOut, JsonlSink, Sink
from tipcast.cli.options import estimator_name, load_trials
from tipcast.io import write_json
from tipcast.runtime.pipeline import PIPELINE_FILE, Pipeline


@dataclass(frozen=True)
class PatientArgs:
    """The command's options, checked by ``cli.patient`` (address parsed, key read)."""

    host: str
    port: int
    key: bytes
    key_path: Path
    rate: float | None
    frame_rate: float
    ros: bool
    jsonl: Path | None
    csv_path: Path | None
    seconds: float | None
    json_path: Path | None
    record: Path | None
    estimator: str | None
    checkpoint: Path | None
    backend: str
    pipeline: Path | None
    data: Path | None
    task: str
    watchdog_s: float
    playout_ms: float
    operator_topic: str | None
    measured: bool
    realtime: int | None
    spin_us: float = 0.0


def _model(a: PatientArgs) -> Pipeline:
    if a.pipeline is not None and (a.pipeline / PIPELINE_FILE).is_file():
        return Pipeline.load(a.pipeline, backend=None if a.checkpoint is None else a.backend)
    model = build_pipeline(load_trials(a.data, a.task), a.estimator,
                           None if a.checkpoint is None else str(a.checkpoint), a.backend)
    if a.pipeline is not None:
        model.save(a.pipeline)
    return model


def ros_extra(option: str):  # noqa: ANN201  (a module)
    try:
        # local: the optional extra tipcast[ros] (cyclonedds, rosbags); only --ros and --record need it
        from tipcast.bridge import rosextra
    except ImportError as exc:
        raise typer.BadParameter(f"needs the ros extra: pip install 'tipcast[ros]' ({exc})",
                                 param_hint=option) from None
    return rosextra


def _sinks(a: PatientArgs) -> list[Sink]:
    sinks: list[Sink] = []
    if a.ros:
        extra = ros_extra("--ros")
        sinks.append(extra.RosSink(extra.RosConfig(operator_topic=a.operator_topic, measured=a.measured)))
    if a.jsonl is not None:
        sinks.append(JsonlSink(a.jsonl))
    if a.csv_path is not None:
        sinks.append(CsvSink(a.csv_path))
    return sinks


def _realtime(priority: int) -> None:
    """SCHED_FIFO for this process: a 1 kHz loop on a busy machine is otherwise descheduled for whole
    time slices (milliseconds) by whatever else runs; a robot's control PC would do the same."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        raise RuntimeError(f"--realtime {priority}: cannot switch to SCHED_FIFO ({exc})") from None


def run(a: PatientArgs) -> None:
    """Run the patient with checked options; exit 1 if a deadline was missed or a command broke a limit."""
    if a.estimator is not None:
        estimator_name(a.estimator, "--estimator")
    # (an unknown --backend is refused where the checkpoint is loaded: importing the list loads torch)
    model = _model(a)
    config = PatientConfig(host=a.host, port=a.port, rate_hz=a.rate, frame_rate_hz=a.frame_rate,
                           seconds=a.seconds, watchdog_s=a.watchdog_s, playout_s=a.playout_ms / 1e3,
                           spin_s=a.spin_us / 1e6)
    snapshot = None if a.pipeline is None else CommandSnapshot(a.pipeline / "last_command.bin")
    sinks = _sinks(a)
    recorder = None if a.record is None else ros_extra("--record").BagRecorder(a.record)

    def on_listen(address: tuple[str, int]) -> None:
        typer.echo(f"tipcast patient: listening on {address[0]}:{address[1]} (HMAC-SHA256, key from "
                   f"{a.key_path}), {config.tick_rate:g} Hz, sink: "
                   f"{', '.join(type(s).__name__ for s in sinks) or 'none'}", err=True)

    if a.realtime is not None:
        _realtime(a.realtime)
    ros = sinks[0] if a.ros else None
    presence = ros.poll_operator if ros is not None and a.operator_topic else None  # type: ignore[attr-defined]
    patient = Patient(config, LivePipeline(model, a.key), FanOut(sinks), snapshot, recorder, on_listen,
                      presence, measured=ros.poll_measured if ros is not None and a.measured else None)  # type: ignore[attr-defined]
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
    if a.json_path is not None:
        write_json({"command": "tipcast " + " ".join(sys.argv[1:]), **summary}, a.json_path)
    if summary["deadline_misses"] or summary["limit_violations"]:
        raise typer.Exit(code=1)
