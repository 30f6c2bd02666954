"""Hyper-parameter search with Optuna: ``tipcast tune --model informer --trials N --out DIR``.

Each trial trains one model with the trainer (same data, same step budget, validation user C only) on
parameters drawn from ``SPACE``; Optuna's median pruner stops a trial early at the trainer's evaluation points
when its validation score is worse than the median of earlier trials at the same step. The value a trial
reports is the *estimator-level* score on user C: RMSE on every lost step of the validation streams over
the damped-velocity prior's, averaged over the nine conditions — not the trainer's window score, because
the window score covers only the lost steps inside the horizon, and the horizon is one of the searched
parameters (a short horizon would look better by scoring fewer, easier steps).

Trial 0 of a new study is the shipped default (``default_params``), so every study scores it under its own
objective. ``experiments/tune`` (README) retrained the default and the best trial with other seeds: a lead
smaller than the seed spread is the seed, not the config.

Storage: an Optuna RDB URL. The default is SQLite in ``DIR`` (one machine; processes on it may share it);
a PostgreSQL URL (``postgresql+psycopg://user:pw@host/db``, needs ``pip install psycopg``) lets
``tipcast tune`` processes on several machines work on one study (same ``--study`` name).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.importance import FanovaImportanceEvaluator
from optuna.trial import TrialState

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import save_figure, write_json
from tipcast.kinematics.splits import Split
from tipcast.models.params import PARAMS
from tipcast.network.stream import ReceivedStream
from tipcast.protocol.metrics import compute_metrics
from tipcast.protocol.streams import fit_streams, make_streams, training_stats
from tipcast.training.config import ALL_CONDITIONS, TrainConfig
from tipcast.training.trainer import train

#: validation trace seeds of the tuning objective: apart from the trainer's (0..val_traces-1) and the tests'
VAL_SEEDS = (200,)


def suggest(trial: optuna.Trial, model: str) -> dict[str, Any]:
    """Training-config overrides for one trial: width, depth, heads, window and label lengths, horizon,
    learning rate, dropout and the linear stage's taps."""
    if model == "informer":
        d_model = trial.suggest_categorical("d_model", [32, 48, 64, 96])
        params = {"d_model": d_model, "n_heads": trial.suggest_categorical("n_heads", [2, 4]),
                  "e_layers": trial.suggest_int("e_layers", 1, 3), "d_ff": 2 * d_model,
                  "dropout": trial.suggest_float("dropout", 0.0, 0.2)}
    elif model in ("lstm", "gru", "rnn"):
        params = {"d_model": trial.suggest_int("d_model", 32, 160, step=4),
                  "n_layers": trial.suggest_int("n_layers", 1, 3)}
    elif model == "tcn":
        params = {"d_model": trial.suggest_int("d_model", 32, 128, step=8)}
    else:
        d_model = trial.suggest_categorical("d_model", [32, 48, 64, 96])
        params = {"d_model": d_model, "n_heads": trial.suggest_categorical("n_heads", [2, 4]),
                  "n_layers": trial.suggest_int("n_layers", 1, 4), "d_ff": 2 * d_model}
    params["linear_ticks"] = trial.suggest_categorical("linear_ticks", [0, 8, 16, 24])
    seq_len = trial.suggest_categorical("seq_len", [24, 32, 48, 64])
    label_len = trial.suggest_categorical("label_len", [8, 16])
    features = {"seq_len": seq_len, "label_len": min(label_len, seq_len),
                "horizon": trial.suggest_categorical("horizon", [16, 32, 48])}
    return {"model_params": params, "features": features,
            "lr": trial.suggest_float("lr", 3e-4, 5e-3, log=True)}


def default_params(model: str, base: TrainConfig) -> dict[str, Any]:
    """``base``'s values of the searched parameters, in ``suggest``'s names: enqueued as the study's first
    trial, so the study scores the shipped default under its own objective (the reference every other trial
    is compared with)."""
    cfg = base.with_overrides(model=model)
    params, feats = cfg.to_dict()["model_params"], cfg.features
    full = {**PARAMS[model]().model_dump(), **params}
    names = {"informer": ("d_model", "n_heads", "e_layers", "dropout"), "tcn": ("d_model",),
             "lstm": ("d_model", "n_layers"), "gru": ("d_model", "n_layers"), "rnn": ("d_model", "n_layers"),
             "transformer": ("d_model", "n_heads", "n_layers")}[model]
    out = {k: full[k] for k in names}
    out.update(linear_ticks=full["linear_ticks"], seq_len=feats.seq_len, label_len=feats.label_len,
               horizon=feats.horizon, lr=cfg.lr)
    return out


def trial_config(base: TrainConfig, overrides: dict[str, Any]) -> TrainConfig:
    """``base`` with a trial's overrides (nested dicts merged, so unsearched fields keep their values)."""
    d = base.to_dict()
    for k, v in overrides.items():
        d[k] = {**d[k], **v} if isinstance(v, dict) and isinstance(d.get(k), dict) else v
    return TrainConfig.from_dict(d, source="tune trial")


