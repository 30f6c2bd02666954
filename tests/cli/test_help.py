"""What a user reads first: ``tipcast --help`` and every command's help (issue 28, item 7).

Plain text (no RST ````double backticks````), no maintenance command (README's tables are re-rendered by
``make readme``), and each command says in one line what it does and shows an example that parses.
"""

from __future__ import annotations

import inspect
import shlex

import pytest
import typer
from typer.testing import CliRunner

from tipcast.cli.app import COMMANDS as LAZY
from tipcast.cli.main import app, load_all

load_all()  # the commands are imported when they run (cli.app.LazyGroup); here every one is walked
COMMANDS = sorted(typer.main.get_command(app).commands)
WIDE = {"TERMINAL_WIDTH": "200", "COLUMNS": "200"}  # rich would otherwise wrap an example line at 80


def _help(*args: str) -> str:
    res = CliRunner().invoke(app, [*args, "--help"], env=WIDE)
    assert res.exit_code == 0, res.output
    return res.output


def _doc(name: str) -> str:
    return inspect.cleandoc(typer.main.get_command(app).commands[name].help or "")


def test_the_command_list_has_no_maintenance_command_and_the_users_commands() -> None:
    assert "readme" not in COMMANDS
    assert {"train", "evaluate", "benchmark", "demo", "simulate"} <= set(COMMANDS)
    res = CliRunner().invoke(app, ["readme"])
    assert res.exit_code == 2 and "No such command 'readme'" in res.output


@pytest.mark.parametrize("args", [(), *((c,) for c in COMMANDS)], ids=lambda a: " ".join(a) or "tipcast")
def test_help_pages_have_no_rst_markup(args: tuple[str, ...]) -> None:
    text = _help(*args)
    assert "``" not in text
    assert "Example: tipcast " in text  # the example is shown, not only written in the source


@pytest.mark.parametrize("name", COMMANDS)
def test_each_command_says_in_one_line_what_it_does(name: str) -> None:
    first = _doc(name).split("\n\n")[0]
    assert "\n" not in first and len(first) <= 110 and first.endswith("."), first
    assert first in _help()  # the command list shows that line whole (on a wide terminal)


@pytest.mark.parametrize("name", COMMANDS)
def test_each_commands_example_names_the_command_and_only_options_it_has(name: str) -> None:
    examples = [line for line in _doc(name).splitlines() if line.startswith("Example: ")]
    assert len(examples) == 1, f"{name}: expected one 'Example: tipcast {name} ...' line"
    args = shlex.split(examples[0].removeprefix("Example: "))
    assert args[:2] == ["tipcast", name]
    # --help is eager: click has parsed every option name before it answers, so an unknown or misspelt
    # option in the example exits 2 here
    res = CliRunner().invoke(app, [*args[1:], "--help"], env=WIDE)
    assert res.exit_code == 0, res.output


def test_the_lazy_command_table_matches_each_commands_module_and_first_line() -> None:
    infos = {info.name: info for info in app.registered_commands}
    assert set(LAZY) == set(infos) == set(COMMANDS)
    for name, (module, line) in LAZY.items():
        assert infos[name].callback.__module__ == module, name
        assert _doc(name).split("\n\n")[0] == line, name
