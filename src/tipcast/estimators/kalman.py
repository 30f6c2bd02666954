"""Constant-velocity and constant-acceleration Kalman filters on the PSM tool-tip positions.

Model (per coordinate, time in frames, positions in metres): state [p, v] (CV) or [p, v, a] (CA), transition
F = exp(A·1 frame), continuous white-noise process with spectral density q (on acceleration for CV, on jerk
for CA), and a position measurement with variance r on every received tick. A lost tick only predicts. The
estimate is the filtered position (the prediction on a lost tick).

The six coordinates share F, Q, r and the measurement times, so they share one covariance P: the filter
tracks a (n × 6) state and one (n × n) P, which is why a step costs a handful of tiny numpy operations.

Tuning (``fit``, when ``process_noise`` / ``measurement_noise`` are None): a grid search over (q, r) that
minimises the lost-step RMSE on the training streams. All grid points run side by side as one bank of
filters (a leading axis G), so the search costs about as much as one filter pass over the training streams.
The search and ``step`` use the same ``KalmanBank`` code, so the tuned filter is the one that is scored.

Fitted attributes (after ``fit`` only): ``mean_position_``, ``process_noise_`` (q), ``measurement_noise_`` (r)
and ``tuning_`` (the grid and its lost-step RMSE; empty when both noises were given).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.estimators.laws import kalman_ahead
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream


def _transition(order: int) -> tuple[np.ndarray, np.ndarray]:
    """F and the unit-density process covariance Q1 for dt = 1 frame (Q = q · Q1)."""
    if order == 2:
        F = np.array([[1.0, 1.0], [0.0, 1.0]])
        Q1 = np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
    elif order == 3:
        F = np.array([[1.0, 1.0, 0.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
        Q1 = np.array([[1 / 20, 1 / 8, 1 / 6], [1 / 8, 1 / 3, 1 / 2], [1 / 6, 1 / 2, 1.0]])
    else:
        raise ValueError(f"order must be 2 (CV) or 3 (CA), got {order}")
    return F, Q1


class KalmanBank:
    """G linear Kalman filters side by side, each tracking 6 coordinates with one shared covariance.

    ``q`` and ``r`` are (G,) arrays; ``rate_var`` is the prior variance of the velocity (and acceleration)
    at the first packet, where the position is initialised to the measurement and the rates to 0.
    """

    def __init__(self, order: int, q: np.ndarray, r: np.ndarray, rate_var: float) -> None:
        self.F, Q1 = _transition(order)
        self.FT = self.F.T.copy()
        q, r = np.atleast_1d(np.asarray(q, float)), np.atleast_1d(np.asarray(r, float))
        self.Q = q[:, None, None] * Q1
        self.r = r
        self.P0 = np.zeros_like(self.Q)
        self.P0[:, 0, 0] = r
        for i in range(1, order):
            self.P0[:, i, i] = rate_var
        self.order = order
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None  # (G, n, 6)
        self.P = self.P0.copy()  # (G, n, n)

    def step(self, z: np.ndarray | None) -> np.ndarray | None:
        """Consume one tick (z: the 6 measured positions or None); return the (G, 6) positions, or None
        before the first measurement."""
        if self.x is None:
            if z is None:
                return None
            self.x = np.zeros((len(self.r), self.order, z.shape[-1]))
            self.x[:, 0, :] = z
            return self.x[:, 0, :]
        # predict
        self.x = self.F @ self.x
        self.P = self.F @ self.P @ self.FT + self.Q
        if z is not None:
            # update with H = [1, 0, (0)]: S = P00 + r, K = P[:, 0] / S
            P = self.P
            K = P[:, :, 0] / (P[:, 0, 0] + self.r)[:, None]  # (G, n)
            self.x = self.x + K[:, :, None] * (z - self.x[:, 0, :])[:, None, :]
            self.P = P - K[:, :, None] * P[:, None, 0, :]
        return self.x[:, 0, :]


class KalmanFilter(Estimator):
    order = 2
    #: tuning grid (frames, metres), half-decade steps: q spans smooth to jerky motion, r is the measurement
    #: noise from 1 µm to 1 mm std. Only q / r and the prior matter much, so the 2-D grid mostly scans q / r.
    PROCESS_GRID = np.geomspace(1e-13, 1e-5, 17)
    MEASUREMENT_GRID = np.array([1e-12, 1e-10, 1e-8, 1e-6])

    def __init__(self, process_noise: float | None = None, measurement_noise: float | None = None,
                 rate_var: float = 1e-6) -> None:
        for label, value in (("process_noise", process_noise), ("measurement_noise", measurement_noise),
                             ("rate_var", rate_var)):
            if value is not None and not value > 0:
                raise ValueError(f"{label} must be > 0, got {value}")
        self.process_noise = process_noise
        self.measurement_noise = measurement_noise
        self.rate_var = rate_var

    def _reset(self) -> None:
        self._bank = KalmanBank(self.order, np.array([self.process_noise_]),
                                np.array([self.measurement_noise_]), self.rate_var)

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        x = self._bank.step(None if frame is None else frame[SCHEMA.psm_position])
        return self.mean_position_.copy() if x is None else x[0].copy()

    @property
    def transition(self) -> np.ndarray:
        """F (n × n), one frame of the model (``laws.kalman_ahead`` predicts with it)."""
        return _transition(self.order)[0]

    @property
    def posterior(self) -> np.ndarray | None:
        """(n, 6) a copy of the filter's state after the last tick, None before the first packet: what the
        law extrapolates from (``combined`` reads it at its shadow anchors)."""
        self._check_fitted("reading .posterior")
        x = self._bank.x
        return None if x is None else x[0].copy()

    def peek_lost(self) -> np.ndarray:
        """The estimate ``step(None)`` would return now: the one-tick prediction, no update (O(1))."""
        self._check_fitted("peek_lost")
        bank = self._bank
        return self.mean_position_.copy() if bank.x is None else (bank.F @ bank.x[0])[0]

    def _lost_table(self, horizon: int) -> np.ndarray:
        """The prediction F^k·x of the posterior (a lost tick updates nothing else the output reads)."""
        bank = self._bank
        if bank.x is None:
            return np.repeat(self.mean_position_[None], horizon, axis=0)
        return kalman_ahead(bank.F, bank.x[0], horizon)

    def _fit(self, streams: list[ReceivedStream]) -> dict[str, Any]:
        if self.process_noise is not None and self.measurement_noise is not None:
            return {"process_noise_": float(self.process_noise),
                    "measurement_noise_": float(self.measurement_noise), "tuning_": {}}
        qs = self.PROCESS_GRID if self.process_noise is None else np.array([self.process_noise])
        rs = self.MEASUREMENT_GRID if self.measurement_noise is None else np.array([self.measurement_noise])
        q, r = (a.ravel() for a in np.meshgrid(qs, rs, indexing="ij"))
        bank = KalmanBank(self.order, q, r, self.rate_var)
        sse = np.zeros(len(q))
        n = 0
        for s in streams:
            bank.reset()
            frames, received, truth = s.trial.frames, s.received, s.truth
            started = False
            for t in range(len(s)):
                x = bank.step(frames[t, SCHEMA.psm_position] if received[t] else None)
                started = started or received[t]
                if started and not received[t]:
                    sse += ((x - truth[t]) ** 2).sum(axis=1)
                    n += 1
        if n == 0:
            raise ValueError(f"{self.name}: cannot tune the noise: the training streams have no lost step "
                             "after a received packet")
        best = int(np.argmin(sse))
        rmse_mm = 1e3 * np.sqrt(sse / (6 * n))
        return {"process_noise_": float(q[best]), "measurement_noise_": float(r[best]),
                "tuning_": {"q": q.tolist(), "r": r.tolist(), "rmse_lost_mm": rmse_mm.tolist()}}

    def _fitted_params(self) -> dict[str, float]:
        return {"process_noise": self.process_noise_, "measurement_noise": self.measurement_noise_}


class KalmanCV(KalmanFilter):
    """Constant-velocity Kalman filter (state [p, v] per coordinate, white-noise acceleration)."""

    name = "kalman-cv"
    order = 2


class KalmanCA(KalmanFilter):
    """Constant-acceleration Kalman filter (state [p, v, a] per coordinate, white-noise jerk)."""

    name = "kalman-ca"
    order = 3
    PROCESS_GRID = np.geomspace(1e-16, 1e-8, 17)
