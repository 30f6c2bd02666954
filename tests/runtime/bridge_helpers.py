"""Shared pieces of the patient / surgeon tests: a key file, a free port, a fitted model on synthetic data."""

from __future__ import annotations

import os
import secrets
import socket
import threading
import time
from pathlib import Path

import numpy as np

from tipcast.bridge.live import build_pipeline
from tipcast.bridge.surgeon import send_recording
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.kinematics.trial import Trial
from tipcast.runtime.pipeline import Pipeline


def key_file(directory: Path) -> tuple[Path, bytes]:
    path = directory / "tipcast.key"
    key = secrets.token_bytes(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    return path, key


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_bound(port: int, timeout_s: float = 120.0, host: str = "127.0.0.1") -> bool:
    """Wait until someone holds UDP ``port`` (our own bind then fails): the patient is listening."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                return True
        time.sleep(0.05)
    return False


class Saved:
    """A fitted pipeline saved once; ``load()`` gives a fresh copy per run (a pipeline holds one stream)."""

    def __init__(self, pipeline: Pipeline, directory: Path) -> None:
        self.directory = directory
        pipeline.save(directory)
        self.limits = pipeline.limits

    def load(self) -> Pipeline:
        return Pipeline.load(self.directory)


def synthetic(directory: Path) -> tuple[Saved, Trial]:
    """Damped velocity fitted on the synthetic task (calibrated on its user C), and a test-user trial."""
    trials = load_or_synthesize(None, "Knot_Tying")
    return Saved(build_pipeline(trials), directory), split_by_user(trials).test[0]


def surgeon_thread(frames: np.ndarray, port: int, key: bytes, condition: str | None = "c3",
                   delay_s: float = 0.0, first_seq: int = 0,
                   host: str = "127.0.0.1", wait_for_patient: bool = False) -> tuple[threading.Thread, dict]:
    """``send_recording`` in a thread after ``delay_s`` (and, with ``wait_for_patient``, once the port is
    taken); the report lands in the returned dict."""
    report: dict = {}
    stop = threading.Event()

    def run() -> None:
        if stop.wait(delay_s):
            return
        if wait_for_patient and not wait_bound(port, host=host):
            return
        report.update(send_recording(frames, (host, port), key, condition, first_seq=first_seq,
                                     stop=stop.is_set))

    t = threading.Thread(target=run, daemon=True)
    t.start()
    report["_stop"] = stop
    return t, report
