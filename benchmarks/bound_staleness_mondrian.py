"""A Mondrian split of the bound by σ's age, beside k: what it would buy on user C (issue 11, selection only).

``bound_sigma_staleness.py`` shows the static bound missing 4-5 % of the scores with a fresh σ and 6-14 % with
a stale one. This fits the split and compares it with the shipped pooling, on validation user C only:
calibration on traces 100-102 of all nine conditions, scoring on 103-112; damped velocity; the static bound
(γ = 0, so the calibration alone is compared). Classes of σ's age at the anchor (ticks since its last update):
``--edges`` (default 0-9, 10+); a (bin, class) cell with too few calibration scores keeps the pooled
quantile. Printed per condition: coverage of the lost steps (both arms) overall and per class, and the mean
radius over the pooled bound's.

    PYTHONPATH=src python benchmarks/bound_staleness_mondrian.py --data ../shared/data/jigsaws
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.network.stream import ReceivedStream, frames_since_received, last_received_index
from tipcast.protocol.metrics import GAP_BINS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound, conformal_quantile, k_bin
from tipcast.safety.calibration import calibrate_bound
from tipcast.safety.conformal import calibration_scores
from tipcast.safety.shadow import sigma_age

CAL_TRACES = (100, 101, 102)  # user C's calibration traces (scored: 103-112)


def scores(b: ConformalBound, est: DampedVelocity, streams: list[ReceivedStream], edges: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per (lost tick, arm): the normalised score, its scale (radius / quantile), k-bin and age class."""
    k, err, sig, _ = calibration_scores(b, streams, est)
    arm = np.tile([0, 1], len(k) // 2)
    sig = np.where(np.isnan(sig), b.sigma_default[arm], sig)
    bins = k_bin(k)
    scale = np.maximum(sig, 1e-9) ** b.power[bins] * b.k_factor(k)
    age = []
    for s in streams:  # calibration_scores' order: each stream's lost ticks, both arms
        rec = est.admitted(s)
        lost = frames_since_received(rec) >= 1  # calibration_scores' own definition of its lost ticks
        age.append(np.repeat(sigma_age(rec)[last_received_index(rec)[lost]], 2))
    cls = np.searchsorted(edges, np.concatenate(age), side="right") - 1
    return err / scale, scale, bins, cls


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--edges", default="0,10", help="lower edges of σ's age classes (ticks)")
    ap.add_argument("--min-scores", type=int, default=200, help="fewer in a cell: the pooled quantile")
    a = ap.parse_args()
    torch.set_num_threads(1)
    edges = np.array([int(x) for x in a.edges.split(",")])
    split = split_by_user(load_task(a.data, a.task))
    est = DampedVelocity().fit(fit_streams(split.train))
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, CAL_TRACES)]
    b = calibrate_bound(est, split, seeds=CAL_TRACES)
    sc, _, bins, cls = scores(b, est, cal, edges)
    nb, nc = len(GAP_BINS), len(edges)
    q = np.repeat(b.quantiles[:, None], nc, axis=1)  # (bins, classes), pooled where a cell is thin
    for i in range(nb):
        for c in range(nc):
            x = sc[(bins == i) & (cls == c)]
            if len(x) >= a.min_scores:
                q[i, c] = conformal_quantile(x, b.alpha)
    names = [f"{lo}-{hi - 1}" for lo, hi in zip(edges[:-1], edges[1:], strict=True)] + [f"{edges[-1]}+"]
    print(f"{a.task} user C: calibrated on traces 100-102, scored on 103-112, damped velocity, γ = 0; "
          f"σ's age classes {names}")
    print("quantile per bin and class / pooled:")
    for i, (label, _, _) in enumerate(GAP_BINS):
        print(f"  {label:>6}: " + " ".join(f"{q[i, c] / b.quantiles[i]:.3f}" for c in range(nc)))
    head = " | ".join(f"cov {n} pooled / split" for n in names)
    print(f"\n| condition | coverage pooled / split | {head} | radius split / pooled |")
    print("|---|---|" + "---|" * nc + "---|")
    for cond in CONDITIONS:
        x, scale, bb, cc = scores(b, est, make_streams(split.val, cond, range(103, 113)), edges)
        pooled_q, split_q = b.quantiles[bb], q[bb, cc]
        row = [f"{100 * np.mean(x <= pooled_q):.1f} / {100 * np.mean(x <= split_q):.1f}"]
        for c in range(nc):
            m = cc == c
            row.append(f"{100 * np.mean(x[m] <= pooled_q[m]):.1f} / {100 * np.mean(x[m] <= split_q[m]):.1f}"
                       f" ({m.sum()})" if m.any() else "–")
        ratio = (split_q * scale).mean() / (pooled_q * scale).mean()
        print(f"| {cond} | " + " | ".join(row) + f" | {ratio:.3f} |", flush=True)


if __name__ == "__main__":
    main()
