"""``tipcast tune``: search a neural estimator's hyper-parameters with Optuna on the validation user."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from sqlalchemy.engine import make_url  # optuna's own storage layer (a dependency of optuna)
from sqlalchemy.exc import ArgumentError

from tipcast.cli.app import app
from tipcast.cli.options import (
    MAX_MINUTES,
    MAX_SEED,
    MAX_STEPS,
    MAX_THREADS,
    MAX_TRIALS,
    DataOption,
    RateOption,
    TaskOption,
    TestUsersOption,
    ValUsersOption,
    bounded,
    load_split,
    model_name,
)
from tipcast.training.config import TrainConfig
from tipcast.training.tune import tune


def _check_storage(url: str) -> None:
    """A bad ``--storage`` URL is a usage error now, not a traceback from deep inside Optuna later."""
    try:
        make_url(url).get_dialect()  # parses the URL and loads its dialect; connects to nothing
    except ArgumentError as exc:  # NoSuchModuleError (unknown dialect) is one too
        raise typer.BadParameter(str(exc), param_hint="--storage") from None


@app.command("tune")
def tune_command(
    out: Annotated[Path, typer.Option(help="study folder: study.db (default storage), trials/, "
                                      "best_config.json, trials.json, optimization_history.png")],
    model: Annotated[str, typer.Option(help="informer | lstm | gru | rnn | tcn | transformer")] = "informer",
    trials: Annotated[int, typer.Option(min=1, help="trials to have finished in the study (a rerun "
                                        "continues it)")] = 40,
    timeout: Annotated[float | None, typer.Option(min=1, help="stop starting trials after this many "
                                                  "seconds")] = None,
    storage: Annotated[str | None, typer.Option(help="Optuna storage URL; default sqlite:///OUT/study.db; "
                                                "a postgresql+psycopg://… URL shares one study between "
                                                "machines")] = None,
    study: Annotated[str | None, typer.Option(help="study name (default tipcast-MODEL)")] = None,
    data: DataOption = None,
    task: TaskOption = None,
    rate: RateOption = None,
    test_users: TestUsersOption = None,
    val_users: ValUsersOption = None,
    config: Annotated[Path | None, typer.Option(help="base training config (JSON or TOML); the search "
                                                "overrides its model size, window, horizon and lr")] = None,
    max_steps: Annotated[int, typer.Option(min=1, help="training steps per trial")] = 600,
    seed: Annotated[int, typer.Option(help="sampler seed (give each process of a shared study its own)")] = 0,
    threads: Annotated[int, typer.Option(min=1, help="torch threads per trial (small models: 1 is fastest; "
                                         "run one process per core)")] = 1,
    max_minutes: Annotated[float, typer.Option(min=0.1, help="wall-clock safety cap per trial; the step "
                                               "budget should end every trial")] = 120.0,
    force_new: Annotated[bool, typer.Option("--force-new", help="delete the study (and OUT/trials) and "
                                            "start it over, instead of continuing it")] = False,
) -> None:
    """Search a neural estimator's hyper-parameters with Optuna, scoring each trial on user C only.

    Each trial trains on users B, D, F, G, H (test users untouched); the best trial's config is written as
    a file that `tipcast train --config` takes.

    Example: tipcast tune --out runs/tune --model informer --trials 20
    """
    model_name(model)
    bounded(trials, "--trials", 1, MAX_TRIALS)
    if timeout is not None:
        bounded(timeout, "--timeout", 0, MAX_MINUTES * 60, lo_open=True)
    bounded(max_steps, "--max-steps", 1, MAX_STEPS)
    bounded(seed, "--seed", 0, MAX_SEED)
    bounded(threads, "--threads", 1, MAX_THREADS)
    bounded(max_minutes, "--max-minutes", 0, MAX_MINUTES, lo_open=True)
    if storage is not None:
        _check_storage(storage)
    base = TrainConfig.load(config) if config is not None else TrainConfig()
    base = base.with_overrides(source="command-line options", model=model, max_steps=max_steps,
                               eval_every=max(1, max_steps // 6), num_threads=threads,
                               max_minutes=max_minutes)
    split = load_split(data, task, rate=rate, test_users=test_users, val_users=val_users)
    st = tune(model, split, out, trials, base=base, storage=storage, study_name=study, timeout_s=timeout,
              seed=seed, force_new=force_new)
    done = [t for t in st.trials if t.value is not None]
    if done:
        typer.echo(f"{model}: best validation score {st.best_value:.4f} (trial {st.best_trial.number} of "
                   f"{len(st.trials)}) -> {out / 'best_config.json'}")
    else:
        typer.echo(f"{model}: no trial finished yet ({len(st.trials)} started)")
