"""Fixed playout delay D: the estimate of tick t is produced at tick t + D, so it may use packets <= t + D.

PROTOCOL.md allows "a variant with a fixed playout delay of D frames" that must say D.
``FixedLag(estimator, D)`` turns any causal estimator into such a fixed-lag estimator, generically:

- a received tick keeps its packet;
- a lost tick t whose outage ends within the playout window (the next packet n arrives with n <= t + D)
  keeps the estimator's own causal estimate plus a correction ramp that pins it to packet n. The estimator's
  path extrapolated one frame to n (2·est[n-1] − est[n-2], known at n − 1) misses p_n by r; tick t gets
  est[t] + w·r, w = (t − m)/(n − m) rising from 0 at an anchor m to 1 at n, m = max(p, n − D − 1) with p
  the last received packet. A short outage (n − p <= D + 1) is corrected over its whole length, a longer
  one over its last D ticks only, so the output stays continuous. For hold-last this is linear
  interpolation between the packets around the outage (what a jitter buffer does); for an extrapolator it
  keeps the estimator's shape (velocity) and removes its drift;
- every other lost tick (the outage is still on at t + D) keeps the estimator's own causal estimate.

It uses only packets <= t + D (tests check it), and D = 0 is the estimator itself. The neural models are not
retrained for a lag: a model trained to use future packets could do better; this wrapper measures what the
delay buys any estimator for free.
"""

from __future__ import annotations

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, last_received_index


def next_received_index(received: np.ndarray) -> np.ndarray:
    """(T,) index of the first received packet at or after each tick; T when there is none."""
    T = len(received)
    idx = np.where(received, np.arange(T), T)
    return np.minimum.accumulate(idx[::-1])[::-1] if T else idx


def fixed_lag(estimate: np.ndarray, frames: np.ndarray, received: np.ndarray, delay: int) -> np.ndarray:
    """The fixed-lag estimates (T×6) for playout delay ``delay`` from an estimator's causal ``estimate``."""
    if delay < 0:
        raise ValueError(f"playout delay must be >= 0 frames, got {delay}")
    out = np.array(estimate, dtype=float, copy=True)
    if delay == 0:
        return out
    received = np.asarray(received, bool)
    T = len(received)
    t = np.arange(T)
    p = last_received_index(received)
    n = next_received_index(received)
    bridged = ~received & (p >= 0) & (n < T) & (n - t <= delay)
    if not bridged.any():
        return out
    tb, nb, pb = t[bridged], n[bridged], p[bridged]
    m = np.maximum(pb, nb - delay - 1)
    pos = frames[:, SCHEMA.psm_position]
    # t > p and n > t, so n - 2 >= p: both estimates exist (est[p] is packet p itself)
    miss = pos[nb] - (2.0 * out[nb - 1] - out[nb - 2])
    w = ((tb - m) / (nb - m))[:, None]
    out[tb] = out[tb] + w * miss
    return out


class FixedLag:
    """``FixedLag(estimator, D)``: ``fit`` as the estimator, ``estimate(stream)`` with playout delay D.

    Not an ``Estimator`` subclass on purpose: its output for tick t exists only at tick t + D, so it has no
    causal per-tick ``step`` with the base class's meaning.
    """

    def __init__(self, estimator: Estimator, delay: int) -> None:
        if delay < 0:
            raise ValueError(f"playout delay must be >= 0 frames, got {delay}")
        self.estimator = estimator
        self.delay = delay
        self.name = f"{estimator.name}+D{delay}"

    def fit(self, streams) -> FixedLag:
        self.estimator.fit(streams)
        return self

    def estimate(self, stream: ReceivedStream) -> np.ndarray:
        return fixed_lag(self.estimator.estimate(stream), stream.trial.frames, stream.received, self.delay)
