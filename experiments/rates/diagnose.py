"""Why does ``combined`` pick the wrong candidate? On the validation user C (trace seeds 100-102), one rate
and condition: each candidate's RMS shadow error (mm) in the combination's first bins (all, after the first
0.05 s of a stream, median), its real lost-step RMSE by k, and the weights in force (first stream's mean).

Usage: ``PYTHONPATH=src python experiments/rates/diagnose.py 250 c1@time [--union]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import CLASSICAL, in_time, trials_at  # noqa: E402
from variants import patch  # noqa: E402

from tipcast.benchmark.evaluate import fit_estimator  # noqa: E402
from tipcast.estimators.combined import CombinedEstimator  # noqa: E402
from tipcast.kinematics import split_by_user  # noqa: E402
from tipcast.network.stream import frames_since_received  # noqa: E402
from tipcast.protocol.streams import fit_streams, make_streams  # noqa: E402


def mm(x: np.ndarray) -> str:
    return " ".join(f"{1e3 * np.sqrt(v):.5f}" for v in x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rate", type=float)
    ap.add_argument("condition")
    ap.add_argument("--union", action="store_true", help="k = 1..5 ticks in bins of their own")
    ap.add_argument("--bins", type=int, default=2)
    args = ap.parse_args()
    with threadpool_limits(1):
        trials, gr = trials_at(args.rate, 1, (450, 600))
        split = split_by_user(trials)
        patch("union" if args.union else "seconds", gr)
        ce = fit_estimator(CombinedEstimator(classical=CLASSICAL), fit_streams(split.train), split)
        c = args.condition
        streams = make_streams(split.val, in_time(c[:-5], gr) if c.endswith("@time") else c, range(100, 103))
        pieces = [ce._pieces(ce.__dict__, s) for s in streams]
        e2 = np.concatenate([p["e2"] for p in pieces])
        b = np.concatenate([p["bin"] for p in pieces])
        late = np.concatenate([p["t"] for p in pieces]) > 0.05 * gr
        print("candidates:", ", ".join(ce.names_))
        for i in range(args.bins):
            m = b == i
            print(f"shadows k in {ce.bins_[i]}: all {mm(e2[m].mean(0))} | after 0.05 s "
                  f"{mm(e2[m & late].mean(0))} | median {mm(np.median(e2[m], 0))}")
        real, ks = [], []
        for s in streams:
            out, k = ce.estimate_all(s), frames_since_received(s.received)
            real.append(np.stack([((out[n] - s.truth) ** 2).sum(1)[k >= 1] for n in ce.names_], 1))
            ks.append(k[k >= 1])
        r2, rk = np.concatenate(real), np.concatenate(ks)
        for k in range(1, 5):
            if (rk == k).any():
                print(f"real lost k = {k} ({(rk == k).sum()} ticks): {mm(r2[rk == k].mean(0))}")
        w = ce.weights(streams[0])
        for i in range(args.bins):
            print(f"weights in bin {ce.bins_[i]}: {np.round(w[:, i].mean(0), 3)}")


if __name__ == "__main__":
    main()
