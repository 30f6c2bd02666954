"""Do the shadow errors rank the candidates as the real outages do? Clean and holey anchors (issue 12, b1).

``combined`` weights its candidates per k-bin by their shadow errors: forecasts from *every* received anchor,
scored when the packet k ticks later arrives. A real outage starts at the last packet before it; on a burst
condition that packet often follows other losses (the network was already in its bad state), so the window
the neural model reads has holes, while most shadow anchors sit in clean stretches. Damped velocity reads the
anchor's own packet alone. If holes hurt the neural model more, the shadows favour it over damped velocity
more than the real outages warrant, which is where a learned estimator can end up worse than the classical one
(Needle_Passing b1).

This measures it on validation user C only (traces 100-104): per k-bin, the neural model's mean squared error
over damped velocity's, on the real lost ticks and on the shadow samples, each split by whether the anchor's
``--window`` ticks before it had a loss ("holey") or not ("clean").

    PYTHONPATH=src python benchmarks/combined_holey_anchors.py --data ../shared/data/jigsaws \
        --checkpoint runs/kt_s0 --task Needle_Passing --conditions b1,b2
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, last_received_index
from tipcast.protocol.metrics import GAP_BINS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import k_bin

K = 30  # shadows scored up to this k (the protocol's bins up to 21-30)


def holey(received: np.ndarray, window: int) -> np.ndarray:
    """(T,) whether any of the ``window`` ticks before each tick was lost."""
    c = np.concatenate([[0], np.cumsum(~received)])  # c[i]: losses among ticks 0..i-1
    t = np.arange(len(received))
    return c[t] - c[np.maximum(t - window, 0)] > 0


def samples(est, stream: ReceivedStream, window: int) -> dict[str, np.ndarray]:
    """(k, holey, squared error) of the real lost ticks and of the shadow samples."""
    rec, P = stream.received, stream.trial.frames[:, SCHEMA.psm_position]
    T = len(stream)
    last = last_received_index(rec)
    hole = holey(rec, window)
    est_all = est.estimate(stream)
    lost = np.flatnonzero(~rec & (last >= 0))
    real = (lost - last[lost], hole[last[lost]], ((est_all[lost] - P[lost]) ** 2).sum(axis=1))
    tab = est.lost_tables(stream, K)  # (T, K, 6), NaN at ticks without an admitted packet
    s, k = np.nonzero(rec[:, None] & np.ones((1, K), bool))
    t = s + k + 1
    ok = t < T
    s, k, t = s[ok], k[ok] + 1, t[ok]
    ok = rec[t] & np.isfinite(tab[s, k - 1, 0])
    s, k, t = s[ok], k[ok], t[ok]
    shadow = (k, hole[s], ((tab[s, k - 1] - P[t]) ** 2).sum(axis=1))
    return {"real": real, "shadow": shadow}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--task", default="Needle_Passing")
    ap.add_argument("--conditions", default="b1,b2")
    ap.add_argument("--window", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(1)
    split = split_by_user(load_task(a.data, a.task))
    train = fit_streams(split.train)
    cands = {"neural": NeuralEstimator.from_checkpoint(a.checkpoint).fit(train),
             "dv": DampedVelocity().fit(train)}
    print(f"{a.task} user C, traces 100-104; neural = {a.checkpoint}; anchor holey = a loss in the "
          f"{a.window} ticks before it; neural MSE / damped-velocity MSE per k-bin (n = real samples)")
    for cond in a.conditions.split(","):
        streams = make_streams(split.val, cond, range(100, 105))
        got = {n: [samples(e, s, a.window) for s in streams] for n, e in cands.items()}
        print(f"\n{cond}\n| k-bin | real clean | real holey | shadow clean | shadow holey "
              "| n real clean / holey |")
        print("|---|---|---|---|---|---|")
        for b, (label, _, _) in enumerate(GAP_BINS):
            row, ns = [], []
            for kind in ("real", "shadow"):
                for h in (False, True):
                    mse = {}
                    for n in cands:
                        k, hh, e2 = (np.concatenate(x) for x in zip(*(g[kind] for g in got[n]), strict=True))
                        sel = (k_bin(k) == b) & (hh == h)
                        mse[n] = e2[sel].mean() if sel.any() else np.nan
                        if kind == "real" and n == "dv":
                            ns.append(int(sel.sum()))
                    row.append(mse["neural"] / mse["dv"])
            print(f"| {label} | " + " | ".join(f"{r:.3f}" for r in row) + f" | {ns[0]} / {ns[1]} |")


if __name__ == "__main__":
    main()
