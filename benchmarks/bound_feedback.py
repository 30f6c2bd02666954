"""Which shadows the bound's online update checks: the reference's or the estimator's own (issue 11).

Selection on validation user C only: the estimator (a checkpoint's network, or damped velocity) is calibrated
on Knot_Tying C's traces 100-102 and scored on Knot_Tying C's and Needle_Passing C's traces 103-104 (all nine
conditions, θ carried from stream to stream within a condition, trace 0's trials first), once with each
``feedback``. Prints the coverage of the lost steps per condition and Σ|coverage − 95|.

    PYTHONPATH=src python benchmarks/bound_feedback.py --data ../shared/data/jigsaws --checkpoint runs/kt_s0
    PYTHONPATH=src python benchmarks/bound_feedback.py --data ../shared/data/jigsaws   # damped velocity
"""

from __future__ import annotations

import argparse
import time

import torch

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import FEEDBACKS, ConformalBound
from tipcast.safety.conformal import calibrate
from tipcast.safety.offline import bound_stream
from tipcast.safety.shadow import arm_norms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--checkpoint", default=None, help="a run directory (default: damped velocity)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    kt = split_by_user(load_task(a.data, "Knot_Tying"))
    npt = split_by_user(load_task(a.data, "Needle_Passing"))
    ref = DampedVelocity().fit(fit_streams(kt.train))
    est = (ref if a.checkpoint is None
           else NeuralEstimator.from_checkpoint(a.checkpoint).fit(fit_streams(kt.train)))
    cal = [s for c in CONDITIONS for s in make_streams(kt.val, c, [100, 101, 102])]
    base = calibrate(ConformalBound(ref.gain_, ref.tau_), cal, est)
    H = base.reference.horizon
    print(f"{est.name}: calibrated on Knot_Tying C (traces 100-102); conditions {', '.join(CONDITIONS)}")
    for name, trials in (("KT C", kt.val), ("NP C", npt.val)):
        cov: dict[str, list[float]] = {f: [] for f in FEEDBACKS}
        start = time.time()
        for c in CONDITIONS:
            streams = make_streams(trials, c, [103, 104])
            order = sorted(range(len(streams)), key=lambda i: (streams[i].seed, i))
            ests = [est.estimate(s) for s in streams]
            tabs = [est.lost_tables(s, H) for s in streams]
            for f in FEEDBACKS:
                b = ConformalBound.from_dict({**base.to_dict(), "feedback": f})
                inside = n = 0
                for i in order:
                    s = streams[i]
                    r = bound_stream(b, s, ests[i], tabs[i])
                    lost = frames_since_received(s.received) >= 1
                    inside += int((arm_norms(ests[i] - s.truth)[lost] <= r[lost]).sum())
                    n += 2 * int(lost.sum())
                cov[f].append(100 * inside / n)
        print(f"{name} ({time.time() - start:.0f} s)")
        for f, v in cov.items():
            miss = sum(abs(x - 95) for x in v)
            print(f"  {f:9s} " + " ".join(f"{x:5.1f}" for x in v) + f" | Σ|cov − 95| {miss:.1f}", flush=True)


if __name__ == "__main__":
    main()
