"""Loss traces for training and validation, the prior fit and the normalisation statistics.

- Training: every epoch, each training trial is sent once through *every* training condition with a fresh
  trace seed (derived from the run seed and the epoch), so the model sees c1..c6 and b1..b3 mixed, a new
  loss pattern each epoch, and never the same window twice in the same loss context.
- Validation: user C only, fixed traces (seeds 0..val_traces-1), built once per run.
- Test users are never passed here (the caller splits by user).
- Several tasks (``load_tasks``): each task split by user on its own (the protocol's split where the users
  exist: Needle_Passing has no user G), the training users' trials of all tasks pooled, the validation
  trials kept with their task (``Trial.task``) so the trainer scores each task.
- Clean windows (the encoder loss): the same streams with every packet received (``clean_rows``), gathered
  at the lossy windows' anchors (``clean_windows``) through the same feature code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.kinematics.trial import Trial
from tipcast.network import transmit
from tipcast.network.stream import ReceivedStream
from tipcast.neural.features import FeatureConfig, FeatureStats, assemble, compute_stats
from tipcast.neural.prior import DampedPrior
from tipcast.neural.windows import WindowSource, build_source


def parse_tasks(text: str) -> list[str]:
    """``"Knot_Tying,Needle_Passing"`` -> the task names, in order; an empty or repeated name is an error."""
    tasks = [t.strip() for t in text.split(",")]
    if not all(tasks):
        raise ValueError(f"--task {text!r}: empty task name (expected e.g. Knot_Tying,Needle_Passing)")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"--task {text!r}: a task is named twice")
    return tasks


def load_tasks(root: Path | str | None, tasks: Sequence[str]) -> tuple[list[Trial], list[Trial]]:
    """(training trials, validation trials) of every task, each task split by user on its own.

    Without ``root`` (the built-in synthetic data) only one task makes sense: the synthetic set has no
    tasks, and the same trials twice would only double the data."""
    if root is None and len(tasks) > 1:
        raise ValueError(f"{len(tasks)} tasks need --data (the built-in synthetic data is one task)")
    train, val = [], []
    for task in tasks:
        split = split_by_user(load_or_synthesize(root, task))
        train += split.train
        val += split.val
    return train, val


def task_names(trials: Sequence[Trial]) -> list[str]:
    """The tasks of ``trials`` in order of first appearance."""
    return list(dict.fromkeys(t.task for t in trials))


def by_task(trials: Sequence[Trial]) -> dict[str, list[Trial]]:
    """``trials`` grouped by ``Trial.task`` (order of first appearance, trial order kept)."""
    return {task: [t for t in trials if t.task == task] for task in task_names(trials)}


def as_task(trials: Sequence[Trial], task: str) -> list[Trial]:
    """Copies of ``trials`` labelled ``task`` (and named ``<task>_<U><NNN>``): two synthetic seeds become two
    "tasks" whose trial names, and hence loss traces, differ as two real tasks' do."""
    return [replace(t, task=task, name=f"{task}_{t.name.rsplit('_', 1)[-1]}") for t in trials]


def send(trials: Sequence[Trial], conditions: Sequence[str], seeds: Sequence[int]) -> list[ReceivedStream]:
    """Every trial through every condition under every seed (the network engineer's channel)."""
    return [transmit(t, c, seed=s) for s in seeds for c in conditions for t in trials]


def epoch_seed(run_seed: int, epoch: int) -> int:
    """Trace seed of one training epoch; far from the evaluation seeds 0..4 so no trace is reused."""
    return 1_000_000 + 10_000 * run_seed + epoch


def fit_prior(train_streams: Sequence[ReceivedStream]) -> DampedPrior:
    """The damped-velocity prior, g and τ fitted on the lost steps of training streams."""
    p = DampedVelocity().fit(train_streams).fitted_params()
    return DampedPrior(gain=p["gain"], tau=p["tau"])


def prepare(train_trials: Sequence[Trial], conditions: Sequence[str], cfg: FeatureConfig, run_seed: int = 0
            ) -> tuple[DampedPrior, FeatureStats]:
    """Fit the prior and the statistics on one fixed set of training traces (reproducible per run seed)."""
    streams = send(train_trials, conditions, [epoch_seed(run_seed, -1)])
    prior = fit_prior(streams)
    return prior, compute_stats(train_trials, prior, cfg, streams=streams)


def clean_stream(stream: ReceivedStream) -> ReceivedStream:
    """The same ticks with every packet received. The network features are kept as they were: the clean
    window differs from the lossy one only in the holes, which is what the encoder loss should teach the
    encoder to fill (with a loss rate of 0 there, it would also learn to ignore the network channels)."""
    return replace(stream, received=np.ones(len(stream), bool))


def clean_rows(streams: Sequence[ReceivedStream], prior: DampedPrior, stats: FeatureStats,
               cfg: FeatureConfig) -> np.ndarray:
    """Per-tick rows of the clean ``streams``, laid end to end exactly as ``build_source(streams)`` lays the
    lossy ones (same function, same lengths and padding), so a lossy source's anchors index them too."""
    return build_source([clean_stream(s) for s in streams], prior, stats, cfg, anchors="all").rows


def clean_windows(rows: np.ndarray, src: WindowSource, which: np.ndarray) -> dict[str, np.ndarray]:
    """Encoder inputs of the clean windows at ``src``'s anchors ``which``: x_enc_clean, err_enc_clean."""
    if rows.shape != src.rows.shape:
        raise ValueError(f"clean rows {rows.shape} do not match the source's {src.rows.shape}")
    g = src.anchors[which]
    x_enc, _, err = assemble(rows[g[:, None] + np.arange(-src.cfg.seq_len + 1, 1)], src.cfg)
    return {"x_enc_clean": x_enc, "err_enc_clean": err}
