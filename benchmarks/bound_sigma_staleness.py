"""Does the bound miss more when its difficulty score σ is stale? (issue 11, a lead for a Mondrian split)

σ is an EWMA of the damped-velocity reference's 1-step shadow error, which only a pair of consecutive received
packets updates. After losses it is stale: it describes the motion of some ticks ago. The calibration pools
every anchor, fresh or stale, in one quantile per k-bin. This measures, on validation user C only
(calibration on traces 100-102, scoring on 103-112, damped velocity, the static bound: γ = 0), the share of
scores above the bin's quantile (nominally 5 %) by how many ticks before the anchor σ was last updated, for
the real lost ticks and for the shadows (every received anchor's forecast, scored when the packet k ticks
later arrives).

    PYTHONPATH=src python benchmarks/bound_sigma_staleness.py --data ../shared/data/jigsaws
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics import load_task, split_by_user
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, frames_since_received, last_received_index
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound, k_bin
from tipcast.safety.calibration import calibrate_bound
from tipcast.safety.offline import own_shadow_errors
from tipcast.safety.shadow import arm_norms, sigma_age

EDGES = (0, 1, 3, 10, 30)  # staleness classes (ticks since σ's last update, at the anchor): 0, 1-2, 3-9, ...
NAMES = ("0", "1-2", "3-9", "10-29", "30+")


CAL_TRACES = (100, 101, 102)  # user C's calibration traces (scored: 103-112)


def above_by_class(b: ConformalBound, est: DampedVelocity, s: ReceivedStream
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(classes, 2) counts (above the quantile, scored) of the real lost ticks and of the shadows."""
    H, q = b.reference.horizon, b.quantiles
    rec, T = s.received, len(s)
    e, tab = est.estimate(s), est.lost_tables(s, H)
    k = frames_since_received(rec)
    last = last_received_index(rec)
    _, ok, sig = b.reference.offline(s.trial.frames, rec)
    sig = np.where(np.isnan(sig), b.sigma_default, sig)
    cls = np.searchsorted(EDGES, sigma_age(rec), side="right") - 1
    real, shadow = np.zeros((len(EDGES), 2)), np.zeros((len(EDGES), 2))
    m = (k >= 1) & (last >= 0)
    kb = k_bin(np.maximum(k, 1))
    score = arm_norms(e - s.truth) / (sig ** b.power[kb][:, None] * np.maximum(k, 1)[:, None] ** b.k_power)
    above = score > q[kb][:, None]
    hb = k_bin(np.arange(1, H + 1))
    own = own_shadow_errors(tab, s.trial.frames[:, SCHEMA.psm_position], ok)
    src = np.maximum(np.arange(T)[:, None] - np.arange(1, H + 1)[None, :], 0)  # each shadow's anchor
    ssc = own / (sig[src] ** b.power[hb][None, :, None] * (np.arange(1, H + 1) ** b.k_power)[None, :, None])
    s_above = ssc > q[hb][None, :, None]
    for c in range(len(EDGES)):
        sel = m & (cls[np.maximum(last, 0)] == c)
        real[c] += (above[sel].sum(), above[sel].size)
        sel = ok & (cls[src] == c)
        shadow[c] += (s_above[sel].sum(), s_above[sel].size)
    return real, shadow


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--conditions", default="c3,c6,b1,b2,b3")
    a = ap.parse_args()
    torch.set_num_threads(1)
    split = split_by_user(load_task(a.data, a.task))
    est = DampedVelocity().fit(fit_streams(split.train))
    b = calibrate_bound(est, split, seeds=CAL_TRACES)
    print(f"{a.task} user C, traces 103-112, damped velocity, static bound: % of scores above the bin's "
          "quantile (nominal 5 %) by σ's staleness at the anchor (ticks); in brackets the scores (arms)")
    print("\n| condition | kind | " + " | ".join(NAMES) + " |\n|---|---|" + "---|" * len(NAMES))
    for cond in a.conditions.split(","):
        real, shadow = np.zeros((len(EDGES), 2)), np.zeros((len(EDGES), 2))
        for s in make_streams(split.val, cond, range(103, 113)):
            r, sh = above_by_class(b, est, s)
            real += r
            shadow += sh
        for kind, x in (("real", real), ("shadow", shadow)):
            cells = " | ".join(f"{100 * n / z:.1f} ({int(z)})" if z else "–" for n, z in x)
            print(f"| {cond} | {kind} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
