"""The ``tipcast`` command (console script ``tipcast.cli.main:app``; also ``python -m tipcast``).

Importing the command modules registers each sub-command on ``tipcast.cli.app.app``.
"""

from __future__ import annotations

from tipcast.cli import (  # noqa: F401  (imported for their @app.command side effect)
    bench_latency,
    benchmark,
    demo,
    evaluate,
    export,
    import_data,
    patient,
    simulate,
    surgeon,
    train,
    tune,
)
from tipcast.cli.app import app

__all__ = ["app", "main"]


def main() -> None:
    app(prog_name="tipcast")


if __name__ == "__main__":
    main()
