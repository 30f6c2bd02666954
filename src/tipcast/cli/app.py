"""The ``tipcast`` typer app that every command module registers itself on.

It lives apart from ``cli.main`` so that ``python -m tipcast.cli.main`` works: run as ``__main__``, that
module would otherwise be a second copy whose ``app`` the commands never reach.
"""

from __future__ import annotations

import typer

from tipcast.cli.errors import TipcastGroup

# What a user reads (``tipcast --help``): plain text, no RST; each command's help is one line saying what it
# does, then an "Example:" line (tests/cli/test_help.py holds every command to that).
HELP = """Estimate a surgical robot's tool-tip position while the network loses the packets that carry it.

Exit status: 0 on success; 2 for a bad option, file or value (one 'error:' line on stderr); 1 when a run
could not go on (TIPCAST_DEBUG=1 shows the traceback).

Example: tipcast evaluate --estimators hold-last,damped-velocity --conditions c3,b2
"""

app = typer.Typer(cls=TipcastGroup, add_completion=False, no_args_is_help=True, help=HELP)


@app.callback()
def _root() -> None:
    # A callback keeps ``tipcast <command>`` a group even while only one command is registered
    # (typer otherwise runs a lone command directly and rejects its name as an extra argument).
    pass
