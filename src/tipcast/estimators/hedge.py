"""The exponentially weighted (Hedge) arithmetic of ``tipcast.estimators.combined``, batched over a stream.

Kept apart from the estimator so that it reads as the maths it is: per horizon bin, the discounted mean loss
of each candidate's shadow forecasts, and the softmax of −η · loss as the weights of the lost ticks. The step
loop in ``CombinedEstimator`` is the reference; these give the same numbers for a whole stream at once
(tested).
"""

from __future__ import annotations

import numpy as np

from tipcast.estimators.base import N_TARGETS
from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.protocol.metrics import gap_bins


def combination_bins(horizon: int, k_max: int, rate_hz: float = FRAME_RATE_HZ) -> list[tuple[int, int]]:
    """(lo, hi) bins of k: the protocol's gap bins at ``rate_hz`` up to k_max, split after ``horizon``; the
    last bin is open-ended for estimation (its shadow errors come from k <= k_max)."""
    split = {horizon + 1} if horizon < k_max else set()
    los = sorted({lo for _, lo, _ in gap_bins(rate_hz) if lo <= k_max} | split)
    return [(lo, (los[i + 1] - 1) if i + 1 < len(los) else k_max) for i, lo in enumerate(los)]


def bin_of(bins: list[tuple[int, int]], K: int) -> np.ndarray:
    """(K+1,) bin index of k = 0..K (k > K uses the last bin; k = 0 is never scored)."""
    out = np.zeros(K + 1, dtype=int)
    for b, (lo, hi) in enumerate(bins):
        out[lo:hi + 1] = b
    return out


def softmax(z: np.ndarray) -> np.ndarray:
    w = np.exp(z - z.max(axis=-1, keepdims=True))
    return w / w.sum(axis=-1, keepdims=True)


def discounted_means(p: dict, values: np.ndarray, init: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(T, n_bins, D): the state after each tick, S_b ← γ_b · S_b + (the mean of ``values`` (n, D) over the
    tick's shadow samples in bin b) at every tick that scores bin b, from ``init`` / (1 − γ) (the step loop's
    recursion, batched by tick: the per-tick means are vectorised, the recursion is a loop over the scored
    ticks). Hedge's state is the candidates' losses; the stacking rule's its least-squares sums."""
    T, nb, D = int(p["T"]), *init.shape
    sums = np.zeros((T, nb, D))
    np.add.at(sums, (p["t"], p["bin"]), values)
    cnt = np.zeros((T, nb))
    np.add.at(cnt, (p["t"], p["bin"]), 1.0)
    S = np.empty((T, nb, D))
    cur = init / (1.0 - g)[:, None]
    scored = cnt.any(axis=1)
    for t in range(T):
        if scored[t]:
            has = cnt[t] > 0
            cur = cur.copy()
            cur[has] = g[has, None] * cur[has] + sums[t, has] / cnt[t, has, None]
        S[t] = cur
    return S


def clipped_losses(p: dict, scale2: np.ndarray) -> np.ndarray:
    """(n, J) Hedge's loss of each shadow sample: min(1, squared error / c_b²)."""
    return np.minimum(1.0, p["e2"] / scale2[p["bin"]][:, None])


def discounted_losses(p: dict, scale2: np.ndarray, init: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(T, n_bins, J): Hedge's discounted losses L after each tick (``discounted_means`` of its losses)."""
    return discounted_means(p, clipped_losses(p, scale2), init, g)


def hedge_weights(L: np.ndarray, eta: np.ndarray, bounded: np.ndarray, far: np.ndarray) -> np.ndarray:
    """(n, J) Hedge's weights from the (n, J) losses with (n,) η; rows ``far`` (k > k_max): the bounded
    candidates only."""
    z = -eta[:, None] * L
    w = np.exp(z - z.max(axis=1, keepdims=True))
    w[far] = np.where(bounded, w[far], 0.0) + 1e-300 * bounded
    return w / w.sum(axis=1, keepdims=True)


def combine_lost(p: dict, scale2: np.ndarray, init: np.ndarray, eta: np.ndarray, g: np.ndarray,
             bounded: np.ndarray, L: np.ndarray | None = None) -> np.ndarray:
    """The combined estimate at the lost ticks of one stream's pieces (past k_max: bounded candidates).
    ``L``: the ``discounted_losses`` of these pieces and ``g`` when already computed (a grid over η reuses
    them)."""
    if not len(p["lost"]):
        return np.zeros((0, N_TARGETS))
    if L is None:
        L = discounted_losses(p, scale2, init, g)
    b = p["bin_lost"]
    w = hedge_weights(L[p["lost"], b], eta[b], bounded, p["far"])  # lost ticks add no shadow: L is the last
    return np.einsum("nj,njd->nd", w, p["outs"])  # received tick's


def by_bin(pieces: list[dict], nb: int) -> list[np.ndarray]:
    """Per bin, the (n, J) squared shadow errors of all ``pieces`` (``shadow_laws.stream_pieces``)."""
    return [np.concatenate([p["e2"][p["bin"] == b] for p in pieces]) for b in range(nb)]


def start_losses(e2: list[np.ndarray], scale2: np.ndarray, J: int) -> np.ndarray:
    """(n_bins, J) the mean clipped loss per bin of the squared shadow errors ``e2`` (one (n, J) per bin)."""
    return np.array([np.minimum(1.0, x / scale2[b]).mean(axis=0) if len(x) else np.zeros(J)
                     for b, x in enumerate(e2)])


def fit_hedge(pieces: list[dict], e2: list[np.ndarray], scale2: np.ndarray, etas: tuple, gammas: tuple,
              prior_ticks: float | None = None, init: np.ndarray | None = None) -> dict:
    """Hedge's starting losses (``init``, by default the weight streams' own: ``start_losses`` of ``e2``,
    the bins' squared shadow errors) and, per bin, the (η, γ) whose combination has the smallest squared
    error on the weight streams' shadow samples (what it would have output at t had the packets since the
    anchor been lost) — every bin gets thousands of samples, even the ones past the horizon that c1..c6
    rarely reach. ``prior_ticks``: the starting losses count for that many scored ticks (None: the steady
    state)."""
    nb, J = len(scale2), pieces[0]["e2"].shape[1]
    if init is None:
        init = start_losses(e2, scale2, J)
    etas_a = np.array(etas)
    sse = np.zeros((len(gammas), len(etas_a), nb))
    for gi, g in enumerate(gammas):
        gv = np.full(nb, g)
        start = init if prior_ticks is None else init * prior_ticks * (1.0 - g)
        for p in pieces:
            L = discounted_losses(p, scale2, start, gv)
            before = L[p["t"] - 1, p["bin"]]  # (n, J): the state at tick t, before its own shadows
            for ei, eta in enumerate(etas_a):
                mix = np.einsum("nj,njd->nd", softmax(-eta * before), p["tab"])
                np.add.at(sse[gi, ei], p["bin"], ((mix - p["P"][p["t"]]) ** 2).sum(axis=1))
    gi, ei = np.unravel_index(sse.reshape(-1, nb).argmin(axis=0), sse.shape[:2])
    return {"init_state_": init, "eta_": etas_a[ei], "discount_": np.array(gammas)[gi],
            "tuning_": {"eta": etas_a.tolist(), "discount": list(gammas), "shadow_sse": sse.tolist()}}
