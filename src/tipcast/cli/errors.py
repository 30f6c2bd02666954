"""The CLI's error policy, in one place: every failure is one line on stderr and an exit code.

- A user's mistake exits 2 with ``error: …`` naming the option or file: typer/click usage errors (bad or
  missing option, value out of range), and the ``ValueError`` family the packages raise for bad input
  (``KinematicsError``, ``TcParseError``, ``BenchmarkConfigError``, ``CheckpointError``, ``PacketError``,
  a bad training config), and ``FileNotFoundError`` of an input.
- A run that could not go on exits 1 with one line: ``LockHeldError`` (another run holds the folder), an
  ``OSError`` (port taken, disk full), a ``RuntimeError``; anything else is a bug, shown as
  ``error: internal error (Type: …)``, as is ``NotFittedError`` (the command used an unfitted estimator).
- Never a traceback, unless ``TIPCAST_DEBUG=1``: then the exception propagates and typer prints it.

``TipcastGroup`` is the root click group (``typer.Typer(cls=TipcastGroup)``), so the policy covers the
console script, ``python -m tipcast`` and ``typer.testing.CliRunner`` alike.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from typing import Any

import typer
from typer.core import TyperGroup

USAGE, FAILURE = 2, 1


class CommandFailed(typer.TyperException):
    """An exception of a command, turned into its one line and exit code (typer prints nothing for it)."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def debug() -> bool:
    return os.environ.get("TIPCAST_DEBUG") == "1"


def one_line(text: str) -> str:
    """``text``'s lines joined by spaces (the spaces inside a line, e.g. in a quoted value, are kept)."""
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def classify(exc: Exception) -> tuple[str, int]:
    """(message, exit code) of an exception raised by a command."""
    text = one_line(str(exc))
    # looked up, not imported: the estimators load numpy and scipy, and an exception can only be a
    # NotFittedError if a command has already imported them
    base = sys.modules.get("tipcast.estimators.base")
    # (a NotFittedError is a ValueError too, but never the user's mistake)
    if base is not None and isinstance(exc, base.NotFittedError):
        return f"internal error ({type(exc).__name__}: {text})", FAILURE
    if isinstance(exc, ValueError | FileNotFoundError):
        return text or type(exc).__name__, USAGE
    if isinstance(exc, OSError | RuntimeError):  # LockHeldError, TaskFailedError are RuntimeErrors
        return text or type(exc).__name__, FAILURE
    return f"internal error ({type(exc).__name__}: {text}); TIPCAST_DEBUG=1 shows the traceback", FAILURE


def _usage_line(exc: typer.TyperException) -> str:
    """click's message of a usage error, with click's pointer to the help on the same line."""
    text = one_line(exc.format_message())
    ctx = getattr(exc, "ctx", None)
    if ctx is not None and exc.exit_code == USAGE:
        text += f" (see '{ctx.command_path} --help')"
    return text


class TipcastGroup(TyperGroup):
    """The root group: runs every command under the error policy above."""

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (typer.TyperException, typer.Exit, typer.Abort, BrokenPipeError, KeyboardInterrupt):
            raise  # usage errors and exits are click's to report; typer handles a closed pipe and Ctrl-C
        except Exception as exc:
            if debug():
                raise
            # converted here, not in main(): typer would turn an EOFError into a bare "Aborted."
            raise CommandFailed(*classify(exc)) from exc

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True, **extra: Any) -> Any:
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) else 0  # non-standalone: an Exit's code, else the return value
        except typer.TyperException as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # `tipcast` alone: typer already printed the help
                code = USAGE
            else:
                typer.echo(f"error: {_usage_line(exc)}", err=True)
                code = exc.exit_code
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            code = FAILURE
        if standalone_mode:
            sys.exit(code)
        return code
