"""``tipcast benchmark``: train and score every estimator on every condition, cached per cell; the report.

Thin layer over ``tipcast.benchmark.run.run_benchmark`` (grid, cache and report live in tipcast.benchmark).
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.main import app


@app.command("benchmark")
def benchmark_command(
    out: Annotated[
        Path,
        typer.Option(
            help="benchmark directory: cells/, checkpoints/, tables/, figures/, "
            "report.md (a rerun resumes it)"
        ),
    ],
    data: Annotated[
        Path | None, typer.Option(help="JIGSAWS root (holding <task>/); default: built-in synthetic data")
    ] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    train_task: Annotated[
        str | None, typer.Option(help="cross-task: train/validate on this task ...")
    ] = None,
    test_task: Annotated[str | None, typer.Option(help="... and test on this one (users E, I)")] = None,
    profile: Annotated[
        str, typer.Option(help="quick (make run, <= 10 min) or full (the protocol)")
    ] = "quick",
    seeds: Annotated[
        int | None, typer.Option(help="training seeds per neural model (overrides the profile)")
    ] = None,
    louo: Annotated[
        bool, typer.Option("--louo", help="the 8 leave-one-user-out folds instead of the protocol split")
    ] = False,
    report_only: Annotated[
        bool, typer.Option("--report-only", help="only render the report from the finished cells")
    ] = False,
    workers: Annotated[
        int | None, typer.Option(min=1, help="worker processes of a local Dask cluster, one thread each "
                                 "(default: the machine's cores); 1 runs in this process, no cluster")
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="tcp://HOST:PORT of a running Dask scheduler (workers started with "
                                 "`dask worker`); --data must be the path as the workers see it")
    ] = None,
) -> None:
    """Trains and evaluates every estimator (classical and deep, Informer included) on all conditions."""
    import torch

    from tipcast.benchmark.grid import BenchmarkConfig, BenchmarkConfigError
    from tipcast.benchmark.profiles import get_profile

    torch.set_num_threads(1)  # the machine is shared; the trainer sets its own count from the profile
    try:
        prof = get_profile(profile)
        if seeds is not None:
            prof = dataclasses.replace(prof, seeds=seeds)
        cfg = BenchmarkConfig(
            profile=prof,
            data=None if data is None else str(data),
            task=task,
            train_task=train_task,
            test_task=test_task,
            louo=louo,
        )
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    from tipcast.benchmark.run import run_benchmark
    from tipcast.io import LockHeldError

    command = "tipcast " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    try:
        run, path = run_benchmark(cfg, out, command=command, report_only=report_only,
                                  workers=workers or os.cpu_count() or 1, scheduler=scheduler)
    except (BenchmarkConfigError, LockHeldError) as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from e
    if run is not None:
        typer.echo(
            f"{len(run.computed)} cell(s) computed, {len(run.cells) - len(run.computed)} cached; "
            f"{len(run.trained)} model(s) trained, in {run.elapsed_s:.0f} s"
        )
    typer.echo(f"wrote {path}")
