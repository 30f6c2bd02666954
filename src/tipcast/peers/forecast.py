"""A multi-step forecaster behind tipcast's causal estimator interface: forecast at the last received frame.

The forecaster maps a window of the last ``input_size`` (L) positions ending at a received tick s (the
anchor) to the next ``horizon`` (H) positions. As an estimator:

- received tick: the received position (the packet carries it);
- the k-th lost tick after s, k <= H: forecast step k made from the window ending at s;
- k > H: the step-H forecast held (``beyond_horizon="hold"``; the peers carry no damped-velocity prior of
  tipcast's, so nothing is decayed towards);
- before the first packet: the training mean (not scored).

One forecast per received tick that is followed by a loss (``step`` caches it at the first lost tick and
looks it up afterwards: O(1) per lost tick); the vectorised ``estimate`` batches exactly those windows
(a test checks it equals the step loop).

Gaps inside the input window, the way tipcast's networks see them (``tipcast.neural.features``: a lost
tick's position channel is 0 relative to the anchor, with a 0 in the mask channel): a lost tick (and a tick
before the stream starts) enters the window as the anchor's position p_s and with ``available_mask`` 0, so
NHITS zeroes its residual there and the per-window scaler ignores it; Informer and PatchTST read no mask and
see p_s. Subclasses implement ``_forecast_windows(values (n, L, 6), mask (n, L)) -> (n, H, 6)``.
"""

from __future__ import annotations

import numpy as np

from tipcast.estimators.base import N_TARGETS, Estimator
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, last_received_index


def anchor_windows(pos: np.ndarray, received: np.ndarray, anchors: np.ndarray, L: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(n, L, 6) input windows ending at each anchor (a received tick) and their (n, L) masks: a lost or
    pre-stream tick holds the anchor's position with mask 0 (module docstring)."""
    idx = anchors[:, None] + np.arange(-L + 1, 1)[None, :]  # (n, L)
    inside = idx >= 0
    safe = np.where(inside, idx, 0)
    mask = inside & received[safe]
    vals = np.where(mask[..., None], pos[safe], pos[anchors][:, None, :])
    return vals, mask.astype(float)


class ForecastPeer(Estimator):
    """Base of the forecasting peers: anchoring, the cached forecast, the lookup (module docstring)."""

    name = "forecast-peer"
    input_size: int = 48
    horizon: int = 32

    # -- to implement ------------------------------------------------------------------------------------
    def _forecast_windows(self, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # -- step: the reference -----------------------------------------------------------------------------
    def _reset(self) -> None:
        L = self.input_size
        self._vals = np.zeros((L, N_TARGETS))  # the last L ticks' positions (ring, oldest at _head)
        self._mask = np.zeros(L)
        self._head = 0
        self._anchor: np.ndarray | None = None  # last received position
        self._k = 0  # frames since it
        self._fc: np.ndarray | None = None  # forecast from the anchor's window (computed at the first loss)
        self.forwards = 0

    def _push(self, value: np.ndarray, received: bool) -> None:
        self._vals[self._head] = value
        self._mask[self._head] = float(received)
        self._head = (self._head + 1) % self.input_size

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        if frame is not None:
            p = frame[SCHEMA.psm_position].astype(float)
            self._push(p, True)
            self._anchor, self._k, self._fc = p, 0, None
            return p.copy()
        if self._anchor is None:
            self._push(np.zeros(N_TARGETS), False)
            return self.mean_position_.copy()
        if self._fc is None:  # the first lost tick after the anchor: one forecast from its window
            self._fc = self._anchor_forecast()
        self._push(np.zeros(N_TARGETS), False)
        self._k += 1
        return self._fc[min(self._k, self.horizon) - 1].copy()

    def _anchor_forecast(self) -> np.ndarray:
        """The forecast from the window ending at the anchor (the ring before this lost tick is pushed)."""
        order = (self._head + np.arange(self.input_size)) % self.input_size
        m = self._mask[order]
        v = np.where(m[:, None] > 0, self._vals[order], self._anchor[None, :])
        self.forwards += 1
        return self._forecast_windows(v[None], m[None])[0]

    def _lost_table(self, horizon: int) -> np.ndarray:
        if self._anchor is None:
            return np.repeat(self.mean_position_[None], horizon, axis=0)
        if self._fc is None:
            self._fc = self._anchor_forecast()
        k = np.minimum(self._k + np.arange(1, horizon + 1), self.horizon)
        return self._fc[k - 1].copy()

    # -- the same numbers, batched -------------------------------------------------------------------------
    def _forecasts(self, stream: ReceivedStream, anchors: np.ndarray) -> np.ndarray:
        pos = stream.trial.frames[:, SCHEMA.psm_position]
        if not len(anchors):
            return np.zeros((0, self.horizon, N_TARGETS))
        vals, mask = anchor_windows(pos, np.asarray(stream.received, bool), anchors, self.input_size)
        return self._forecast_windows(vals, mask)

    def _estimate(self, stream: ReceivedStream) -> np.ndarray:
        received = np.asarray(stream.received, bool)
        frames = stream.trial.frames
        T = len(received)
        out = np.empty((T, N_TARGETS))
        out[:] = self.mean_position_
        out[received] = frames[received][:, SCHEMA.psm_position]
        last = last_received_index(received)
        lost = (~received) & (last >= 0)
        if not lost.any():
            return out
        anchors = np.flatnonzero(received[:-1] & ~received[1:])  # received ticks followed by a loss
        fc = self._forecasts(stream, anchors)
        s = last[lost]
        k = np.minimum(np.flatnonzero(lost) - s, self.horizon)
        out[lost] = fc[np.searchsorted(anchors, s), k - 1]
        return out

    def _lost_tables(self, stream: ReceivedStream, horizon: int) -> np.ndarray:
        """The lost table after every received tick, from one batched forecast per received tick."""
        received = np.asarray(stream.received, bool)
        out = np.full((len(received), horizon, N_TARGETS), np.nan)
        anchors = np.flatnonzero(received)
        fc = self._forecasts(stream, anchors)
        k = np.minimum(np.arange(1, horizon + 1), self.horizon)
        out[anchors] = fc[:, k - 1]
        return out
