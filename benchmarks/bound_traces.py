"""How much of a coverage number is trace noise: damped velocity's 95 % bound scored on 20 more traces.

The protocol scores K = 5 traces; on a burst condition the lost ticks come from a few dozen bursts, so the
coverage of one condition moves by about a point between trace groups. This scores the shipped bound (damped
velocity fitted on the training users, calibrated on validation user C's traces 100-104) on 20 traces that
neither the calibration nor the protocol uses (C: seeds 105-124; the test users: seeds 5-24), θ carried from
stream to stream within a condition, and prints the pooled coverage with a 95 % bootstrap interval over the
trace seeds. Nothing is chosen from it.

    PYTHONPATH=src python benchmarks/bound_traces.py --data ../shared/data/jigsaws --users test
"""

from __future__ import annotations

import argparse

import numpy as np

from tipcast.estimators import make_estimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound
from tipcast.safety.conformal import calibrate
from tipcast.safety.offline import bound_stream
from tipcast.safety.shadow import arm_norms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--users", choices=("C", "test"), default="test")
    ap.add_argument("--conditions", default="c6,b1,b2,b3")
    args = ap.parse_args()
    split = split_by_user(load_task(args.data, args.task))
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, range(100, 105))]
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference"), cal, dv)
    trials, seeds = (split.val, range(105, 125)) if args.users == "C" else (split.test, range(5, 25))
    rng = np.random.default_rng(0)
    for cond in args.conditions.split(","):
        b = ConformalBound.from_dict(bound.to_dict())  # θ = 0 for each condition, carried within it
        per_seed = []
        for seed in seeds:
            covered = n = 0
            for s in make_streams(trials, cond, [seed]):
                est = dv.estimate(s)
                r = bound_stream(b, s, est)
                lost = frames_since_received(s.received) >= 1
                e = arm_norms(est - s.truth)[lost]
                covered += int((e <= r[lost]).sum())
                n += e.size
            per_seed.append((covered, n))
        c = np.array(per_seed, float)
        boot = [c[i, 0].sum() / c[i, 1].sum() for i in (rng.integers(0, len(c), len(c)) for _ in range(2000))]
        print(f"{args.task} {args.users} {cond}: coverage {100 * c[:, 0].sum() / c[:, 1].sum():.2f} % "
              f"(95 % interval over the {len(c)} trace seeds {100 * np.percentile(boot, 2.5):.2f}–"
              f"{100 * np.percentile(boot, 97.5):.2f})", flush=True)


if __name__ == "__main__":
    main()
