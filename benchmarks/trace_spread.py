"""How much the protocol's K = 5 pooled lost-step RMSE moves with the choice of trace seeds.

Scores hold-last, velocity and damped-velocity (fitted as ``tipcast evaluate`` fits them) on the knot-tying
test users under seed groups 0-4 (the protocol's), 5-9, 10-14 and 15-19, and prints one row per
(estimator, condition). Usage: ``python benchmarks/trace_spread.py [JIGSAWS_ROOT]``.
"""

from __future__ import annotations

import sys

from tipcast.estimators import make_estimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.protocol.metrics import compute_metrics
from tipcast.protocol.streams import FIT_CONDITIONS, FIT_SEED, make_streams, training_stats

root = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/jigsaws"
split = split_by_user(load_task(root, "Knot_Tying"))
train = [s for c in FIT_CONDITIONS for s in make_streams(split.train, c, [FIT_SEED])]
mean, std = training_stats(split.train)
ests = {n: make_estimator(n).fit(train) for n in ("hold-last", "velocity", "damped-velocity")}
groups = [range(g, g + 5) for g in (0, 5, 10, 15)]
print("| estimator | condition | seeds 0-4 | 5-9 | 10-14 | 15-19 |")
print("|---|---|---|---|---|---|")
for cond in CONDITIONS:
    by_group = [make_streams(split.test, cond, g) for g in groups]
    for name, est in ests.items():
        vals = []
        for streams in by_group:
            m = compute_metrics([s.truth for s in streams], [est.estimate(s) for s in streams],
                                [s.received for s in streams], mean, std)
            vals.append(f"{m['rmse_lost_mm']:.2f}")
        print(f"| {name} | {cond} | " + " | ".join(vals) + " |", flush=True)
