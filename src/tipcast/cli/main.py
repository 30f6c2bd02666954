"""The ``tipcast`` command (console script ``tipcast.cli.main:app``; also ``python -m tipcast``).

Each sub-command's module is imported when that command runs (``tipcast.cli.app.LazyGroup``), so this
module loads typer and nothing heavy: ``tipcast --help`` and a bad flag answer at once.
"""

from __future__ import annotations

from tipcast.cli.app import app, load_all

__all__ = ["app", "load_all", "main"]


def main() -> None:
    app(prog_name="tipcast")


if __name__ == "__main__":
    main()
