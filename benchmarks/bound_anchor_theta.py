"""The online update's checks at θ as it was after each anchor, not θ now (issue 11, b2 at K = 5).

The update (ACI) checks, at every received tick, the shadow forecast from the anchor h ticks back against a
radius. A real outage from that anchor was bounded with θ as it was then; θ now has since seen h ticks of
feedback, much of it about the very motion the shadow scores. So a check at θ now is covered more often
than the real lost tick it stands for, most at long h, and the update settles on a θ too small for long
outages. ``theta_at_anchor`` checks each shadow at the anchor's own θ (a ring of the last H ticks' θ).

Validation user C only: the estimator is fitted on Knot_Tying's training users and calibrated (as shipped)
on Knot_Tying C's traces 100-104; it is scored on C's traces 105-114 of Knot_Tying and of Needle_Passing
(the cross-task use of a checkpoint), every condition, with the online update checking at θ now and at
the anchor's θ. Coverage (%) of the lost steps, both arms, and the mean radius (anchor / now):

    PYTHONPATH=src python benchmarks/bound_anchor_theta.py --data ../shared/data/jigsaws [--checkpoint DIR]
"""

from __future__ import annotations

import argparse

import torch

from tipcast.benchmark.evaluate import Safety, bound_inputs, safety_columns
from tipcast.estimators import make_estimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety import ConformalBound
from tipcast.safety.calibration import calibrate_bound

SCORE_SEEDS = list(range(105, 115))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--checkpoint", default=None, help="a run directory (default: damped velocity)")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    a = ap.parse_args()
    torch.set_num_threads(1)
    kt = split_by_user(load_task(a.data, "Knot_Tying"))
    est = (make_estimator("damped-velocity") if a.checkpoint is None
           else NeuralEstimator.from_checkpoint(a.checkpoint)).fit(fit_streams(kt.train))
    shipped = calibrate_bound(est, kt)
    print(f"{est.name}: calibrated on Knot_Tying C, traces 100-104; scored on C's traces 105-114")
    print("| task | condition | coverage, θ now | coverage, θ at anchor | radius anchor / now |")
    print("|---|---|---|---|---|")
    tot = {False: [], True: []}
    for task in ("Knot_Tying", "Needle_Passing"):
        split = kt if task == "Knot_Tying" else split_by_user(load_task(a.data, task))
        for cond in a.conditions.split(","):
            streams = make_streams(split.val, cond, SCORE_SEEDS)
            estimates = [est.estimate(s) for s in streams]
            admitted = [est.admitted(s) for s in streams]
            inputs = bound_inputs(est, streams, shipped)
            cols = {}
            for at in (False, True):
                b = ConformalBound.from_dict({**shipped.to_dict(), "theta_at_anchor": at})
                cols[at], _ = safety_columns(streams, estimates, b, Safety(alpha=b.alpha), None, admitted,
                                             inputs)
                tot[at].append(abs(100 * cols[at]["coverage_lost"] - 95))
            print(f"| {task} | {cond} | {100 * cols[False]['coverage_lost']:.2f} | "
                  f"{100 * cols[True]['coverage_lost']:.2f} | "
                  f"{cols[True]['radius_mean_mm'] / cols[False]['radius_mean_mm']:.3f} |", flush=True)
    print(f"Σ|coverage − 95| over every (task, condition): θ now {sum(tot[False]):.2f}, "
          f"θ at anchor {sum(tot[True]):.2f}")


if __name__ == "__main__":
    main()
