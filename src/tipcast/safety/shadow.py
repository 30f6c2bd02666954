"""Shadow forecasts: what an estimator *would* have output at a received tick had that packet been lost.

At a received tick t the receiver learns the truth p_t, so every forecast it could have used for t —
the one from the previous anchor, and more generally the ones from the anchors 1..H ticks back — can be
scored for free, causally (nothing after t is touched). Those "shadow errors" grow with the surgeon, the
task and the network, which is what a calibrated bound needs to know at run time.

- ``ShadowReference``: the damped-velocity law (``tipcast.estimators.laws.VelocityLaw``) forecast from each
  of the last H received anchors: an estimator-agnostic difficulty score at O(H) per tick (H numpy rows).
- ``sigma_age``: how many ticks ago the reference's 1-step σ was last updated (its staleness).
- ``peek_lost``: the estimator's *own* lost-tick estimate without consuming the tick: the estimator's
  ``peek_lost`` method (classical: a formula on the state; neural: its pending forecast); anything else
  falls back to stepping a deep copy.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.estimators.laws import VelocityLaw
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import last_received_index


def peek_lost(est: Estimator) -> np.ndarray:
    """The (6,) estimate ``est.step(None)`` would return now, without changing ``est``.

    The estimators here answer with their own ``peek_lost`` (a formula on their state, or the neural
    model's pending forecast: O(1)); any other estimator is stepped on a deep copy (correct, but as costly
    as its state).
    """
    own = getattr(est, "peek_lost", None)
    if callable(own):
        return own()
    return copy.deepcopy(est).step(None)


def arm_norms(x: np.ndarray) -> np.ndarray:
    """Per-arm 3-D norms of (..., 6) values: (..., 2)."""
    return np.sqrt((x.reshape(*x.shape[:-1], 2, 3) ** 2).sum(axis=-1))


def sigma_age(received: np.ndarray) -> np.ndarray:
    """(T,) ticks since σ (``ShadowReference``'s 1-step EWMA) was last updated: 0 at a tick received right
    after a received one (the 1-step shadow is scored there), counting up after it; 10⁹ before the first
    update. How stale the bound's difficulty score is (``experiments/bound_staleness``)."""
    received = np.asarray(received, bool)
    upd = np.zeros(len(received), bool)
    upd[1:] = received[1:] & received[:-1]
    last = last_received_index(upd)
    return np.where(last >= 0, np.arange(len(received)) - last, 10**9)


class ShadowReference:
    """EWMAs σ_h (per arm, metres) of the damped-velocity shadow error at horizons h = 1..H.

    At every received tick t and every h with packet t−h received, the forecast
    p_{t−h} + g·v_{t−h}·Δt·τ(1 − e^(−h/τ)) is scored against p_t and folded into σ_h with weight λ.
    σ_h is NaN until horizon h has been scored once. Lost ticks only age the anchors.
    """

    def __init__(self, gain: float, tau: float, horizon: int = 30, lam: float = 0.1) -> None:
        if horizon < 1 or not 0.0 < lam <= 1.0:
            raise ValueError(f"ShadowReference: need horizon >= 1 and 0 < lam <= 1, got {horizon}, {lam}")
        self.gain, self.tau, self.horizon, self.lam = float(gain), float(tau), int(horizon), float(lam)
        self.law = VelocityLaw(self.gain, self.tau)
        # c_h = g·Δt·b(h) for h = 1..H: the forecast from an anchor h ticks old is P + c_h·V
        self._coef = self.law.coef(np.arange(1, self.horizon + 1))
        self.reset()

    def reset(self) -> None:
        H = self.horizon
        # row j holds the anchor received j+1 ticks before the coming tick (a shift register by age)
        self._P = np.zeros((H, 6))
        self._V = np.zeros((H, 6))
        self._ok = np.zeros(H, dtype=bool)
        self._S = np.full((H, 2), np.nan)  # σ_1 as it was right after each anchor (what a burst would use)
        self.sigma = np.full((H, 2), np.nan)
        # the newest anchor whatever its age (a burst may outlast H), and ticks since it
        self._lp: np.ndarray | None = None
        self._lv = np.zeros(6)
        self._lk = 0
        # at a received tick: the shadow error of the newest earlier anchor, and its age (0: none)
        self.last_shadow_error = np.full(2, np.nan)
        self.last_shadow_age = 0
        # at a received tick: the shadow errors (H, 2) of the anchors 1..H ticks back, and which exist
        self.shadow_errors = np.zeros((H, 2))
        self.shadow_ok = np.zeros(H, dtype=bool)

    def forecast_last(self, k: int, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The reference forecast k ticks after an anchor (p, v)."""
        return self.law.at(p, v, k)

    def step(self, frame: np.ndarray | None) -> None:
        """Consume tick t (frame = packet t or None): score the shadows at a received tick, age anchors."""
        self.shadow_ok[:] = False
        if frame is not None:
            p = frame[SCHEMA.psm_position]
            if self._ok.any():
                e = arm_norms(self._P + self._coef[:, None] * self._V - p)  # (H, 2)
                ok = self._ok
                s = self.sigma[ok]
                self.sigma[ok] = np.where(np.isnan(s), e[ok], s + self.lam * (e[ok] - s))
                self.shadow_errors, self.shadow_ok = e, ok.copy()
            if self._lp is not None:
                age = self._lk + 1
                self.last_shadow_error = arm_norms(self.forecast_last(age, self._lp, self._lv) - p)
                self.last_shadow_age = age
            self._lp, self._lv, self._lk = p, frame[SCHEMA.psm_velocity], 0
        else:
            self.last_shadow_age = 0
            self._lk += 1
        self._P[1:] = self._P[:-1]
        self._V[1:] = self._V[:-1]
        self._ok[1:] = self._ok[:-1]
        self._S[1:] = self._S[:-1]
        self._S[0] = self.sigma[0]
        if frame is None:
            self._ok[0] = False
        else:
            self._P[0], self._V[0], self._ok[0] = frame[SCHEMA.psm_position], frame[SCHEMA.psm_velocity], True

    def offline(self, frames: np.ndarray, received: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A whole stream at once, from a reset: what ``step`` would have computed tick by tick.

        Returns ``errors`` (T, H, 2): at received tick t, row h−1 is the shadow error of the anchor h ticks
        back (``shadow_errors``; 0 where ``ok`` is False), ``ok`` (T, H) (``shadow_ok``, False at lost
        ticks), and ``sigma1`` (T, 2): σ_1 right after each tick (``sigma[0]``). The errors are the same float
        expressions as ``step``'s; σ_1 is the same recurrence on the same floats. For offline scoring
        (``offline.bound_stream``), where stepping ~60-row numpy arrays per tick dominated the cost."""
        T, H = len(received), self.horizon
        received = np.asarray(received, bool)
        pos, vel = frames[:, SCHEMA.psm_position], frames[:, SCHEMA.psm_velocity]
        src = np.arange(T)[:, None] - np.arange(1, H + 1)[None, :]  # (T, H): the anchor's tick t − h
        ok = received[:, None] & (src >= 0) & received[np.maximum(src, 0)]
        safe = np.maximum(src, 0)
        err = arm_norms(pos[safe] + self._coef[None, :, None] * vel[safe] - pos[:, None, :])
        err = np.where(ok[:, :, None], err, 0.0)
        sigma1 = np.full((T, 2), np.nan)
        s0, s1 = math.nan, math.nan
        lam = self.lam
        upd = np.flatnonzero(ok[:, 0])
        e1 = err[upd, 0].tolist()
        out = []
        for a, b in e1:  # σ_1's EWMA, as ``step`` updates it (the same float operations)
            s0 = a if s0 != s0 else s0 + lam * (a - s0)
            s1 = b if s1 != s1 else s1 + lam * (b - s1)
            out.append((s0, s1))
        if len(upd):
            sigma1[upd] = np.array(out)
            # carried forward between updates (a tick without an update leaves σ_1 as it was)
            idx = np.where(np.isin(np.arange(T), upd), np.arange(T), -1)
            idx = np.maximum.accumulate(idx)
            sigma1 = np.where((idx >= 0)[:, None], sigma1[np.maximum(idx, 0)], np.nan)
        return err, ok, sigma1

    @property
    def anchor_sigma(self) -> np.ndarray:
        """(H, 2): σ_1 right after each anchor, row h−1 for the anchor h ticks before the coming tick:
        the σ a burst from that anchor would have used. Read it *before* ``step`` of the tick it is for."""
        return self._S.copy()
