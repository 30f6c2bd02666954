"""Does averaging several training seeds' forecasts beat each seed alone? (issue 12, diagnostic)

Each checkpoint's estimate of every stream, and their mean (an ensemble of the seeds: on a lost tick each
estimate is its network's forecast from the same anchor, so the mean of the estimates is the mean forecast),
as RMSE on the lost steps over damped velocity's (fitted on the task's training users), K traces pooled.
Every estimator is fitted on the task's training streams, as ``tipcast evaluate`` fits it (for a network
that is its plausibility gate and the output before the first packet). Usage:

    PYTHONPATH=src .venv/bin/python benchmarks/ensemble_seeds.py --data ../shared/data/jigsaws \
        --task Needle_Passing --split val --conditions c1,c2,c3,c4
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--task", default="Needle_Passing")
    ap.add_argument("--split", default="val", choices=("val", "test"))
    ap.add_argument("--checkpoints", default="runs/kt_s0,runs/kt_s1,runs/kt_s2")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--seeds", default="0,1,2,3,4")
    a = ap.parse_args()
    torch.set_num_threads(1)
    task = split_by_user(load_task(a.data, a.task))
    trials = getattr(task, a.split)
    train = fit_streams(task.train)  # what `tipcast evaluate` fits every estimator on (the gate too)
    dv = DampedVelocity().fit(train)
    nets = [NeuralEstimator.from_checkpoint(c).fit(train) for c in a.checkpoints.split(",")]
    seeds = [int(s) for s in a.seeds.split(",")]
    print(f"{a.task} {a.split} ({sorted({t.user for t in trials})}), seeds {seeds}; ratio to damped velocity")
    print("cond  " + " ".join(f"seed{i}" for i in range(len(nets))) + "  mean1  ens  ens/mean1")
    for cond in a.conditions.split(","):
        t0 = time.time()
        se = np.zeros(len(nets) + 2)
        n = 0
        for s in make_streams(trials, cond, seeds):
            lost = frames_since_received(s.received) >= 1
            ests = [net.estimate(s) for net in nets]
            ens = np.mean(ests, axis=0)
            for j, e in enumerate([*ests, ens, dv.estimate(s)]):
                se[j] += ((e[lost] - s.truth[lost]) ** 2).sum()
            n += lost.sum()
        r = np.sqrt(se / n)
        ratios = r[:-1] / r[-1]
        m1 = ratios[:-1].mean()
        print(f"{cond:4s}  " + " ".join(f"{x:.3f}" for x in ratios[:-1]) + f"  {m1:.3f}  {ratios[-1]:.3f}"
              f"  {ratios[-1] / m1:.3f}   ({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
