"""Small synthetic trials and streams for the safety tests (no loader, no channel)."""

from __future__ import annotations

import numpy as np

from tipcast.kinematics.schema import DT, N_COLUMNS, SCHEMA
from tipcast.kinematics.trial import Trial
from tipcast.network.stream import FEATURE_NAMES, ReceivedStream


def walk_trial(rng: np.random.Generator, T: int = 400, name: str = "T_C001", scale: float = 1.0) -> Trial:
    """Smooth random motion (integrated noise, ``scale`` × a few cm/s) with a consistent velocity column."""
    vel = np.cumsum(rng.normal(0.0, 2e-3 * scale, size=(T, 6)), axis=0)
    pos = 0.05 + np.cumsum(vel, axis=0) * DT
    frames = rng.normal(0.0, 0.1, size=(T, N_COLUMNS))
    frames[:, SCHEMA.psm_position] = pos
    frames[:, SCHEMA.psm_velocity] = vel
    return Trial(name=name, task="Test", user=name[-4], frames=frames)


def bursty(rng: np.random.Generator, T: int, p_enter: float = 0.08, p_leave: float = 0.25) -> np.ndarray:
    """Received mask of a two-state burst chain, the first 3 ticks lost (before the first packet)."""
    rec = np.ones(T, bool)
    lost = False
    for t in range(T):
        lost = (rng.random() >= p_leave) if lost else (rng.random() < p_enter)
        rec[t] = not lost
    rec[:3] = False
    return rec


def stream(trial: Trial, received: np.ndarray) -> ReceivedStream:
    return ReceivedStream(trial=trial, received=np.asarray(received, bool),
                          features=np.zeros((len(trial), len(FEATURE_NAMES))))


def streams(rng: np.random.Generator, n: int, T: int = 400, scale: float = 1.0) -> list[ReceivedStream]:
    return [stream(walk_trial(rng, T, f"T_C00{i}", scale), bursty(rng, T)) for i in range(n)]


def changed_after(s: ReceivedStream, cut: int, seed: int = 1) -> ReceivedStream:
    """``s`` with every frame after ``cut`` perturbed and every loss after it flipped (causality tests)."""
    frames = s.trial.frames.copy()
    frames[cut + 1:] += np.random.default_rng(seed).normal(0, 0.05, size=frames[cut + 1:].shape)
    received = s.received.copy()
    received[cut + 1:] = ~received[cut + 1:]
    return ReceivedStream(trial=Trial(name=s.trial.name, task=s.trial.task, user=s.trial.user, frames=frames),
                          received=received, features=s.features)


def radii(bound, est, stream: ReceivedStream, estimates: np.ndarray | None = None) -> np.ndarray:
    """``bound_stream`` of ``est`` on ``stream`` with the lost tables the online update checks."""
    from tipcast.safety.offline import bound_stream

    e = est.estimate(stream) if estimates is None else estimates
    return bound_stream(bound, stream, e, est.lost_tables(stream, bound.reference.horizon))
