"""``tipcast benchmark``: train and score every estimator on every condition, cached per cell; the report.

Thin layer over ``tipcast.benchmark.run.run_benchmark`` (grid, cache and report live in tipcast.benchmark).
"""

from __future__ import annotations

import dataclasses
import shlex
import sys
from pathlib import Path
from typing import Annotated

import torch
import typer

from tipcast.benchmark.grid import BenchmarkConfig
from tipcast.benchmark.profiles import PROFILES, get_profile
from tipcast.benchmark.run import run_benchmark
from tipcast.cli.app import app
from tipcast.cli.options import (
    MAX_SEEDS,
    DataOption,
    RateOption,
    TaskOption,
    TestUsersOption,
    ValUsersOption,
    bounded,
    capped_workers,
    names,
    one_of,
    task_list,
)


@app.command("benchmark")
def benchmark_command(
    out: Annotated[
        Path,
        typer.Option(
            help="benchmark directory: cells/, checkpoints/, tables/, figures/, "
            "report.md (a rerun resumes it)"
        ),
    ],
    data: DataOption = None,
    task: TaskOption = None,
    rate: RateOption = None,
    test_users: TestUsersOption = None,
    val_users: ValUsersOption = None,
    train_task: Annotated[
        str | None, typer.Option(help="cross-task: train/validate on this task ...")
    ] = None,
    test_task: Annotated[str | None, typer.Option(help="... and test on this one (users E, I)")] = None,
    profile: Annotated[
        str, typer.Option(help="quick (make run, <= 10 min), medium, full (the protocol) or louo (8 folds, "
                          "classical + Informer)")
    ] = "quick",
    seeds: Annotated[
        int | None, typer.Option(min=1, help="training seeds per neural model (overrides the profile)")
    ] = None,
    ablations: Annotated[
        bool, typer.Option("--ablations/--no-ablations", help="train and score the profile's ablations")
    ] = True,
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
    """Train and score every estimator (classical and neural) on every loss condition, and write a report.

    Cells are cached under --out, so a rerun resumes; the quick profile is what `make run` runs.

    Example: tipcast benchmark --profile quick --out runs/quick
    """
    torch.set_num_threads(1)  # the machine is shared; the trainer sets its own count from the profile
    # a bad option (profile, tasks) is a ValueError naming it, and a --out holding another config's
    # benchmark a BenchmarkConfigError: one line, exit code 2 (cli.errors)
    prof = get_profile(one_of(profile, PROFILES, "--profile", "profile"))
    # a local cluster gets at most one worker per usable core (said on stderr when capped); a scheduler's
    # workers are its own
    n_workers = capped_workers(workers) if scheduler is None else (workers or 1)
    if seeds is not None:
        bounded(seeds, "--seeds", 1, MAX_SEEDS)
        prof = dataclasses.replace(prof, seeds=seeds)
    if not ablations:
        prof = dataclasses.replace(prof, ablations=())
    if rate is not None:
        bounded(rate, "--rate", 0, 1e5, lo_open=True)
    if (test_users is None) != (val_users is None):
        raise typer.BadParameter("give both (the other users train)", param_hint="--test-users/--val-users")
    cfg = BenchmarkConfig(
        profile=prof,
        data=str(data[0]) if data else None,
        extra_data=tuple(str(d) for d in (data or [])[1:]),
        rate_hz=rate,
        test_users=None if test_users is None else tuple(names(test_users)),
        val_users=None if val_users is None else tuple(names(val_users)),
        task=",".join(task_list(task)),
        train_task=train_task,
        test_task=test_task,
        louo=louo or prof.name == "louo",
    )
    command = "tipcast " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    run, path = run_benchmark(cfg, out, command=command, report_only=report_only,
                              workers=n_workers, scheduler=scheduler,
                              announce=typer.echo)  # the classical table first, then the neural part
    if run is not None:
        typer.echo(
            f"{len(run.computed)} cell(s) computed, {len(run.cells) - len(run.computed)} cached; "
            f"{len(run.trained)} model(s) trained, in {run.elapsed_s:.0f} s"
        )
    typer.echo(f"wrote {path}")
