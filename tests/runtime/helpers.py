"""Small, self-contained streams for the runtime tests (no dependence on the data or the channel models)."""

from __future__ import annotations

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.estimators.gate import PlausibilityGate
from tipcast.kinematics.schema import DT, N_COLUMNS, SCHEMA
from tipcast.kinematics.trial import Trial
from tipcast.network.stream import ReceivedStream


def random_stream(T: int = 300, loss: float = 0.3, seed: int = 0) -> ReceivedStream:
    """A smooth random-walk trial (positions integrate the velocities) under bursty random loss."""
    rng = np.random.default_rng(seed)
    frames = rng.normal(0, 0.01, (T, N_COLUMNS))
    vel = np.cumsum(rng.normal(0, 0.002, (T, 6)), axis=0)
    frames[:, SCHEMA.psm_velocity] = vel
    frames[:, SCHEMA.psm_position] = 0.05 + np.cumsum(vel * DT, axis=0)
    # bursty loss: a two-state chain so that gaps of several packets occur
    received = np.empty(T, dtype=bool)
    state = True
    for t in range(T):
        state = rng.random() > (loss if state else 0.6)
        received[t] = state
    received[0] = False  # a stream may start with a loss
    features = np.column_stack([np.linspace(0, loss, T), rng.uniform(0.01, 0.05, T), rng.uniform(0, 0.01, T)])
    trial = Trial(name=f"rand_{seed}", task="Test", user="B", frames=frames)
    return ReceivedStream(trial=trial, received=received, features=features, condition="test", seed=seed)


def cover(estimator: Estimator, *streams: ReceivedStream) -> Estimator:
    """``estimator`` with its plausibility gate learned from ``streams``' trials (the training ones and the
    scored ones): these random walks wander tens of centimetres, beyond one another's workspace box, so a
    test about something else than the gate keeps every packet (the gate is tested in test_gate*.py)."""
    return estimator.set_gate(PlausibilityGate.learn([s.trial for s in streams]))
