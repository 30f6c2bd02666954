"""``tipcast train``: train a neural estimator on the training users, choose it on the validation user."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.main import app


@app.command("train")
def train_command(
    out: Annotated[Path, typer.Option(help="run directory: best.pt, last.pt (resumed when present), "
                                      "config.json, history.json")],
    model: Annotated[str, typer.Option(help="informer | lstm | gru | rnn | tcn | transformer")] = "informer",
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root (holding <task>/); default: built-in "
                                              "synthetic data")] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    config: Annotated[Path | None, typer.Option(help="training config, JSON or TOML (TrainConfig fields)")
                      ] = None,
    seed: Annotated[int | None, typer.Option(help="run seed (torch, numpy, training traces)")] = None,
    max_minutes: Annotated[float | None, typer.Option(help="wall-clock budget of the run")] = None,
    max_steps: Annotated[int | None, typer.Option(help="optimisation steps")] = None,
    threads: Annotated[int | None, typer.Option(help="torch threads while training")] = None,
    resume: Annotated[bool, typer.Option(help="continue from OUT/last.pt when it exists")] = True,
) -> None:
    """Train on users B, D, F, G, H; early stopping and model choice on user C; test users are not touched."""
    from tipcast.kinematics import load_or_synthesize, split_by_user
    from tipcast.neural.registry import MODEL_NAMES
    from tipcast.training import TrainConfig, train

    if model not in MODEL_NAMES:
        raise typer.BadParameter(f"unknown model {model!r}; expected one of {', '.join(MODEL_NAMES)}")
    cfg = TrainConfig.load(config) if config is not None else TrainConfig()
    cfg = cfg.with_overrides(model=model, seed=seed, max_minutes=max_minutes, max_steps=max_steps,
                             num_threads=threads)
    split = split_by_user(load_or_synthesize(data, task))
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    res = train(cfg, split.train, split.val, out, resume=resume)
    (out / "history.json").write_text(json.dumps(res.history, indent=1))
    typer.echo(f"{model}: best validation score {res.best_score:.4f} (model RMSE / prior RMSE on lost "
               f"steps, mean over conditions) at step {res.best_step}; {res.steps} steps, "
               f"{res.elapsed_s / 60:.1f} min, {res.steps_per_s:.2f} steps/s -> {out / 'best.pt'}")
