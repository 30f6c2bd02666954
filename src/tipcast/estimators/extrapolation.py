"""Extrapolation from the last received packet(s): hold-last, linear, velocity, damped velocity.

The laws themselves are written once, in ``tipcast.estimators.laws``. Each estimator keeps O(1) state for
``step`` (the reference, and what a live loop calls) and a vectorised
``estimate`` that computes the same numbers for a whole stream from "index of the last received packet at or
before t" — tests check that both agree on random streams. After k lost frames (k = frames since the last
received packet, 0 on a received tick) with last received position p and PSM linear velocity v (m/s):

- hold-last:        p
- linear:           p + k · (p - p_prev) / (t_last - t_prev)          (the last two received positions)
- velocity:         p + g · v · Δt · k                                 (g fitted by least squares)
- damped-velocity:  p + g · v · Δt · τ · (1 − e^(−k/τ))                (τ in frames and g fitted)

Before the first received packet every estimator outputs the training mean (``Estimator.mean_position_``).
Fitted attributes (after ``fit`` only): ``mean_position_``; ``gain_`` (velocity, damped velocity); ``tau_``
(damped velocity). A parameter given to the constructor is fixed, and its fitted attribute is that value.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tipcast.estimators.base import N_TARGETS, Estimator
from tipcast.estimators.laws import VelocityLaw, linear_at, linear_table
from tipcast.kinematics.schema import DT, SCHEMA
from tipcast.network.stream import ReceivedStream, damped_basis, last_received_index


class HoldLast(Estimator):
    """Repeat the last received position."""

    name = "hold-last"

    def _reset(self) -> None:
        self._p: np.ndarray | None = None

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        if frame is not None:
            self._p = frame[SCHEMA.psm_position]
        return (self.mean_position_ if self._p is None else self._p).copy()

    def peek_lost(self) -> np.ndarray:
        """The estimate ``step(None)`` would return now, without consuming the tick (O(1), no copy)."""
        self._check_fitted("peek_lost")
        return (self.mean_position_ if self._p is None else self._p).copy()

    def _lost_table(self, horizon: int) -> np.ndarray:
        return np.repeat((self.mean_position_ if self._p is None else self._p)[None], horizon, axis=0)

    def _estimate(self, stream: ReceivedStream) -> np.ndarray:
        last = last_received_index(stream.received)
        out = stream.trial.frames[np.maximum(last, 0)][:, SCHEMA.psm_position]
        out[last < 0] = self.mean_position_
        return out


class LinearExtrapolation(Estimator):
    """Extend the line through the last two received positions, per frame elapsed.

    With only one packet received so far there is no slope yet: it holds that packet.
    """

    name = "linear"

    def _reset(self) -> None:
        self._p: np.ndarray | None = None
        self._slope = np.zeros(N_TARGETS)  # metres per frame
        self._k = 0  # frames since the last received packet

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        if frame is not None:
            p = frame[SCHEMA.psm_position]
            if self._p is not None:
                self._slope = (p - self._p) / (self._k + 1)
            self._p, self._k = p, 0
        elif self._p is not None:
            self._k += 1
        if self._p is None:
            return self.mean_position_.copy()
        return linear_at(self._p, self._slope, self._k)

    @property
    def slope(self) -> np.ndarray:
        """(6,) metres per tick between the last two received packets (zeros before the second one): the
        state ``laws.linear_table`` extrapolates from (``combined`` reads it at its shadow anchors)."""
        self._check_fitted("reading .slope")
        return self._slope.copy()

    def peek_lost(self) -> np.ndarray:
        """The estimate ``step(None)`` would return now, without consuming the tick (O(1), no copy)."""
        self._check_fitted("peek_lost")
        return self.mean_position_.copy() if self._p is None else linear_at(self._p, self._slope, self._k + 1)

    def _lost_table(self, horizon: int) -> np.ndarray:
        if self._p is None:
            return np.repeat(self.mean_position_[None], horizon, axis=0)
        return linear_table(self._p, self._slope, self._k + np.arange(1, horizon + 1))

    def _estimate(self, stream: ReceivedStream) -> np.ndarray:
        received = stream.received
        pos = stream.trial.frames[:, SCHEMA.psm_position]
        T = len(received)
        t = np.arange(T)
        last = last_received_index(received)
        # previous received packet of each received packet (-1 for the first one)
        rx = np.flatnonzero(received)
        prev_of = np.full(T, -1)
        prev_of[rx[1:]] = rx[:-1]
        safe_last = np.maximum(last, 0)
        prev = np.where(last >= 0, prev_of[safe_last], -1)
        has_slope = prev >= 0
        slope = np.zeros((T, N_TARGETS))
        slope[has_slope] = ((pos[safe_last] - pos[np.maximum(prev, 0)])[has_slope]
                            / (safe_last - prev)[has_slope, None])
        out = linear_at(pos[safe_last], slope, (t - safe_last)[:, None])
        out[last < 0] = self.mean_position_
        return out


class VelocityBase(Estimator):
    """Shared machinery: p + g · v · Δt · b(k), with a basis b(k) chosen by the subclass."""

    def __init__(self, gain: float | None = None) -> None:
        self.gain = gain

    @property
    def law(self) -> VelocityLaw:
        """The fitted law p + c(k) · v (``tipcast.estimators.laws.VelocityLaw``)."""
        raise NotImplementedError

    def _reset(self) -> None:
        self._law = self.law  # built once per stream: ``step`` only evaluates it
        self._p: np.ndarray | None = None
        self._v = np.zeros(N_TARGETS)
        self._k = 0

    def _step(self, frame: np.ndarray | None, features: np.ndarray | None) -> np.ndarray:
        if frame is not None:
            self._p, self._v, self._k = frame[SCHEMA.psm_position], frame[SCHEMA.psm_velocity], 0
        elif self._p is not None:
            self._k += 1
        if self._p is None:
            return self.mean_position_.copy()
        return self._law.at(self._p, self._v, self._k)

    def peek_lost(self) -> np.ndarray:
        """The estimate ``step(None)`` would return now, without consuming the tick (O(1), no copy)."""
        self._check_fitted("peek_lost")
        if self._p is None:
            return self.mean_position_.copy()
        return self._law.at(self._p, self._v, self._k + 1)

    def _lost_table(self, horizon: int) -> np.ndarray:
        if self._p is None:
            return np.repeat(self.mean_position_[None], horizon, axis=0)
        return self._law.table(self._p, self._v, self._k + np.arange(1, horizon + 1))

    def _lost_tables(self, stream: ReceivedStream, horizon: int) -> np.ndarray:
        out = np.full((len(stream), horizon, N_TARGETS), np.nan)
        rx = np.flatnonzero(stream.received)
        frames = stream.trial.frames[rx]
        out[rx] = self.law.table(frames[:, SCHEMA.psm_position], frames[:, SCHEMA.psm_velocity],
                                 np.arange(1, horizon + 1))
        return out

    def _estimate(self, stream: ReceivedStream) -> np.ndarray:
        frames = stream.trial.frames
        last = last_received_index(stream.received)
        safe_last = np.maximum(last, 0)
        k = np.arange(len(last)) - safe_last
        scale = self.law.coef(k)
        src = frames[safe_last]
        out = src[:, SCHEMA.psm_position] + scale[:, None] * src[:, SCHEMA.psm_velocity]
        out[last < 0] = self.mean_position_
        return out

    def _fitted_params(self) -> dict[str, float]:
        return {"gain": self.gain_}


def _gap_moments(streams: Sequence[ReceivedStream]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Sufficient statistics of the least-squares gain fit, grouped by gap length k >= 1.

    On the lost (scored) steps of the training streams, residual r = truth − p_last and regressor
    u = v_last · Δt (per coordinate). For any basis b(k) the fit of r ≈ g · b(k) · u has
    g = Σ_k b_k A_k / Σ_k b_k² B_k and SSE = C − (Σ b A)² / Σ b² B,
    with A_k = Σ r·u, B_k = Σ u·u and C = Σ r².
    Returns (k values, A, B, C).
    """
    ks, rus, uus = [], [], []
    C = 0.0
    for s in streams:
        frames = s.trial.frames
        last = last_received_index(s.received)
        lost = (~s.received) & (last >= 0)
        if not lost.any():
            continue
        src = frames[last[lost]]
        r = s.truth[lost] - src[:, SCHEMA.psm_position]
        u = src[:, SCHEMA.psm_velocity] * DT
        ks.append(np.flatnonzero(lost) - last[lost])
        rus.append((r * u).sum(axis=1))
        uus.append((u * u).sum(axis=1))
        C += float((r * r).sum())
    if not ks:
        raise ValueError("cannot fit a velocity gain: the training streams have no lost step after a "
                         "received packet (fit on streams sent through a lossy condition)")
    k = np.concatenate(ks)
    kmax = int(k.max())
    A = np.bincount(k, weights=np.concatenate(rus), minlength=kmax + 1)
    B = np.bincount(k, weights=np.concatenate(uus), minlength=kmax + 1)
    present = B > 0
    return np.flatnonzero(present), A[present], B[present], C


