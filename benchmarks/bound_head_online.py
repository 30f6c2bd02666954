"""The error head in the shipped bound, online update on: σ alone, σ and the head, σ and the head but the
open bin 31+ (issue 11, selection on user C).

The checkpoint's network (with its error head: ``tipcast fit-head``) is calibrated on Knot_Tying C's traces
100-102 and scored on Knot_Tying C's and Needle_Passing C's traces 103-104 (all nine conditions, θ carried
from stream to stream within a condition, trace 0's trials first). Prints coverage of the lost steps and mean
radius (mm) per condition, and Σ|coverage − 95|.

    PYTHONPATH=src python benchmarks/bound_head_online.py --data ../shared/data/jigsaws \
        --checkpoint runs/kt_s0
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
from tipcast.protocol.metrics import GAP_BINS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound
from tipcast.safety.conformal import calibrate
from tipcast.safety.offline import bound_stream
from tipcast.safety.shadow import arm_norms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--checkpoint", default="runs/kt_s0", help="a run directory whose network has a head")
    a = ap.parse_args()
    torch.set_num_threads(1)
    kt = split_by_user(load_task(a.data, "Knot_Tying"))
    npt = split_by_user(load_task(a.data, "Needle_Passing"))
    fs = fit_streams(kt.train)
    ref = DampedVelocity().fit(fs)
    est = NeuralEstimator.from_checkpoint(a.checkpoint).fit(fs)
    if not est.error_head_steps:
        raise SystemExit(f"{a.checkpoint}: no error head (tipcast fit-head --checkpoint {a.checkpoint})")
    cal = [s for c in CONDITIONS for s in make_streams(kt.val, c, [100, 101, 102])]
    H_s, nb = est.error_head_steps, len(GAP_BINS)
    variants = {"σ": 0.0, "σ + head": 0.5, "σ + head, not 31+": (0.5,) * (nb - 1) + (0.0,)}
    bounds = {name: calibrate(ConformalBound(ref.gain_, ref.tau_, scale_power=sp, scale_horizon=H_s),
                              cal, est) for name, sp in variants.items()}
    H = next(iter(bounds.values())).reference.horizon
    for task, trials in (("KT C", kt.val), ("NP C", npt.val)):
        t0 = time.time()
        res: dict[str, list[tuple[float, float]]] = {b: [] for b in bounds}
        for c in CONDITIONS:
            streams = make_streams(trials, c, [103, 104])
            order = sorted(range(len(streams)), key=lambda i: (streams[i].seed, i))
            ests = [est.estimate(s) for s in streams]
            inputs = [est.lost_tables_and_scales(s, H) for s in streams]
            for name, base in bounds.items():
                b = ConformalBound.from_dict(base.to_dict())
                inside = n = 0
                radii = []
                for i in order:
                    s = streams[i]
                    r = bound_stream(b, s, ests[i], *inputs[i])
                    lost = frames_since_received(s.received) >= 1
                    inside += int((arm_norms(ests[i] - s.truth)[lost] <= r[lost]).sum())
                    n += 2 * int(lost.sum())
                    radii.append(r[lost].ravel())
                res[name].append((100 * inside / n, 1e3 * float(np.concatenate(radii).mean())))
        print(f"{task} ({time.time() - t0:.0f} s)")
        for name, v in res.items():
            miss = sum(abs(x - 95) for x, _ in v)
            cov = " ".join(f"{x:5.1f}" for x, _ in v)
            print(f"  {name:18s} coverage {cov} | Σ|cov − 95| {miss:.1f}")
            print(f"  {name:18s} radius   " + " ".join(f"{y:5.2f}" for _, y in v), flush=True)


if __name__ == "__main__":
    main()
