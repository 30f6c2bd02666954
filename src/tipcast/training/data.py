"""Loss traces for training and validation, the prior fit and the normalisation statistics.

- Training: every epoch, each training trial is sent once through *every* training condition with a fresh
  trace seed (derived from the run seed and the epoch), so the model sees c1..c6 and b1..b3 mixed, a new
  loss pattern each epoch, and never the same window twice in the same loss context.
- Validation: user C only, fixed traces (seeds 0..val_traces-1), built once per run.
- Test users are never passed here (the caller splits by user).
"""

from __future__ import annotations

from collections.abc import Sequence

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics.trial import Trial
from tipcast.network import transmit
from tipcast.network.stream import ReceivedStream
from tipcast.neural.features import FeatureConfig, FeatureStats, compute_stats
from tipcast.neural.prior import DampedPrior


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