class VelocityExtrapolation(VelocityBase):
    """p + g · v · Δt · k: extrapolate with the last received PSM linear velocity.

    ``gain=None`` fits g by least squares on the training streams; ``fit_on`` says on what:

    - ``"one-step"`` (default): every pair of consecutive frames of the training trials,
      p[t+1] − p[t] ≈ g · v[t] · Δt. This calibrates the velocity column against the displacement it
      predicts (the JIGSAWS velocities are smoothed and read ≈ 10 % high: g ≈ 0.9) and is independent of
      the loss pattern, so the estimator stays the plain "extrapolate with the velocity" baseline.
    - ``"lost-steps"``: the lost steps of the training streams (r = truth − p_last against v·Δt·k). This
      minimises the training lost-step error instead, so g shrinks where the training outages are long
      (≈ 0.73 on c1..c6, ≈ 0.14 with b1..b3 included) and the estimator drifts towards hold-last.

    A number for ``gain`` fixes it.
    """

    name = "velocity"

    def __init__(self, gain: float | None = None, fit_on: str = "one-step") -> None:
        if fit_on not in ("one-step", "lost-steps"):
            raise ValueError(f"fit_on must be 'one-step' or 'lost-steps', got {fit_on!r}")
        super().__init__(gain=gain)
        self.fit_on = fit_on

    @property
    def law(self) -> VelocityLaw:
        self._check_fitted("reading .law")
        return VelocityLaw(self.gain_)

    def _fit(self, streams: list[ReceivedStream]) -> dict[str, Any]:
        if self.gain is not None:
            return {"gain_": float(self.gain)}
        if self.fit_on == "lost-steps":
            k, A, B, _ = _gap_moments(streams)
            return {"gain_": float((k * A).sum() / (k * k * B).sum())}
        # one-step: each training trial once (several streams may carry the same trial)
        trials = {s.trial.name: s.trial for s in streams}.values()
        ru = uu = 0.0
        for trial in trials:
            dp = np.diff(trial.psm_position, axis=0)
            u = trial.frames[:-1, SCHEMA.psm_velocity] * DT
            ru, uu = ru + float((dp * u).sum()), uu + float((u * u).sum())
        if uu == 0.0:
            raise ValueError("cannot fit a velocity gain: the training trials' PSM velocity columns are "
                             "all zero")
        return {"gain_": ru / uu}


