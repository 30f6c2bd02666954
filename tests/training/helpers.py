"""Small streams and configs shared by the training / neural-estimator tests."""

from __future__ import annotations

import numpy as np

from tipcast.kinematics import Trial, synthetic_task
from tipcast.network.stream import ReceivedStream
from tipcast.neural.features import FeatureConfig, compute_stats
from tipcast.neural.prior import DampedPrior

CFG = FeatureConfig(seq_len=12, label_len=4, horizon=6)
PRIOR = DampedPrior(gain=0.9, tau=5.0)


def short_trials(n: int = 3, T: int = 200, seed: int = 0) -> list[Trial]:
    trials = synthetic_task(seed=seed, n_users=8, trials_per_user=1)
    return [Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:T].copy()) for t in trials[:n]]


def random_stream(trial: Trial, rng: np.random.Generator, p_loss: float = 0.4, condition: str = "x"
                  ) -> ReceivedStream:
    """A stream with bursty random loss (runs of 1..15) and random network features."""
    T = len(trial)
    received = np.ones(T, bool)
    t = int(rng.integers(0, 5))
    while t < T:
        if rng.random() < p_loss:
            n = int(rng.integers(1, 16))
            received[t: t + n] = False
            t += n
        t += int(rng.integers(1, 6))
    features = np.abs(rng.normal(size=(T, 3))) * [0.1, 0.05, 0.01]
    return ReceivedStream(trial=trial, received=received, features=features, condition=condition)


def stats_for(trials, cfg: FeatureConfig = CFG, streams=()):
    return compute_stats(trials, PRIOR, cfg, streams=streams)


def overfit(model, t, steps: int, lr: float = 2e-2) -> tuple[float, float]:
    """Adam on one fixed batch of tensors ``t``; the masked MSE before the first and at the last step."""
    import torch

    from tipcast.neural.forecast import forward
    from tipcast.training.trainer import masked_mse

    opt = torch.optim.Adam(model.parameters(), lr=lr)
    first = masked_mse(forward(model, t), t["target"], t["lost"]).item()
    for _ in range(steps):
        loss = masked_mse(forward(model, t), t["target"], t["lost"])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return first, loss.item()
