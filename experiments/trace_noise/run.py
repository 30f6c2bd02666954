"""How much the protocol's K = 5 pooled lost-step RMSE moves with the choice of trace seeds.

Scores hold-last, velocity and damped velocity (fitted as ``tipcast evaluate`` fits them) on the Knot_Tying
test users under trace-seed groups 0-4 (the protocol's), 5-9, 10-14 and 15-19, one row per (estimator,
condition). ``--tiny``: the built-in synthetic data, two conditions, two groups of one trace (seconds).

    python -m experiments trace_noise --data ../shared/data/jigsaws
    python -m experiments trace_noise --tiny
"""

from __future__ import annotations

import argparse

from tipcast.estimators import make_estimator
from tipcast.kinematics import Trial, load_task, split_by_user, synthetic_task
from tipcast.network import CONDITIONS
from tipcast.protocol.metrics import compute_metrics
from tipcast.protocol.streams import fit_streams, make_streams, training_stats

ESTIMATORS = ("hold-last", "velocity", "damped-velocity")


def tiny_trials(frames: int = 300) -> list[Trial]:
    """One short synthetic trial per user B..I: enough for every split, seconds to score."""
    return [Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:frames].copy())
            for t in synthetic_task(seed=0, n_users=8, trials_per_user=1)]


def spread(trials: list[Trial], conditions, groups) -> list[tuple[str, str, list[float]]]:
    """(estimator, condition, pooled lost-step RMSE mm per seed group)."""
    split = split_by_user(trials)
    mean, std = training_stats(split.train)
    train = fit_streams(split.train)
    ests = {n: make_estimator(n).fit(train) for n in ESTIMATORS}
    rows = []
    for cond in conditions:
        by_group = [make_streams(split.test, cond, g) for g in groups]
        for name, est in ests.items():
            vals = []
            for streams in by_group:
                m = compute_metrics([s.truth for s in streams], [est.estimate(s) for s in streams],
                                    [s.received for s in streams], mean, std)
                vals.append(m["rmse_lost_mm"])
            rows.append((name, cond, vals))
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws", help="JIGSAWS root")
    ap.add_argument("--tiny", action="store_true", help="synthetic data, 2 conditions, 2 groups of 1 trace")
    args = ap.parse_args(argv)
    if args.tiny:
        trials, conditions, groups = tiny_trials(), ("c3", "b2"), [range(0, 1), range(1, 2)]
    else:
        trials, conditions = load_task(args.data, "Knot_Tying"), CONDITIONS
        groups = [range(g, g + 5) for g in (0, 5, 10, 15)]
    rows = spread(trials, conditions, groups)
    print("| estimator | condition | " + " | ".join(f"seeds {g.start}-{g.stop - 1}" for g in groups) + " |")
    print("|---|---|" + "---|" * len(groups))
    for name, cond, vals in rows:
        print(f"| {name} | {cond} | " + " | ".join(f"{v:.2f}" for v in vals) + " |", flush=True)


if __name__ == "__main__":
    main()
