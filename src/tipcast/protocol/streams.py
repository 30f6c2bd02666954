"""The streams of the protocol: what every estimator is fitted on, and what it is scored on.

Training streams (what ``fit`` sees): every training trial sent through each of ``FIT_CONDITIONS`` (the
study's six conditions c1..c6, whatever is evaluated) with trace seed ``FIT_SEED`` (= 0). The burst-stress
conditions b1..b3 are left out of fitting on purpose: they are a stress test of estimators fitted on the
study's channel (with them in, the damped-velocity fit drops to τ ≈ 4 and the lost-step velocity gain to
≈ 0.14, tuned to outages the study's conditions never have). They are training users' trials, so they never
overlap the test traces. The test users' trials are only ever passed to ``estimate``.

Test streams: each test trial through each condition with seeds 0..K-1 (``make_streams``); every estimator
sees the same streams.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from tipcast.kinematics.trial import Trial
from tipcast.network import transmit
from tipcast.network.stream import ReceivedStream

#: trace seed and conditions of the training streams used by ``fit``
FIT_SEED = 0
FIT_CONDITIONS = ("c1", "c2", "c3", "c4", "c5", "c6")


def make_streams(trials: Sequence[Trial], condition: str, seeds: Iterable[int]) -> list[ReceivedStream]:
    """Each trial through ``condition`` once per seed, trial-major: [trial0 seed0, trial0 seed1, ...]."""
    seeds = list(seeds)
    return [transmit(trial, condition, seed) for trial in trials for seed in seeds]


def fit_streams(train: Sequence[Trial], conditions: Sequence[str] = FIT_CONDITIONS) -> list[ReceivedStream]:
    """The training streams every estimator is fitted on: each trial through each condition, seed FIT_SEED."""
    return [s for c in conditions for s in make_streams(train, c, [FIT_SEED])]


def training_stats(trials: Sequence[Trial]) -> tuple[np.ndarray, np.ndarray]:
    """Per-target mean and std (metres) of the PSM positions over all frames of the training trials."""
    pos = np.concatenate([t.psm_position for t in trials])
    return pos.mean(axis=0), pos.std(axis=0)
