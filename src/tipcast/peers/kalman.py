"""filterpy's ``KalmanFilter`` as a tipcast peer, set up as its documentation (and its book) shows.

Per coordinate a constant-velocity ([p, v]) or constant-acceleration ([p, v, a]) state, time in frames
(dt = 1), ``Q = Q_discrete_white_noise(dim, dt=1, var=q)``, a position measurement ``R = r`` on every
received tick; a lost tick only predicts. The 6 coordinates are one block-diagonal filter (one
``predict`` / ``update`` per tick). The estimate is the filter's position (the prediction on a lost tick),
the measured position before the first packet's update is the training mean.

Q and R as a user would fit them: a grid over (q, r) scored by the lost-step RMSE on validation user C's
streams (``fit(streams, weight_streams=...)``: ``tipcast.benchmark.evaluate.fit_estimator`` hands the
validation user's streams, never a test user's); without them, on the training streams.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag

from tipcast.estimators.base import N_TARGETS, Estimator
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream

#: the grid (q in m^2 per frame^3 of white acceleration / jerk, r in m^2): 1e-3 mm .. 1 mm of motion noise
Q_GRID = tuple(10.0 ** np.arange(-14, -5.5, 1.0))
R_GRID = (1e-12, 1e-10, 1e-8)
#: conditions of the (validation) streams the grid is scored on (one of each pair: the cost is filterpy's)
GRID_CONDITIONS = ("c2", "c4", "c6")


class PeerKalman(Estimator):
    """``PeerKalman(order=2)``: constant velocity; ``order=3``: constant acceleration."""

    name = "peer-kalman"

    def __init__(self, order: int = 2, q: float | None = None, r: float | None = None,
                 name: str | None = None) -> None:
        if order not in (2, 3):
            raise ValueError(f"order must be 2 (constant velocity) or 3 (constant acceleration), got {order}")
        self.order = order
        self.q = q
        self.r = r
        self.name = name or ("peer-kalman-cv" if order == 2 else "peer-kalman-ca")

    def _filter(self, q: float, r: float) -> KalmanFilter:
        n = self.order
        kf = KalmanFilter(dim_x=n * N_TARGETS, dim_z=N_TARGETS)
        F1 = np.array([[1.0, 1.0, 0.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])[:n, :n]
        kf.F = block_diag(*[F1] * N_TARGETS)
        kf.H = np.zeros((N_TARGETS, n * N_TARGETS))
        kf.H[np.arange(N_TARGETS), np.arange(N_TARGETS) * n] = 1.0
        kf.Q = block_diag(*[Q_discrete_white_noise(dim=n, dt=1.0, var=q)] * N_TARGETS)
        kf.R = np.eye(N_TARGETS) * r
        return kf

    def _fit(self, streams: list[ReceivedStream], weight_streams: list[ReceivedStream] | None = None
             ) -> dict[str, Any]:
        if self.q is not None and self.r is not None:
            return {"q_": float(self.q), "r_": float(self.r), "tuning_": []}
        score_on = weight_streams or self.__dict__.get("_weights") or streams
        score_on = [s for s in score_on if s.condition in GRID_CONDITIONS] or score_on
        grid = []
        for q in (Q_GRID if self.q is None else (self.q,)):
            for r in (R_GRID if self.r is None else (self.r,)):
                sq, n = 0.0, 0
                for s in score_on:
                    e = self._run(s, q, r) - s.truth
                    lost = ~np.asarray(s.received, bool)
                    sq += float((e[lost] ** 2).sum())
                    n += int(lost.sum()) * N_TARGETS
                grid.append({"q": q, "r": r, "rmse_lost_mm": 1e3 * np.sqrt(sq / max(n, 1))})
        best = min(grid, key=lambda g: g["rmse_lost_mm"])
        return {"q_": best["q"], "r_": best["r"], "tuning_": grid}

    def fit(self, streams: Any, weight_streams: Any = None) -> PeerKalman:  # type: ignore[override]
        """Fit on the training streams; Q, R on ``weight_streams`` (validation user C) when given."""
        self._weights = list(weight_streams) if weight_streams else None
        try:
            return super().fit(streams)
        finally:
            self._weights = None

    def _fitted_params(self) -> dict[str, Any]:
        return {"q": self.q_, "r": self.r_, "order": self.order}

    def _run(self, stream: ReceivedStream, q: float, r: float) -> np.ndarray:
        """(T, 6) estimates of a stream with the filter (q, r): the step loop, without the gate."""
        kf, out = self._filter(q, r), np.empty((len(stream), N_TARGETS))
        started = False
        mean = getattr(self, "mean_position_", None)
        for t, got in enumerate(stream.received):
            z = stream.trial.frames[t, SCHEMA.psm_position] if got else None
            started = self._tick(kf, z, started, r)
            out[t] = kf.x[:: self.order, 0] if started else (0.0 if mean is None else mean)
        return out

    def _tick(self, kf: KalmanFilter, z: np.ndarray | None, started: bool, r: float) -> bool:
        if not started:
            if z is None:
                return False
            kf.x = np.zeros((self.order * N_TARGETS, 1))
            kf.x[:: self.order, 0] = z
            kf.P = np.eye(self.order * N_TARGETS)
            kf.P[:: self.order, :: self.order] = np.eye(N_TARGETS) * r
            for i in range(1, self.order):  # rates start at 0 with a (1 mm/frame)^2 prior variance
                kf.P[i:: self.order, i:: self.order] = np.eye(N_TARGETS) * 1e-6
            return True
        kf.predict()
        if z is not None:
            kf.update(z)
        return True

    def _reset(self) -> None:
        self._kf = self._filter(self.q_, self.r_)
        self._started = False
        self._powers: np.ndarray | None = None

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        z = None if frame is None else frame[SCHEMA.psm_position]
        self._started = self._tick(self._kf, z, self._started, self.r_)
        return self._kf.x[:: self.order, 0].copy() if self._started else self.mean_position_.copy()

    def _lost_table(self, horizon: int) -> np.ndarray:
        """The next ``horizon`` predictions without changing the filter: H F^k x, k = 1..horizon (the
        (horizon, 6, n·6) stack H F^k cached: one matrix product per received tick)."""
        if not self._started:
            return np.repeat(self.mean_position_[None], horizon, axis=0)
        powers = self.__dict__.get("_powers")
        if powers is None or len(powers) < horizon:
            rows, Fk = [], np.eye(len(self._kf.F))
            for _ in range(horizon):
                Fk = self._kf.F @ Fk
                rows.append(self._kf.H @ Fk)
            powers = self._powers = np.stack(rows)
        return powers[:horizon] @ self._kf.x[:, 0]
