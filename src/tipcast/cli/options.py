"""Validation of the options several commands share: each bad value is a ``typer.BadParameter`` naming its
option (one line, exit code 2, under ``cli.errors``), raised before any work starts."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer

from tipcast.cli.checks import positive as positive  # re-exported: the light checks live there
from tipcast.estimators.registry import NAMES
from tipcast.kinematics import KinematicsError, Split, Trial, load_or_synthesize
from tipcast.kinematics.sources import Source, load_sources, split_sources
from tipcast.network import ChannelConfig, TcParseError, parse_tc, resolve_condition
from tipcast.neural.registry import MODEL_NAMES


def names(text: str) -> list[str]:
    """The items of a comma-separated option, blanks dropped."""
    return [x.strip() for x in text.split(",") if x.strip()]


def one_of(value: str, allowed: Iterable[str], option: str, what: str) -> str:
    allowed = tuple(allowed)
    if value not in allowed:
        raise typer.BadParameter(f"unknown {what} {value!r}; expected one of {', '.join(allowed)}",
                                 param_hint=option)
    return value


def name_list(text: str, allowed: Sequence[str], option: str, what: str, allow_empty: bool = False
              ) -> list[str]:
    """The names of a comma-separated option, each one of ``allowed``; an empty list only if allowed."""
    items = names(text)
    if not items and not allow_empty:
        raise typer.BadParameter(f"empty list; give at least one of {', '.join(allowed)}", param_hint=option)
    return [one_of(x, allowed, option, what) for x in items]


def estimator_name(name: str, option: str = "--estimator") -> str:
    return one_of(name, NAMES, option, "estimator")


def estimator_list(text: str, option: str = "--estimators", allow_empty: bool = False) -> list[str]:
    return name_list(text, NAMES, option, "estimator", allow_empty)


def model_name(name: str, option: str = "--model") -> str:
    return one_of(name, MODEL_NAMES, option, "model")


def condition(text: str, option: str = "--condition") -> ChannelConfig:
    """A preset id, ``matrix P_B P_G`` or a tc-style string."""
    try:
        return resolve_condition(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint=option) from None


def condition_list(text: str, option: str = "--conditions") -> list[str]:
    """Comma-separated preset ids, or ';'-separated tc-style strings (whose own syntax has commas)."""
    items = [c.strip() for c in text.split(";") if c.strip()] if ";" in text else names(text)
    if not items:
        raise typer.BadParameter("empty list; give at least one condition, e.g. c3", param_hint=option)
    for c in items:
        condition(c, option)
    return items


def netem(text: str, option: str = "--netem") -> ChannelConfig:
    """A tc-netem string only (every bad string, "" included, is an error; a preset id is not a netem)."""
    try:
        spec = parse_tc(text)
    except TcParseError as exc:
        raise typer.BadParameter(str(exc), param_hint=option) from None
    return ChannelConfig(loss=spec.loss, delay=spec.delay, deadline_s=spec.deadline_s, name=text.strip())


# The largest counts and durations a command takes: far above any real use, below what would exhaust the
# memory or run for weeks (a count is also what arrays are sized by). Checked with ``bounded``.
MAX_STEPS = 10_000_000  # optimisation steps (the protocol's runs: 3,000) or simulated packets (93 h at 30 Hz)
MAX_MINUTES = 7 * 24 * 60.0  # a wall-clock cap of a week
MAX_SECONDS = 3600.0  # a demo streams at most an hour (a trial is minutes)
MAX_TRACES = 1000  # loss traces per trial (the protocol: 5)
MAX_TRIALS = 10_000  # Optuna trials
MAX_SEEDS = 100  # training seeds per model
MAX_TICKS = 10_000_000  # timed ticks of the latency benchmark
MAX_THREADS = 256
MAX_RATE = 100_000.0  # garbage datagrams per second (the injector's own cap is 50,000)
MAX_SEED = 2**32 - 1  # numpy's seeds are 32-bit words; torch takes 64 bits


def bounded(value: float, option: str, lo: float, hi: float, lo_open: bool = False) -> float:
    """``value`` if finite and in [lo, hi] ((lo, hi] with ``lo_open``), else a usage error naming it."""
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise typer.BadParameter(f"must be in {interval}, got {value:g}", param_hint=option)
    return value


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask: a container's or ``taskset``'s share), not
    the machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def capped_workers(workers: int | None, option: str = "--workers") -> int:
    """Worker processes: at most the usable cores (each is one single-threaded process: more only share
    the same cores, and each holds its own copy of the data and models, see docs/HARDENING.md); saying so
    on stderr when capped. None: the usable cores."""
    cores = usable_cores()
    if workers is None:
        return cores
    bounded(workers, option, 1, 1 << 20)
    if workers > cores:
        typer.echo(f"note: {option} {workers} capped at {cores}, the usable cores of this process", err=True)
        return cores
    return workers


def load_trials(data: Path | None, task: str) -> list[Trial]:
    """The task's trials under ``--data`` (synthetic without it); a loader error names ``--data``."""
    try:
        return load_or_synthesize(data, task)
    except KinematicsError as exc:
        raise typer.BadParameter(str(exc), param_hint="--data") from None


