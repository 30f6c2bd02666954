"""Which variant of ``combined`` could reach ≤ 1.00x the best classical at 100 and 250 Hz? Scored on the
validation user C only (trace seeds 100-102; the weights are fitted on C's fit streams, seed 0, as
``evaluate`` does), never on the test users: combined / best classical per condition, c1..c6 then @time.

Variants (patched in here, not shipped): ``union`` (the combination's bins are the union of the bins in
seconds and the JIGSAWS bins in ticks: k = 1..5 ticks alone at any rate), ``outage`` (shadow anchors also at
every last packet before a loss, at most one per m ticks: the real outages' context), ``real`` (the starting
losses from C's real lost ticks where a bin has >= 50), ``context`` (every bin twice: anchors with and
without a loss in the second before them; the batched path only), ``eta-per-tick`` (η per tick, not per
1/30 s); ``main`` (everything in ticks) is this script's ``seconds`` run with ``PYTHONPATH`` on main's tree.

Usage: ``PYTHONPATH=src python experiments/rates/variants.py --rates 100,250 --variants seconds,union``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import CLASSICAL, PACKET_CONDITIONS, in_time, trials_at  # noqa: E402

from tipcast.benchmark.evaluate import fit_estimator  # noqa: E402
from tipcast.estimators import combined as cmod  # noqa: E402
from tipcast.estimators import hedge, shadow_laws  # noqa: E402
from tipcast.estimators.combined import CombinedEstimator  # noqa: E402
from tipcast.kinematics import split_by_user  # noqa: E402
from tipcast.network.stream import frames_since_received  # noqa: E402
from tipcast.protocol.streams import fit_streams, make_streams  # noqa: E402

ORIGINAL = {"bins": hedge.combination_bins, "pieces": shadow_laws.stream_pieces, "fit": hedge.fit_hedge,
            "etas": cmod.ETA_GRID}


def union_bins(horizon: int, k_max: int, rate_hz: float = 30.0) -> list[tuple[int, int]]:
    from tipcast.protocol.metrics import gap_bins
    los = {lo for _, lo, _ in gap_bins(rate_hz) + gap_bins(30.0) if lo <= k_max}
    if horizon < k_max:
        los.add(horizon + 1)
    los = sorted(los)
    return [(lo, (los[i + 1] - 1) if i + 1 < len(los) else k_max) for i, lo in enumerate(los)]


def outage_pieces(cands, laws, bins, K, m, far_weight, stream):  # noqa: ANN001, ANN201
    """``stream_pieces`` with anchors at every m-th received tick and at the last packet before a loss."""
    rec = stream.received
    T = len(rec)
    nxt_lost = np.zeros(T, bool)
    nxt_lost[:-1] = ~rec[1:]
    reg = rec & (np.arange(T) % m == 0)
    anchors, last = [], -(10**9)
    for s in np.flatnonzero(reg | (rec & nxt_lost)):
        if reg[s] or s - last >= m:
            anchors.append(s)
            last = s if not reg[s] else last
    mask = np.zeros(T, bool)
    mask[anchors] = True
    real_flatnonzero = np.flatnonzero

    def flatnonzero(a):  # noqa: ANN001, ANN202  # the one call that picks the anchors
        return real_flatnonzero(mask) if a.dtype == bool and a.shape == (T,) and np.array_equal(
            a, rec & (np.arange(T) % m == 0)) else real_flatnonzero(a)
    shadow_laws.np.flatnonzero = flatnonzero
    try:
        return ORIGINAL["pieces"](cands, laws, bins, K, m, far_weight, stream)
    finally:
        shadow_laws.np.flatnonzero = real_flatnonzero


CONTEXT_ON_UNION = [False]


def context_bins(horizon: int, k_max: int, rate_hz: float = 30.0) -> list[tuple[int, int]]:
    """Every bin twice: the second copy is for anchors with a loss in the second before them."""
    bins = (union_bins if CONTEXT_ON_UNION[0] else ORIGINAL["bins"])(horizon, k_max, rate_hz)
    return bins + bins


def context_pieces(cands, laws, bins, K, m, far_weight, stream):  # noqa: ANN001, ANN201
    """``stream_pieces`` with each sample's bin moved to the first copy when its anchor had no loss in the
    second before it (``context_bins``)."""
    p = ORIGINAL["pieces"](cands, laws, bins, K, m, far_weight, stream)
    rec = stream.received
    window = max(1, round(stream.trial.rate_hz))  # 1 s of ticks
    lost_before = np.convolve((~rec).astype(float), np.ones(window))[:len(rec)] > 0  # a loss in (t-1s, t]
    nb = len(bins) // 2
    anchor = p["t"] - p["k"]
    p["bin"] = np.where(lost_before[anchor], p["bin"], p["bin"] - nb)
    last = np.maximum.accumulate(np.where(rec, np.arange(len(rec)), -1))
    p["bin_lost"] = np.where(lost_before[last[p["lost"]]], p["bin_lost"], p["bin_lost"] - nb)
    return p


def real_init_fit(pieces, e2, scale2, etas, gammas, prior_ticks=None):  # noqa: ANN001, ANN201
    """``fit_hedge``, then the starting losses from the weight streams' real lost ticks (bins with >= 50)
    and η, γ chosen again from that start."""
    nb, J = len(scale2), pieces[0]["e2"].shape[1]
    sums, cnt = np.zeros((nb, J)), np.zeros(nb)
    for p in pieces:
        if len(p["lost"]):
            b = p["bin_lost"]
            err = ((p["outs"] - p["truth"][:, None]) ** 2).sum(-1)
            np.add.at(sums, b, np.minimum(1.0, err / scale2[b][:, None]))
            np.add.at(cnt, b, 1.0)
    init = np.array([np.minimum(1.0, x / scale2[b]).mean(axis=0) if len(x) else np.zeros(J)
                     for b, x in enumerate(e2)])
    use = cnt >= 50
    init[use] = sums[use] / cnt[use, None]
    etas_a = np.array(etas)
    sse = np.zeros((len(gammas), len(etas_a), nb))
    for gi, g in enumerate(gammas):
        for p in pieces:
            before = hedge.discounted_losses(p, scale2, init, np.full(nb, g))[p["t"] - 1, p["bin"]]
            for ei, eta in enumerate(etas_a):
                mix = np.einsum("nj,njd->nd", hedge.softmax(-eta * before), p["tab"])
                np.add.at(sse[gi, ei], p["bin"], ((mix - p["P"][p["t"]]) ** 2).sum(axis=1))
    gi, ei = np.unravel_index(sse.reshape(-1, nb).argmin(axis=0), sse.shape[:2])
    return {"init_state_": init, "eta_": etas_a[ei], "discount_": np.array(gammas)[gi], "tuning_": {}}


def patch(variant: str, rate: float = 30.0) -> None:
    parts = set(variant.split("+"))
    # "eta-per-tick": the grid's η per tick at the stream's rate (commit cff0bc5), not per 1/30 s
    cmod.ETA_GRID = tuple(e * rate / 30.0 for e in ORIGINAL["etas"]) if "eta-per-tick" in parts \
        else ORIGINAL["etas"]
    hedge.combination_bins = union_bins if "union" in parts else ORIGINAL["bins"]
    cmod.stream_pieces = outage_pieces if "outage" in parts else ORIGINAL["pieces"]
    if "context" in parts:
        CONTEXT_ON_UNION[0] = "union" in parts
        hedge.combination_bins, cmod.stream_pieces = context_bins, context_pieces
    hedge.fit_hedge = real_init_fit if "real" in parts else ORIGINAL["fit"]


def lost_rmse(streams: list, outs: list[dict], name: str) -> float:
    err = np.concatenate([(o[name] - s.truth)[frames_since_received(s.received) >= 1]
                          for s, o in zip(streams, outs, strict=True)])
    return float(np.sqrt((err**2).mean()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rates", default="100,250")
    ap.add_argument("--variants", default="seconds,union,outage,real,union+outage")
    args = ap.parse_args()
    with threadpool_limits(1):
        for rate in (float(r) for r in args.rates.split(",")):
            trials, grid_rate = trials_at(rate, 1, (450, 600))
            split = split_by_user(trials)
            fit = fit_streams(split.train)
            conds = list(PACKET_CONDITIONS) + [in_time(c, grid_rate) for c in PACKET_CONDITIONS]
            val = [make_streams(split.val, c, range(100, 103)) for c in conds]
            for variant in args.variants.split(","):
                patch(variant, grid_rate)
                ce = fit_estimator(CombinedEstimator(classical=CLASSICAL), fit, split)
                ratios = []
                for streams in val:
                    outs = [ce.estimate_all(s) for s in streams]
                    best = min(lost_rmse(streams, outs, n) for n in CLASSICAL)
                    ratios.append(lost_rmse(streams, outs, "combined") / best)
                print(f"| {rate:g} Hz | {variant} | {max(ratios):.3f} | {np.mean(ratios):.3f} | "
                      + " ".join(f"{x:.3f}" for x in ratios) + " |", flush=True)
            patch("seconds")


if __name__ == "__main__":
    main()
