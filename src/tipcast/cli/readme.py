"""``tipcast readme``: re-render README's results tables from the committed files under docs/results/."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tipcast.benchmark.readme import render_readme
from tipcast.cli.app import app
from tipcast.io import write_text


@app.command("readme")
def readme_command(
    readme: Annotated[Path, typer.Option(exists=True, dir_okay=False, help="the README to update")
                      ] = Path("README.md"),
    check: Annotated[bool, typer.Option("--check", help="only check: exit 1 if README is out of date")
                     ] = False,
) -> None:
    """Every `<!-- results:NAME -->` block of README is rendered from docs/results/ (never typed by hand)."""
    new = render_readme(readme)
    if check:
        if new != readme.read_text():
            typer.echo(f"error: {readme} differs from what docs/results/ renders; run `tipcast readme`",
                       err=True)
            raise typer.Exit(1)
        typer.echo(f"{readme} is up to date")
        return
    write_text(new, readme)
    typer.echo(f"wrote {readme}")
