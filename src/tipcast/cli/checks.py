"""The checks of ``tipcast patient`` / ``tipcast surgeon`` that need no heavy import (standard library and
typer only): an address, a key file, a positive number. They run before the commands load numpy, the
estimators or cyclonedds, so a bad flag answers at once (tests/cli/test_startup.py)."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from tipcast.keyfile import load_key


def parse_address(text: str, option: str) -> tuple[str, int]:
    """HOST:PORT (IPv4 or a name; port 0..65535)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise typer.BadParameter(f"expected HOST:PORT, got {text!r}", param_hint=option)
    return host, int(port)


def read_key(path: Path) -> bytes:
    """The shared key of ``--key`` (``tipcast.keyfile.load_key``); a bad file names the option."""
    try:
        return load_key(path)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--key") from exc


def positive(value: float, option: str) -> float:
    """A duration or rate that must be > 0 (typer's ``min=`` is inclusive)."""
    if not value > 0:
        raise typer.BadParameter(f"must be > 0, got {value:g}", param_hint=option)
    return value


def pin_to_cpu(cpu: int | None, option: str = "--cpu") -> None:
    """Run this process (and every thread it starts later) on CPU ``cpu`` only: the 1 kHz patient on one
    core and the surgeon on another (docs/ROBOT.md). A CPU this process may not use names the choices."""
    if cpu is None:
        return
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if cpu not in allowed:
        raise typer.BadParameter(f"CPU {cpu} is not available; this process may use "
                                 f"{', '.join(map(str, allowed)) or 'none (no affinity on this platform)'}",
                                 param_hint=option)
    os.sched_setaffinity(0, {cpu})


__all__ = ["parse_address", "pin_to_cpu", "positive", "read_key"]
