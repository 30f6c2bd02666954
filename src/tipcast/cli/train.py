"""``tipcast train``: train a neural estimator on the training users, choose it on the validation user."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.app import app
from tipcast.cli.options import (
    MAX_MINUTES,
    MAX_SEED,
    MAX_STEPS,
    MAX_THREADS,
    Data,
    DataOption,
    RateOption,
    TaskOption,
    TestUsersOption,
    ValUsersOption,
    bounded,
    load_data,
    model_name,
)
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import private_dir, run_lock, write_json
from tipcast.kinematics import Split
from tipcast.protocol.streams import fit_streams
from tipcast.runtime.pipeline import Pipeline
from tipcast.safety.calibration import CALIBRATION_FILE, calibrate_bound, save_calibration
from tipcast.training import TrainConfig, train
from tipcast.training.error_head import fit_checkpoint_head, supports_error_head
from tipcast.training.resume import clear_run, data_fingerprint, resume_checkpoint


@app.command("train")
def train_command(
    out: Annotated[Path, typer.Option(help="run directory: best.pt, last.pt (resumed when present), "
                                      "config.json, history.json")],
    model: Annotated[str, typer.Option(help="informer | lstm | gru | rnn | tcn | transformer")] = "informer",
    data: DataOption = None,
    task: TaskOption = None,
    rate: RateOption = None,
    test_users: TestUsersOption = None,
    val_users: ValUsersOption = None,
    config: Annotated[Path | None, typer.Option(help="training config, JSON or TOML (TrainConfig fields)")
                      ] = None,
    seed: Annotated[int | None, typer.Option(help="run seed (torch, numpy, training traces)")] = None,
    max_minutes: Annotated[float | None, typer.Option(help="wall-clock safety cap of the run (the budget is "
                                                       "--max-steps)")] = None,
    max_steps: Annotated[int | None, typer.Option(help="optimisation steps")] = None,
    threads: Annotated[int | None, typer.Option(min=1, help="torch intra-op threads (at most the cores this "
                                                "process may use); default: those cores but one")] = None,
    resume: Annotated[bool, typer.Option(help="continue from OUT/last.pt when it exists")] = True,
    error_head: Annotated[bool, typer.Option(help="fit the error head (the bound's second difficulty score) "
                                             "after training, when the network has one (the Informer)")
                          ] = True,
    force_new: Annotated[bool, typer.Option("--force-new", help="start OUT over: remove the run files of "
                                            "an earlier run there (last.pt, best.pt, ...) instead of "
                                            "resuming it")] = False,
) -> None:
    """Train a neural estimator on users B, D, F, G, H and choose it on user C (test users E, I untouched).

    Several --data or --task pool their training users (each split on its own unless --test-users and
    --val-users say); the checkpoint records the rate, units and datasets it was trained on.

    Example: tipcast train --out runs/informer --data ../shared/data/jigsaws --task Knot_Tying,Needle_Passing
    """
    # a bad config file, option or task raises a ValueError naming it (one line, exit code 2: cli.errors),
    # before the run directory is touched
    model_name(model)
    cfg = TrainConfig.load(config) if config is not None else TrainConfig()
    cfg = cfg.with_overrides(source="command-line options", model=model, seed=seed,
                             max_minutes=max_minutes, max_steps=max_steps, num_threads=threads)
    # a data folder that is not JIGSAWS, a bad split or rate: one line naming the option, like every command
    d = load_data(data, task, rate, test_users, val_users)
    train_trials, val_trials = d.split.train, d.split.val
    bounded(cfg.max_steps, "--max-steps", 1, MAX_STEPS)
    bounded(cfg.max_minutes, "--max-minutes", 0, MAX_MINUTES, lo_open=True)
    bounded(cfg.num_threads, "--threads", 1, MAX_THREADS)
    bounded(cfg.seed, "--seed", 0, MAX_SEED)
    # one run at a time in OUT (the benchmark's lock), and only the same run resumed (exit 2 otherwise)
    with run_lock(private_dir(out)):
        if force_new:
            clear_run(out)
        elif resume:  # before config.json is written: a refused resume leaves OUT as it was
            resume_checkpoint(out, cfg, data_fingerprint(train_trials, val_trials))
        write_json(cfg.to_dict(), out / "config.json")
        res = train(cfg, train_trials, val_trials, out, resume=resume and not force_new,
                    recording=d.describe())
        write_json(res.history, out / "history.json")
        if error_head and supports_error_head(out):
            fit_checkpoint_head(out, train_trials, seed=cfg.seed)
        _calibrate(out, d)
    capped = " (stopped by the wall-clock cap: not reproducible)" if res.stopped_by == "time" else ""
    head = " with its error head" if error_head and supports_error_head(out) else ""
    typer.echo(f"{model}: best validation score {res.best_score:.4f} (model RMSE / prior RMSE on lost "
               f"steps, mean over conditions) at step {res.best_step}; {res.steps} steps{capped}, "
               f"{res.elapsed_s / 60:.1f} min, {res.steps_per_s:.2f} steps/s -> {out / 'best.pt'} "
               f"{head} (error bound: {out / CALIBRATION_FILE})")


def _first_task(d: Data) -> Split:
    """The split restricted to the first task of the first --data (where each part has trials of it),
    else the whole split."""
    task = d.split.train[0].task
    parts = [[t for t in getattr(d.split, k) if t.task == task] for k in ("train", "val", "test")]
    return Split(*parts, users=d.split.users) if all(parts) else d.split


def _calibrate(out: Path, d: Data) -> None:
    """The checkpoint carries the error bound of the (first) task it was trained on, calibrated on that
    task's validation users only, for ``tipcast evaluate --intervals`` and the live path."""
    split = _first_task(d)
    task = split.train[0].task
    est = NeuralEstimator.from_checkpoint(out).fit(fit_streams(split.train))
    save_calibration(out / CALIBRATION_FILE, calibrate_bound(est, split),
                     task if d.sources[0].root is not None else "synthetic", split)
    # the whole patient side beside it, so that Pipeline.from_checkpoint(out) needs no data: the network
    # with its gate and mean learnt from the training users, this calibration and the governor's limits
    Pipeline.from_checkpoint(out, split.train + split.val + split.test, combined=False).save(out)


