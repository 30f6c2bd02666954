"""Imports every command module so that each registers itself on ``tipcast.cli.main.app``."""

from tipcast.cli import (  # noqa: F401  (imported for their @app.command side effect)
    bench_latency,
    benchmark,
    demo,
    evaluate,
    export,
    simulate,
    train,
    tune,
)
