"""Speed augmentation (``TrainConfig.speed_augment``) on validation user C only: does training on replays of
the Knot_Tying training trials at 0.75× and 1.33× their speed help, on Knot_Tying and on Needle_Passing?

Train (three seeds each; the plain runs are the default command's ``runs/kt_sS``):

    echo '{"max_steps": 800, "max_minutes": 60, "num_threads": 1, "speed_augment": [0.75, 1.33]}' > aug.json
    tipcast train --config aug.json --data ../shared/data/jigsaws --task Knot_Tying --seed S \
        --out runs/kt_aug_sS

Score (lost-step RMSE over damped velocity's, each task's user C, trace seeds 1..K, every condition; the
networks bare, damped velocity fitted on the task's training users, every row on the same streams):

    PYTHONPATH=src python benchmarks/train_speed_augment.py --data ../shared/data/jigsaws \
        --runs runs/kt_s0,runs/kt_s1,runs/kt_s2,runs/kt_aug_s0,runs/kt_aug_s1,runs/kt_aug_s2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from tipcast.benchmark.tables import markdown
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.protocol.streams import fit_streams, make_streams

CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--tasks", default="Knot_Tying,Needle_Passing")
    ap.add_argument("--runs", required=True, help="comma-separated run directories")
    ap.add_argument("--traces", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    runs = [r for r in a.runs.split(",") if r]
    for task in [t for t in a.tasks.split(",") if t]:
        split = split_by_user(load_or_synthesize(a.data, task))
        train = fit_streams(split.train)
        dv = DampedVelocity().fit(train)
        nets = {Path(r).name: NeuralEstimator.from_checkpoint(r).fit(train) for r in runs}
        table: dict[str, list[str]] = {n: [] for n in nets}
        for c in CONDS:
            sse = dict.fromkeys(["dv", *nets], 0.0)
            for s in make_streams(split.val, c, range(1, a.traces + 1)):
                lost = (~s.received) & (np.maximum.accumulate(s.received.astype(int)) > 0)
                sse["dv"] += float(((dv.estimate(s) - s.truth)[lost] ** 2).sum())
                for n, e in nets.items():
                    sse[n] += float(((e.estimate(s) - s.truth)[lost] ** 2).sum())
            for n in nets:
                table[n].append(f"{np.sqrt(sse[n] / sse['dv']):.3f}")
            print(f"  {task} {c} done", flush=True)
        print(f"\n{task}, user C, trace seeds 1..{a.traces}: lost-step RMSE over damped velocity's\n")
        print(markdown(["run", *CONDS], ([n, *v] for n, v in table.items())) + "\n", flush=True)


if __name__ == "__main__":
    main()