@app.command("fit-head")
def fit_head_command(
    checkpoint: Annotated[Path, typer.Option(help="a `tipcast train` run directory")],
    data: DataOption = None,
    task: TaskOption = None,
    rate: RateOption = None,
    test_users: TestUsersOption = None,
    val_users: ValUsersOption = None,
    seed: Annotated[int, typer.Option(help="the head's seed")] = 0,
) -> None:
    """Fit a trained checkpoint's error head on the training users and recalibrate its bound on user C.

    The new head replaces any head the checkpoint had; the bound is recalibrated on the first task's user C.

    Example: tipcast fit-head --checkpoint runs/informer --data ../shared/data/jigsaws
    """
    if not (checkpoint / "best.pt").is_file():
        raise typer.BadParameter(f"{checkpoint}: no best.pt (not a `tipcast train` run directory)",
                                 param_hint="--checkpoint")
    if not supports_error_head(checkpoint):
        raise typer.BadParameter(f"{checkpoint}: its network has no output projection for an error head "
                                 "(only the Informer has one)", param_hint="--checkpoint")
    d = load_data(data, task, rate, test_users, val_users)  # the data options as given to train
    train_trials = d.split.train
    with run_lock(checkpoint):  # not while a `train` writes the same run
        fit_checkpoint_head(checkpoint, train_trials, seed=seed)
        _calibrate(checkpoint, d)
    typer.echo(f"{checkpoint}: error head fitted on {len(train_trials)} training trials; error bound "
               f"recalibrated -> {checkpoint / CALIBRATION_FILE}")
