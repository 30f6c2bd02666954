"""One ε_sync for both arms or one per arm: the command / raw lost-step RMSE (issue 11, selection).

Damped velocity fitted on the training users, its bound calibrated on validation user C, the governor with the
training users' limits except the step: per arm (each arm's p99.9), pooled (the p99.9 of both arms' steps) or
the larger arm's p99.9 for both. Scored on user C's traces 100-101 (the selection) or on the test users
(``--users test``, seeds 0-4; for the record, nothing chosen from it).

    PYTHONPATH=src python benchmarks/governor_step.py --data ../shared/data/jigsaws [--users test]
"""

from __future__ import annotations

import argparse

import numpy as np

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics import load_task, split_by_user
from tipcast.kinematics.schema import DT
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.calibration import calibrate_bound
from tipcast.safety.evaluate import run_safety
from tipcast.safety.governor import Governor, Limits, _arm_steps
from tipcast.safety.shadow import arm_norms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--users", choices=("C", "test"), default="C")
    ap.add_argument("--conditions", default="c1,c3,c5,c6")
    a = ap.parse_args()
    split = split_by_user(load_task(a.data, "Knot_Tying"))
    est = DampedVelocity().fit(fit_streams(split.train))
    bound = calibrate_bound(est, split)
    per_arm = Limits.from_trials(split.train, shared_step=False)
    steps = np.concatenate([_arm_steps(t.psm_position)[0] for t in split.train]).ravel()

    def both(step: float) -> Limits:
        e = np.full(2, step)
        return Limits(step=e, speed=e / DT, accel=per_arm.accel, lo=per_arm.lo, hi=per_arm.hi)

    variants = {"per arm": per_arm, "pooled": both(float(np.quantile(steps, 0.999))),
                "larger arm": both(float(per_arm.step.max()))}
    print("ε_sync (mm): " + ", ".join(f"{k} {np.round(1e3 * v.step, 2)}" for k, v in variants.items()))
    trials, seeds = (split.val, [100, 101]) if a.users == "C" else (split.test, [0, 1, 2, 3, 4])
    print("| cond | " + " | ".join(variants) + " |\n|---|" + "---|" * len(variants))
    for cond in a.conditions.split(","):
        streams = make_streams(trials, cond, seeds)
        cells = []
        for lim in variants.values():
            raw2 = cmd2 = 0.0
            for s in streams:
                tr = run_safety(s, est, bound, Governor(lim))
                lost = frames_since_received(s.received) >= 1
                raw2 += float((arm_norms(tr.estimate - s.truth)[lost] ** 2).sum())
                cmd2 += float((arm_norms(tr.command - s.truth)[lost] ** 2).sum())
            cells.append(f"{np.sqrt(cmd2 / raw2):.3f}")
        print(f"| {cond} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