# The data options of train, evaluate, benchmark and tune (docs/RECORDINGS.md, "Several datasets")
DataOption = Annotated[list[Path] | None, typer.Option(
    "--data", metavar="<dir>",
    help="a JIGSAWS root (holding <task>/) or a `tipcast import` folder; repeat it to pool several (users "
         "that clash become <folder>:<user>); default: built-in synthetic data")]
TaskOption = Annotated[list[str] | None, typer.Option(
    "--task", metavar="<task>",
    help="task under each JIGSAWS --data (repeat it, or Knot_Tying,Needle_Passing, for several); default "
         "Knot_Tying")]
RateOption = Annotated[float | None, typer.Option(
    "--rate", metavar="<hz>", help="resample all the data to this rate (Hz); needed when the --data differ "
                                   "in rate")]
TestUsersOption = Annotated[str | None, typer.Option(
    "--test-users", metavar="<users>", help="test users, comma-separated (with --val-users; the rest train), "
                                            "e.g. E,I")]
ValUsersOption = Annotated[str | None, typer.Option(
    "--val-users", metavar="<users>", help="validation users, comma-separated (with --test-users), e.g. C")]


def task_list(task: Sequence[str] | str | None) -> list[str]:
    """``--task`` values (each may be a comma list) -> task names, in order; default Knot_Tying."""
    items = [task] if isinstance(task, str) else list(task or ["Knot_Tying"])
    tasks = [t.strip() for item in items for t in item.split(",")]
    if not all(tasks):
        raise typer.BadParameter(f"empty task name in {','.join(items)!r} (e.g. Knot_Tying,Needle_Passing)",
                                 param_hint="--task")
    if len(set(tasks)) != len(tasks):
        raise typer.BadParameter(f"a task is named twice in {','.join(items)!r}", param_hint="--task")
    return tasks


@dataclass
class Data:
    """What the data options resolved to: the sources, their split and how to name them in a report."""

    sources: list[Source]
    split: Split
    tasks: list[str]

    @property
    def rate_hz(self) -> float:
        return self.split.train[0].rate_hz

    @property
    def label(self) -> str:
        return "synthetic" if self.sources[0].root is None else ", ".join(str(s.root) for s in self.sources)

    def describe(self) -> dict[str, Any]:
        """For a checkpoint and a report: the rate and units, and each dataset's name, path and hash."""
        return {"rate_hz": self.rate_hz, "units": self.sources[0].describe()["units"],
                "datasets": [s.describe() for s in self.sources],
                "split": {k: list(getattr(self.split.users, k)) for k in ("train", "val", "test")}}


def load_data(data: Sequence[Path] | Path | None, task: Sequence[str] | str | None = None,
              rate: float | None = None, test_users: str | None = None, val_users: str | None = None) -> Data:
    """The data options of a command, loaded and split; any problem is one line naming the option."""
    roots = [data] if isinstance(data, Path | str) else list(data or [])
    tasks = task_list(task)
    if rate is not None:
        bounded(rate, "--rate", 0, 1e5, lo_open=True)
    if not roots and len(tasks) > 1:
        raise typer.BadParameter(f"{len(tasks)} tasks need --data (the built-in synthetic data is one task)",
                                 param_hint="--task")
    try:
        sources = load_sources(roots, tasks, rate_hz=rate)
    except KinematicsError as exc:
        raise typer.BadParameter(str(exc), param_hint="--data") from None
    test = None if test_users is None else names(test_users)
    val = None if val_users is None else names(val_users)
    try:
        split = split_sources(sources, test, val)
    except KinematicsError as exc:  # the message names the option (--test-users, a manifest's split)
        raise typer.BadParameter(str(exc), param_hint="--test-users/--val-users" if test_users or val_users
                                 else "--data") from None
    return Data(sources, split, tasks)


def load_split(data: Sequence[Path] | Path | None, task: Sequence[str] | str | None = "Knot_Tying",
               **kw: Any) -> Split:
    return load_data(data, task, **kw).split
