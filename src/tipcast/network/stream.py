"""What the receiver (patient side) has: the trial as sent, which packets arrived in time, network features.

A ``ReceivedStream`` pairs the ground truth (for fitting and scoring only) with what an estimator may
see. Estimators read ``observed_frame(t)`` / ``received`` / ``features``, never ``trial.frames``
directly, except ``fit`` on training streams.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tipcast.kinematics.trial import Trial

#: Column order of ``ReceivedStream.features``.
FEATURE_NAMES = ("loss_rate", "latency_s", "jitter_s")


@dataclass(frozen=True)
class ReceivedStream:
    """One trial sent through one channel realisation.

    - ``received[t]``: packet t (sequence number t) was available at tick t (arrived, and before its
      playout deadline). A lost packet reaches the receiver as all zeros.
    - ``features[t]``: the network features known at tick t (``FEATURE_NAMES``): running loss rate,
      latency of the newest received packet (s), RFC 3550 interarrival jitter (s). Causal: computed from
      packets that arrived by tick t only.
    """

    trial: Trial
    received: np.ndarray  # (T,) bool
    features: np.ndarray  # (T, 3) float64
    condition: str = ""
    seed: int = 0

    def __post_init__(self) -> None:
        T = len(self.trial)
        if self.received.shape != (T,) or self.received.dtype != bool:
            raise ValueError(f"{self.trial.name}: received must be bool of shape ({T},), got "
                             f"{self.received.dtype} {self.received.shape}")
        if self.features.shape != (T, len(FEATURE_NAMES)):
            raise ValueError(f"{self.trial.name}: features must be ({T}, {len(FEATURE_NAMES)}), "
                             f"got {self.features.shape}")

    def __len__(self) -> int:
        return len(self.trial)

    @property
    def observed(self) -> np.ndarray:
        """T x 76 frames as the receiver has them: lost packets are all zeros."""
        return np.where(self.received[:, None], self.trial.frames, 0.0)

    def observed_frame(self, t: int) -> np.ndarray | None:
        """Frame t if packet t arrived in time, else None."""
        return self.trial.frames[t] if self.received[t] else None

    @property
    def truth(self) -> np.ndarray:
        """T x 6 true PSM tool-tip positions (scoring only)."""
        return self.trial.psm_position


def stream_rate(streams: Sequence[ReceivedStream], who: str = "streams") -> float:
    """The one rate (Hz) of ``streams``' trials: what every count of ticks derived from seconds is taken at
    (a mix of rates has no one tick, so it is refused)."""
    rates = {float(s.trial.rate_hz) for s in streams}
    if len(rates) != 1:
        raise ValueError(f"{who}: the streams must share one rate, got {sorted(rates)} Hz")
    return rates.pop()


def last_received_index(received: np.ndarray) -> np.ndarray:
    """(T,) index of the newest received packet at or before each tick; -1 before the first one."""
    idx = np.where(received, np.arange(len(received)), -1)
    return np.maximum.accumulate(idx) if len(idx) else idx


def frames_since_received(received: np.ndarray) -> np.ndarray:
    """(T,) k = ticks since the newest received packet (0 on a received tick); -1 before the first packet."""
    last = last_received_index(received)
    return np.where(last >= 0, np.arange(len(received)) - last, -1)


def runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, lengths) of the runs of True in ``mask``, in order; ``runs(~received)`` gives the outages.

    The one run finder: the trace statistics (``network.metrics.run_lengths``) and the figures' shading of
    lost intervals both call it.
    """
    x = np.asarray(mask, dtype=bool)
    edges = np.diff(np.concatenate([[False], x, [False]]).astype(np.int8))
    starts = np.flatnonzero(edges == 1)
    return starts, np.flatnonzero(edges == -1) - starts


def damped_basis(k: np.ndarray | float, tau: np.ndarray | float) -> np.ndarray:
    """τ · (1 − e^(−k/τ)) frames: how far a damped velocity carries after k lost frames (broadcasts).

    The one place this law lives, beside the stream it extrapolates: the classical ``DampedVelocity``
    estimator and the neural models' prior (``tipcast.neural.prior.DampedPrior``) both call it, each with
    its own fitted g and τ.
    """
    tau = np.asarray(tau, dtype=float)
    return tau * -np.expm1(-np.asarray(k, dtype=float) / tau)


def trace_seed(condition: str, trial_name: str, seed: int) -> np.random.SeedSequence:
    """A seed sequence determined by (condition, trial name, seed) alone.

    Hashing (rather than Python's salted ``hash``) makes traces identical across processes and machines.
    """
    digest = hashlib.sha256(f"{condition}|{trial_name}|{seed}".encode()).digest()
    return np.random.SeedSequence(int.from_bytes(digest[:16], "little"))


def trace_rng(condition: str, trial_name: str, seed: int) -> np.random.Generator:
    """The random generator for the loss/delay trace of (condition, trial, seed)."""
    return np.random.default_rng(trace_seed(condition, trial_name, seed))
