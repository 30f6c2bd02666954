"""Validation of the options several commands share: each bad value is a ``typer.BadParameter`` naming its
option (one line, exit code 2, under ``cli.errors``), raised before any work starts."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import typer

from tipcast.estimators.registry import NAMES
from tipcast.kinematics import KinematicsError, Split, Trial, load_or_synthesize, split_by_user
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


def positive(value: float, option: str) -> float:
    """A duration or rate that must be > 0 (typer's ``min=`` is inclusive)."""
    if not value > 0:
        raise typer.BadParameter(f"must be > 0, got {value:g}", param_hint=option)
    return value


def load_trials(data: Path | None, task: str) -> list[Trial]:
    """The task's trials under ``--data`` (synthetic without it); a loader error names ``--data``."""
    try:
        return load_or_synthesize(data, task)
    except KinematicsError as exc:
        raise typer.BadParameter(str(exc), param_hint="--data") from None


def load_split(data: Path | None, task: str) -> Split:
    return split_by_user(load_trials(data, task))
