"""The ``tipcast`` typer app that every command module registers itself on, and which loads them lazily.

It lives apart from ``cli.main`` so that ``python -m tipcast.cli.main`` works: run as ``__main__``, that
module would otherwise be a second copy whose ``app`` the commands never reach.

A command's module is imported only when that command runs (``LazyGroup``): the modules load torch,
pandas, matplotlib, the estimators, and ``tipcast --help`` or a bad flag of ``tipcast patient`` must not
wait seconds for them. ``COMMANDS`` names each command's module and the first line of its help (what the
command list shows without importing it; tests/cli/test_help.py checks that it matches the module's).
"""

from __future__ import annotations

import importlib
from typing import Any

import click
import typer

from tipcast.cli.errors import TipcastGroup

# What a user reads (``tipcast --help``): plain text, no RST; each command's help is one line saying what it
# does, then an "Example:" line (tests/cli/test_help.py holds every command to that).
HELP = """Estimate a surgical robot's tool-tip position while the network loses the packets that carry it.

Exit status: 0 on success; 2 for a bad option, file or value (one 'error:' line on stderr); 1 when a run
could not go on (TIPCAST_DEBUG=1 shows the traceback).

Example: tipcast evaluate --estimators hold-last,damped-velocity --conditions c3,b2
"""

#: command -> (the module that registers it, the first line of its help)
COMMANDS: dict[str, tuple[str, str]] = {
    "bench-latency": ("tipcast.cli.bench_latency",
        "Time each estimator's live path one tick at a time: p50 / p99 / max in microseconds."),
    "benchmark": ("tipcast.cli.benchmark",
        "Train and score every estimator (classical and neural) on every loss condition, and write a "
        "report."),
    "demo": ("tipcast.cli.demo",
        "Stream a trial over UDP through a lossy channel and estimate it live on the trial's clock."),
    "evaluate": ("tipcast.cli.evaluate",
        "Fit each estimator on the training users and score it on the test users under each loss "
        "condition."),
    "export": ("tipcast.cli.export",
        "Export a trained model as ONNX or TorchScript and check it against PyTorch on random inputs."),
    "import": ("tipcast.cli.import_data",
        "Import a recording (CSV/TSV/text, Parquet, ROS bags, JIGSAWS) onto the tick grid as a dataset."),
    "inspect": ("tipcast.cli.import_data",
        "Summarise a recording or a dataset: trials, users, duration, rate, jitter, pauses, ranges, "
        "problems."),
    "patient": ("tipcast.cli.patient",
        "Listen for the surgeon's authenticated packets and command the robot, one tick at a time."),
    "simulate": ("tipcast.cli.simulate",
        "Simulate one loss trace of a channel and print its measured statistics beside the analytic ones."),
    "surgeon": ("tipcast.cli.surgeon",
        "Send a recording's frames to a patient at the recording's rate, as HMAC-authenticated packets."),
    "train": ("tipcast.cli.train",
        "Train a neural estimator on users B, D, F, G, H and choose it on user C (test users E, I "
        "untouched)."),
    "fit-head": ("tipcast.cli.train",
        "Fit a trained checkpoint's error head on the training users and recalibrate its bound on user C."),
    "tune": ("tipcast.cli.tune",
        "Search a neural estimator's hyper-parameters with Optuna, scoring each trial on user C only."),
}


def load_all() -> None:
    """Import every command's module (tests and documentation tools that walk all the commands)."""
    for module, _ in COMMANDS.values():
        importlib.import_module(module)


class LazyGroup(TipcastGroup):
    """The root group: a command's module is imported when the command is resolved, not before; the command
    list (``tipcast --help``) is drawn from ``COMMANDS`` for the commands not loaded yet."""

    _listing = False

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(COMMANDS))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is not None or cmd_name not in COMMANDS:
            return cmd
        module, line = COMMANDS[cmd_name]
        if self._listing:  # only the name and its line are shown: no import
            return click.Command(cmd_name, help=line)
        importlib.import_module(module)
        short, markup = app.pretty_exceptions_short, app.rich_markup_mode
        for info in app.registered_commands:
            if info.name == cmd_name:
                cmd = typer.main.get_command_from_info(info, pretty_exceptions_short=short,
                                                       rich_markup_mode=markup)
                self.add_command(cmd, cmd_name)
                return cmd
        return None

    def format_help(self, ctx: click.Context, formatter: Any) -> None:
        self._listing = True
        try:
            super().format_help(ctx, formatter)
        finally:
            self._listing = False


app = typer.Typer(cls=LazyGroup, add_completion=False, no_args_is_help=True, help=HELP)


@app.callback()
def _root() -> None:
    # A callback keeps ``tipcast <command>`` a group even while only one command is registered
    # (typer otherwise runs a lone command directly and rejects its name as an extra argument).
    pass