def validation_score(est: NeuralEstimator, split: Split, val_streams: dict[str, list[ReceivedStream]],
                     prior_rmse: dict[str, float]) -> float:
    """Mean over conditions of (estimator RMSE on lost steps) / (damped velocity's), user C only."""
    mean, std = training_stats(split.train)
    ratios = []
    for cond, streams in val_streams.items():
        m = compute_metrics([s.truth for s in streams], [est.estimate(s) for s in streams],
                            [s.received for s in streams], mean, std)
        ratios.append(m["rmse_lost_mm"] / prior_rmse[cond])
    return float(np.mean(ratios))


def objective_streams(split: Split, conditions: Sequence[str] = ALL_CONDITIONS
                      ) -> tuple[dict[str, list[ReceivedStream]], dict[str, float]]:
    """The objective's validation streams (user C, trace seeds ``VAL_SEEDS``) per condition, and damped
    velocity's lost-step RMSE on each (the denominator of ``validation_score``)."""
    val_streams = {c: make_streams(split.val, c, VAL_SEEDS) for c in conditions}
    ref = DampedVelocity().fit(fit_streams(split.train))
    mean, std = training_stats(split.train)
    prior_rmse = {c: compute_metrics([s.truth for s in ss], [ref.estimate(s) for s in ss],
                                     [s.received for s in ss], mean, std)["rmse_lost_mm"]
                  for c, ss in val_streams.items()}
    return val_streams, prior_rmse


def tune(model: str, split: Split, out: Path | str, trials: int, base: TrainConfig | None = None,
         storage: str | None = None, study_name: str | None = None, timeout_s: float | None = None,
         seed: int = 0, conditions: Sequence[str] = ALL_CONDITIONS, progress: bool = True) -> optuna.Study:
    """Run (or continue) the study; write ``best_config.json`` (for ``tipcast train --config``),
    ``trials.json`` and ``optimization_history.png`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = base or TrainConfig(model=model)
    storage = storage or f"sqlite:///{(out / 'study.db').resolve()}"
    study = optuna.create_study(study_name=study_name or f"tipcast-{model}", storage=storage,
                                direction="minimize", load_if_exists=True,
                                sampler=optuna.samplers.TPESampler(seed=seed),
                                pruner=optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=1))
    val_streams, prior_rmse = objective_streams(split, conditions)

    def objective(trial: optuna.Trial) -> float:
        cfg = trial_config(base.with_overrides(model=model), suggest(trial, model))
        trial.set_user_attr("config", cfg.to_dict())

        def on_eval(step: int, score: float) -> None:
            trial.report(score, step)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned at step {step} (window score {score:.4f})")

        run_dir = out / "trials" / f"{trial.number:04d}"
        train(cfg, split.train, split.val, run_dir, resume=False, progress=False, on_checkpoint=on_eval)
        est = NeuralEstimator.from_checkpoint(run_dir).fit(fit_streams(split.train))
        value = validation_score(est, split, val_streams, prior_rmse)
        if not math.isfinite(value):
            raise optuna.TrialPruned("non-finite validation score")
        return value

    if not study.trials:
        study.enqueue_trial(default_params(model, base), skip_if_exists=True)
    finished = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
    remaining = max(0, trials - len([t for t in study.trials if t.state in finished]))
    if remaining:
        # several processes (one study, one storage) together stop at ``trials`` finished trials, not each
        stop = optuna.study.MaxTrialsCallback(trials, states=finished)
        study.optimize(objective, n_trials=remaining, timeout=timeout_s, show_progress_bar=progress,
                       catch=(ValueError,), callbacks=[stop])
    write_results(study, out)
    return study


def write_results(study: optuna.Study, out: Path) -> None:
    """The best trial's config, every trial as JSON, the parameters' importances and the optimisation history
    as a PNG."""
    rows = [{"number": t.number, "state": t.state.name, "value": t.value, "params": t.params,
             "last_step": max(t.intermediate_values, default=None)} for t in study.trials]
    write_json(rows, out / "trials.json")
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        return
    best = study.best_trial
    write_json(best.user_attrs["config"], out / "best_config.json")
    if len(done) >= 3:  # fANOVA (Optuna's default evaluator) on the finished trials: which knobs matter
        fanova = FanovaImportanceEvaluator(seed=0)
        importances = optuna.importance.get_param_importances(study, evaluator=fanova)
        write_json({k: float(v) for k, v in importances.items()}, out / "param_importances.json")
    from optuna.visualization.matplotlib import plot_optimization_history  # matplotlib: only for the plot

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # stable for years
        ax = plot_optimization_history(study)
    ax.set_ylabel("validation score (user C; 1.0 = damped velocity)")
    save_figure(ax.figure, out / "optimization_history.png", dpi=110, bbox_inches="tight")
