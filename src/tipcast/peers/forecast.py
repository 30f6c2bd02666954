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

#: how a window's own gaps reach the forecaster (module docstring)
FILLS = ("anchor", "hold", "interp")


def anchor_windows(pos: np.ndarray, received: np.ndarray, anchors: np.ndarray, L: int, fill: str = "anchor"
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(n, L, 6) input windows ending at each anchor (a received tick) and their (n, L) masks.

    A lost or pre-stream tick of the window: ``"anchor"`` the anchor's position with mask 0 (tipcast's
    encoding); ``"hold"`` the window's last received position before it (the first received one before
    any) with mask 1; ``"interp"`` linear in time between the window's received ticks around it, mask 1.
    Every value comes from a received tick <= the anchor: causal."""
    idx = anchors[:, None] + np.arange(-L + 1, 1)[None, :]  # (n, L)
    inside = idx >= 0
    safe = np.where(inside, idx, 0)
    got = inside & received[safe]
    if fill == "anchor":
        return np.where(got[..., None], pos[safe], pos[anchors][:, None, :]), got.astype(float)
    j = np.arange(L)[None, :]
    prev = np.maximum.accumulate(np.where(got, j, -1), axis=1)  # last received slot <= j (-1: none)
    nxt = np.minimum.accumulate(np.where(got, j, L)[:, ::-1], axis=1)[:, ::-1]  # first received >= j
    prev_ok = prev >= 0
    lo = np.where(prev_ok, prev, nxt)  # before the first received slot: that slot (held backwards)
    hi = nxt if fill == "interp" else lo
    rows = np.arange(len(anchors))[:, None]
    p_lo, p_hi = pos[safe[rows, lo]], pos[safe[rows, hi]]
    w = np.where(prev_ok & (hi > lo), (j - lo) / np.maximum(hi - lo, 1), 0.0)[..., None]
    return p_lo + w * (p_hi - p_lo), np.ones((len(anchors), L))


class ForecastPeer(Estimator):
    """Base of the forecasting peers: anchoring, the cached forecast, the lookup (module docstring)."""

    name = "forecast-peer"
    input_size: int = 48
    horizon: int = 32
    fill: str = "anchor"  # FILLS; a forecaster trained on whole recordings may prefer "hold" / "interp"

    # -- to implement ------------------------------------------------------------------------------------
    def _forecast_windows(self, values: np.ndarray, mask: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # -- step: the reference -----------------------------------------------------------------------------
    def _reset(self) -> None:
        L = self.input_size
        self._vals = np.zeros((L, N_TARGETS))  # the last L ticks' positions (ring, oldest at _head)
        self._mask = np.zeros(L)  # 1: received
        self._n = 0  # ticks pushed (the ring holds min(n, L) of them)
        self._head = 0
        self._anchor: np.ndarray | None = None  # last received position
        self._k = 0  # frames since it
        self._fc: np.ndarray | None = None  # forecast from the anchor's window (computed at the first loss)
        self.forwards = 0

    def _push(self, value: np.ndarray, received: bool) -> None:
        self._vals[self._head] = value
        self._mask[self._head] = float(received)
        self._head = (self._head + 1) % self.input_size
        self._n += 1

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
        L = self.input_size
        order = (self._head + np.arange(L)) % L
        # the window as a stream of its own (ticks before the stream start are not received)
        pos, rec = self._vals[order], self._mask[order] > 0
        rec[: max(L - self._n, 0)] = False
        v, m = anchor_windows(pos, rec, np.array([L - 1]), L, self.fill)
        self.forwards += 1
        return self._forecast_windows(v, m)[0]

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
        vals, mask = anchor_windows(pos, np.asarray(stream.received, bool), anchors, self.input_size,
                                    self.fill)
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
