"""The exponentially weighted (Hedge) arithmetic of ``tipcast.estimators.combined``, batched over a stream.

Kept apart from the estimator so that it reads as the maths it is: per horizon bin, the discounted mean loss
of each candidate's shadow forecasts, and the softmax of −η · loss as the weights of the lost ticks. The step
loop in ``CombinedEstimator`` is the reference; these give the same numbers for a whole stream at once
(tested).
"""

from __future__ import annotations

import numpy as np

from tipcast.estimators.base import N_TARGETS


def bin_of(bins: list[tuple[int, int]], K: int) -> np.ndarray:
    """(K+1,) bin index of k = 0..K (k > K uses the last bin; k = 0 is never scored)."""
    out = np.zeros(K + 1, dtype=int)
    for b, (lo, hi) in enumerate(bins):
        out[lo:hi + 1] = b
    return out


def softmax(z: np.ndarray) -> np.ndarray:
    w = np.exp(z - z.max(axis=-1, keepdims=True))
    return w / w.sum(axis=-1, keepdims=True)


def discounted_losses(p: dict, scale2: np.ndarray, init: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(T, n_bins, J): the discounted losses L after each tick (the step loop's recursion, batched by
    tick: the per-tick means are vectorised, the recursion is a loop over the scored ticks)."""
    T, nb, J = int(p["T"]), *init.shape
    loss = np.minimum(1.0, p["e2"] / scale2[p["bin"]][:, None])
    sums = np.zeros((T, nb, J))
    np.add.at(sums, (p["t"], p["bin"]), loss)
    cnt = np.zeros((T, nb))
    np.add.at(cnt, (p["t"], p["bin"]), 1.0)
    L = np.empty((T, nb, J))
    cur = init / (1.0 - g)[:, None]
    scored = cnt.any(axis=1)
    for t in range(T):
        if scored[t]:
            has = cnt[t] > 0
            cur = cur.copy()
            cur[has] = g[has, None] * cur[has] + sums[t, has] / cnt[t, has, None]
        L[t] = cur
    return L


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
    z = -eta[b, None] * L[p["lost"], b]  # lost ticks add no shadow: L is the last received's
    w = np.exp(z - z.max(axis=1, keepdims=True))
    far = p["far"]
    w[far] = np.where(bounded, w[far], 0.0) + 1e-300 * bounded
    w /= w.sum(axis=1, keepdims=True)
    return np.einsum("nj,njd->nd", w, p["outs"])