class DampedVelocity(VelocityBase):
    """p + g · v · Δt · τ · (1 − e^(−k/τ)): the velocity's contribution decays with time constant τ (frames).

    For k ≪ τ it is the velocity extrapolation; for k ≫ τ it stops at p + g·v·Δt·τ instead of running away
    through a long outage. ``tau=None`` / ``gain=None`` fit them on the training streams: for each τ on a fine
    log grid (0.25 to 1000 frames) g has a closed-form least-squares value, and τ minimises the squared error
    of the lost steps.
    """

    name = "damped-velocity"
    TAU_GRID = np.geomspace(0.25, 1000.0, 4001)

    def __init__(self, gain: float | None = None, tau: float | None = None) -> None:
        if tau is not None and tau <= 0:
            raise ValueError(f"tau must be > 0 frames, got {tau}")
        super().__init__(gain=gain)
        self.tau = tau

    @property
    def law(self) -> VelocityLaw:
        self._check_fitted("reading .law")
        return VelocityLaw(self.gain_, self.tau_)

    def _fit(self, streams: list[ReceivedStream]) -> dict[str, Any]:
        if self.gain is not None and self.tau is not None:
            return {"gain_": float(self.gain), "tau_": float(self.tau)}
        k, A, B, C = _gap_moments(streams)
        taus = self.TAU_GRID if self.tau is None else np.array([self.tau])
        b = damped_basis(k[None, :], taus[:, None])  # (n_tau, n_k)
        bA, bbB = b @ A, (b * b) @ B
        gains = bA / bbB if self.gain is None else np.full(len(taus), float(self.gain))
        sse = C - 2 * gains * bA + gains**2 * bbB
        best = int(np.argmin(sse))
        return {"tau_": float(taus[best]), "gain_": float(gains[best])}

    def _fitted_params(self) -> dict[str, float]:
        return {"gain": self.gain_, "tau": self.tau_}
