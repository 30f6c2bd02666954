"""Each candidate's lost-tick output k = 1..K ticks after an anchor, for ``combined``'s shadow errors.

A classical candidate's output k ticks after its last packet is a formula on its state at that packet
(hold-last p; linear p + k·slope; velocity / damped velocity p + c(k)·v; Kalman row 0 of F^k times the
posterior state: the laws of ``tipcast.estimators.laws``, read off each candidate's public state); the
neural candidate's is its forecast from that anchor, and beyond its horizon its own beyond-horizon rule.
``shadow_law`` gives the law once per candidate, ``shadow_tables`` evaluates it for many anchors at once, and
``kalman_run`` / ``NeuralEstimator.forecasts_at`` give the states and forecasts a whole stream needs
(batched, so ``CombinedEstimator.estimate`` equals stepping it tick by tick); ``stream_pieces``
assembles them into a stream's shadow samples."""

from __future__ import annotations

from typing import Any

import numpy as np

from tipcast.estimators.base import N_TARGETS, Estimator
from tipcast.estimators.extrapolation import HoldLast, LinearExtrapolation, VelocityBase
from tipcast.estimators.hedge import bin_of as hedge_bin_of
from tipcast.estimators.kalman import KalmanFilter
from tipcast.estimators.laws import drift, kalman_ahead, linear_table
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, last_received_index


def shadow_law(est: Estimator, k: np.ndarray) -> tuple[str, Any]:
    """How candidate ``est`` extrapolates k = 1..K ticks after an anchor: (kind, coefficients)."""
    if isinstance(est, HoldLast):
        return "hold", None
    if isinstance(est, LinearExtrapolation):
        return "linear", k.astype(float)
    if isinstance(est, VelocityBase):
        return "velocity", est.law.coef(k)
    if isinstance(est, KalmanFilter):
        return "kalman", est.transition
    if isinstance(est, NeuralEstimator):
        H = est.feature_config.horizon
        extra = np.arange(H + 1, max(int(k[-1]), H) + 1)
        return "neural", (H, est.prior.basis(extra), float(est.prior.basis(np.array(H))))
    raise TypeError(f"combined: no shadow law for candidate {type(est).__name__}")


def shadow_tables(laws: list, K: int, P: np.ndarray, V: np.ndarray, slope: np.ndarray, kx: list,
            fc: np.ndarray | None, far_w: np.ndarray | None) -> np.ndarray:
    """(n, J, K, 6): each candidate's lost-tick output k = 1..K ticks after each of n anchors.

    P, V, slope: (n, 6) anchor position, velocity and linear slope; kx[j]: (n, order, 6) Kalman posterior of
    candidate j (else None); fc: (n, H, 6) the neural forecasts from the anchors; far_w: the neural
    candidate's share of its step-H correction at k = H+1..K (``NeuralEstimator.beyond_weight``; None:
    none)."""
    out = np.empty((len(P), len(laws), K, N_TARGETS))
    for j, (kind, c) in enumerate(laws):
        if kind == "hold":
            out[:, j] = P[:, None]
        elif kind == "linear":
            out[:, j] = linear_table(P, slope, c)
        elif kind == "velocity":
            out[:, j] = drift(P, V, c)
        elif kind == "kalman":
            out[:, j] = kalman_ahead(c, kx[j], K)
        else:
            H, extra, b_H = c
            out[:, j, :min(H, K)] = fc[:, :K]
            if K > H:
                tail = drift(P, V, extra[:K - H])
                if far_w is not None:  # the correction of step H, carried on as the neural estimator does
                    tail += far_w[None, :K - H, None] * (fc[:, H - 1] - (P + b_H * V))[:, None]
                out[:, j, H:] = tail
    return out


def kalman_run(est: KalmanFilter, stream: ReceivedStream, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filter's estimates (T, 6) and its posterior states (len(at), order, 6) at ticks ``at``."""
    est.reset()
    frames, rec = stream.trial.frames, stream.received
    out = np.empty((len(stream), N_TARGETS))
    states = np.zeros((len(at), est.order, N_TARGETS))
    want = np.zeros(len(stream), dtype=bool)
    want[at] = True
    n = 0
    for t in range(len(stream)):
        out[t] = est.step(frames[t] if rec[t] else None)  # an unguarded candidate: the filter's output
        if want[t]:
            states[n] = est.posterior
            n += 1
    return out, states


def stream_pieces(cands: list[Estimator], laws: list, bins: list[tuple[int, int]], K: int, m: int,
                  far_weight: np.ndarray | None, stream: ReceivedStream) -> dict[str, np.ndarray]:
    """What ``combined``'s weights do not change, for a whole stream: each candidate's estimate at the lost
    ticks, and every shadow error sample (tick, bin, squared error per candidate) from the anchors at every
    m-th received tick, k = 1..K."""
    frames, rec = stream.trial.frames, stream.received
    T = len(stream)
    P, V = frames[:, SCHEMA.psm_position], frames[:, SCHEMA.psm_velocity]
    last = last_received_index(rec)
    lost = np.flatnonzero((~rec) & (last >= 0))
    S = np.flatnonzero(rec & (np.arange(T) % m == 0))  # shadow anchors
    outs = np.empty((len(lost), len(cands), N_TARGETS))
    kx: list = []
    fc = None
    for j, c in enumerate(cands):
        if isinstance(c, KalmanFilter):
            est, states = kalman_run(c, stream, S)
            kx.append(states)
        else:
            est = c.estimate(stream)
            kx.append(None)
        if isinstance(c, NeuralEstimator):
            fc = c.forecasts_at(stream, S)
        outs[:, j] = est[lost]
    rx = np.flatnonzero(rec)
    prev_of = np.full(T, -1)
    prev_of[rx[1:]] = rx[:-1]
    prev = prev_of[S]
    slope = np.zeros((len(S), N_TARGETS))
    has = prev >= 0
    slope[has] = (P[S[has]] - P[prev[has]]) / (S[has] - prev[has])[:, None]
    tab = shadow_tables(laws, K, P[S], V[S], slope, kx, fc, far_weight)
    # shadow samples: anchor i scored at every received t = S[i] + k, k = 1..K
    i, k = np.nonzero(np.ones((len(S), K), bool))
    t, k = S[i] + k + 1, k + 1
    ok = t < T
    i, k, t = i[ok], k[ok], t[ok]
    ok = rec[t]
    i, k, t = i[ok], k[ok], t[ok]
    tab = tab[i, :, k - 1]  # (n, J, 6): the shadow forecasts scored at t
    e2 = ((tab - P[t][:, None]) ** 2).sum(axis=-1)  # (n, J)
    bin_of = hedge_bin_of(bins, K)
    k_lost = lost - last[lost]
    return {"lost": lost, "bin_lost": bin_of[np.minimum(k_lost, K)], "far": k_lost > K, "outs": outs,
            "truth": P[lost], "t": t,
            "k": k, "bin": bin_of[k], "e2": e2, "tab": tab, "T": np.array(T), "P": P, "rec": rec}
