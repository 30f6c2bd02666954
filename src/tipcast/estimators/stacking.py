"""The stacking rule of ``tipcast.estimators.combined``: per bin of k, least-squares weights on the shadows.

Hedge puts a convex weight on each candidate by how small its shadow errors are. Measured on validation
user C (``experiments/combined_variants``), the error that matters is the *mixture's*: at k = 3..5 the
network's correction over damped velocity is too large by a third to a half on both tasks (the
least-squares weight on it is 0.5-0.7), at k = 8..20 on Knot_Tying too small (1.1-1.6), and the shadows
show the same weights as the real outages. Hedge's weights follow which candidate is better, not by how
much to shrink the correction, so it stays within ±2 % of the bare model. The least-squares weight is the
forecast combination of Granger & Ramanathan (1984), here per bin and recursive with a forgetting factor:

    ĉ = c_ref + Σ_j w_j · (c_j − c_ref),     w_b = argmin Σ_s γ^age(s) ‖p_s − ĉ_s‖²  over bin b's shadows s

(c_ref: the last candidate whose output levels off, damped velocity by default; the weights sum to one). Its
state per bin is the discounted sums G = Σ u uᵀ and g = Σ u·r of the shadow samples (u_j = c_j − c_ref,
r = p − c_ref, summed over the 6 coordinates), w = G⁻¹ g: O(J²) per tick, the same recursion as Hedge's
losses. Each w_j is clipped to ``W_CLIP`` = [0, 2] (a fixed guard, not tuned: never reverse a candidate's
correction, never more than double it), so a bin with a degenerate G cannot blow up. Past k_max the
candidates that run away get weight 0 (their share goes to c_ref, which levels off).

Written by hand: a recursive least squares of one or two weights per bin is a few lines of numpy, and the
libraries that do online regression (river, scikit-learn's ``partial_fit``) neither discount per bin nor
give the same floats batched and tick by tick.
"""

from __future__ import annotations

import numpy as np

from tipcast.estimators.hedge import discounted_means

#: each candidate's weight relative to the reference: never reversed, never more than doubled
W_CLIP = (0.0, 2.0)


def reference_index(bounded: np.ndarray) -> int:
    """The reference candidate: the last one whose output levels off (``bounded``)."""
    return int(np.flatnonzero(bounded)[-1])


def state_size(J: int) -> int:
    """D = m² + m, m = J − 1: the flattened G (m × m) and g (m)."""
    return (J - 1) ** 2 + (J - 1)


def stack_values(tab: np.ndarray, truth: np.ndarray, ref: int) -> np.ndarray:
    """(n, D) each shadow sample's u uᵀ and u·r (flattened), from its (n, J, 6) candidate forecasts and
    (n, 6) truth."""
    others = [j for j in range(tab.shape[1]) if j != ref]
    u = tab[:, others] - tab[:, ref:ref + 1]  # (n, m, 6)
    r = truth - tab[:, ref]  # (n, 6)
    uu = np.einsum("nid,njd->nij", u, u).reshape(len(tab), -1)
    return np.concatenate([uu, np.einsum("nid,nd->ni", u, r)], axis=1)


def stack_weights(S: np.ndarray, J: int, ref: int, bounded: np.ndarray, far: np.ndarray) -> np.ndarray:
    """(n, J) the weights from (n, D) states; rows ``far`` (k > k_max): the unbounded candidates' weights
    go to the reference."""
    m = J - 1
    G, g = S[:, :m * m].reshape(-1, m, m), S[:, m * m:]
    if m == 1:  # the default (the network and damped velocity): one division
        G1 = G[:, 0, 0]
        wo = np.where(G1 > 0, g[:, 0] / np.where(G1 > 0, G1, 1.0), 0.0)[:, None]
    else:
        ridge = 1e-9 * np.trace(G, axis1=1, axis2=2) + 1e-30
        wo = np.linalg.solve(G + ridge[:, None, None] * np.eye(m), g[..., None])[..., 0]
    wo = np.clip(wo, *W_CLIP)
    others = np.array([j for j in range(J) if j != ref], dtype=int)
    wo = np.where(far[:, None] & ~bounded[others][None, :], 0.0, wo)
    w = np.zeros((len(S), J))
    w[:, others] = wo
    w[:, ref] = 1.0 - wo.sum(axis=1)
    return w


def fit_stack(pieces: list[dict], nb: int, J: int, ref: int, bounded: np.ndarray, gammas: tuple,
              prior_ticks: float | None = None) -> dict:
    """The starting sums (the weight streams' mean per bin) and γ per bin: the grid's pick by the squared
    error the rule would have had on the weight streams' shadow samples (one γ: that one), the sums
    counting for ``prior_ticks`` scored ticks (None: the steady state)."""
    vals = [stack_values(p["tab"], p["P"][p["t"]], ref) for p in pieces]
    bins = np.concatenate([p["bin"] for p in pieces])
    init = np.zeros((nb, state_size(J)))
    np.add.at(init, bins, np.concatenate(vals))
    cnt = np.bincount(bins, minlength=nb)
    init[cnt > 0] /= cnt[cnt > 0, None]
    sse = np.zeros((len(gammas), nb))
    for gi, g in enumerate(gammas):
        for p, v in zip(pieces, vals, strict=True):
            start = init if prior_ticks is None else init * prior_ticks * (1.0 - g)
            before = discounted_means(p, v, start, np.full(nb, g))[p["t"] - 1, p["bin"]]
            w = stack_weights(before, J, ref, bounded, np.zeros(len(before), bool))
            mix = np.einsum("nj,njd->nd", w, p["tab"])
            np.add.at(sse[gi], p["bin"], ((mix - p["P"][p["t"]]) ** 2).sum(axis=1))
    return {"init_state_": init, "eta_": np.full(nb, np.nan), "discount_": np.array(gammas)[sse.argmin(0)],
            "tuning_": {"discount": list(gammas), "shadow_sse": sse.tolist()}}
