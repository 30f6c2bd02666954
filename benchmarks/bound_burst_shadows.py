"""Are a burst condition's shadows easier than its real lost ticks? (issue 11, b2 at K = 5)

The bound's online update (ACI) steers the miss rate of the *shadows* (the estimator's own forecasts from
every received anchor, scored when the packet h ticks later arrives) to α. If a condition's real lost ticks
were systematically harder than its shadows, the update would under-cover that condition. This compares the
two on validation user C's traces 103-112 (the calibration uses 100-102), with the static bound (γ = 0: the
quantiles as calibrated): the share of scores above the bin's quantile, per k-bin, for the real lost ticks and
for the shadows; then the coverage of the real lost ticks with the update on (γ = 0.02, shipped) and off.

    PYTHONPATH=src python benchmarks/bound_burst_shadows.py --data ../shared/data/jigsaws \
        [--checkpoint runs/kt_s0] [--conditions b1,b2,b3]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.kinematics.schema import SCHEMA
from tipcast.network import CONDITIONS
from tipcast.network.stream import frames_since_received, last_received_index
from tipcast.protocol.metrics import GAP_BINS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound, k_bin
from tipcast.safety.conformal import calibrate
from tipcast.safety.offline import bound_stream, own_shadow_errors
from tipcast.safety.shadow import arm_norms

NB = len(GAP_BINS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--checkpoint", default=None, help="a run directory (default: damped velocity)")
    ap.add_argument("--conditions", default="b1,b2,b3")
    a = ap.parse_args()
    torch.set_num_threads(1)
    kt = split_by_user(load_task(a.data, "Knot_Tying"))
    ref = DampedVelocity().fit(fit_streams(kt.train))
    est = (ref if a.checkpoint is None
           else NeuralEstimator.from_checkpoint(a.checkpoint).fit(fit_streams(kt.train)))
    cal = [s for c in CONDITIONS for s in make_streams(kt.val, c, [100, 101, 102])]
    base = calibrate(ConformalBound(ref.gain_, ref.tau_), cal, est)
    H = base.reference.horizon
    hb = k_bin(np.arange(1, H + 1))
    q = base.quantiles
    print(f"{est.name}, user C traces 103-112; bins " + " ".join(label for label, _, _ in GAP_BINS))
    for cond in a.conditions.split(","):
        streams = make_streams(kt.val, cond, list(range(103, 113)))
        order = sorted(range(len(streams)), key=lambda i: (streams[i].seed, i))
        real = np.zeros((NB, 2))  # (above, n)
        shadow = np.zeros((NB, 2))
        cov = {}
        for gamma in (0.02, 0.0):
            b = ConformalBound.from_dict({**base.to_dict(), "gamma": gamma})
            inside = n = 0
            for i in order:
                s = streams[i]
                e, tab = est.estimate(s), est.lost_tables(s, H)
                r = bound_stream(b, s, e, tab)
                k = frames_since_received(s.received)
                lost = k >= 1
                err = arm_norms(e - s.truth)
                inside += int((err[lost] <= r[lost]).sum())
                n += 2 * int(lost.sum())
                if gamma:
                    continue
                # static scores: error / (σ^β k^ρ) against the bin's quantile, real lost ticks and shadows
                _, ok, sig = b.reference.offline(s.trial.frames, s.received)
                sig = np.where(np.isnan(sig), b.sigma_default, sig)
                last = last_received_index(s.received)
                m = lost & (last >= 0)
                kb = k_bin(np.maximum(k, 1))
                score = err / (sig ** b.power[kb][:, None] * np.maximum(k, 1)[:, None] ** b.k_power)
                for bb in range(NB):
                    x = score[m & (kb == bb)]
                    real[bb] += ((x > q[bb]).sum(), x.size)
                own = own_shadow_errors(tab, s.trial.frames[:, SCHEMA.psm_position], ok)
                src = np.maximum(np.arange(len(s))[:, None] - np.arange(1, H + 1)[None, :], 0)
                ssc = own / (sig[src] ** b.power[hb][None, :, None]
                             * (np.arange(1, H + 1) ** b.k_power)[None, :, None])
                for bb in range(NB):
                    x = ssc[ok & (hb[None, :] == bb)]
                    shadow[bb] += ((x > q[bb]).sum(), x.size)
            cov[gamma] = 100 * inside / n
        print(f"{cond}: real lost ticks per bin (arms) {real[:, 1].astype(int).tolist()}")
        print("  real   % above q: " + " ".join(f"{100 * x / max(y, 1):4.1f}" for x, y in real))
        print("  shadow % above q: " + " ".join(f"{100 * x / max(y, 1):4.1f}" for x, y in shadow))
        print(f"  coverage of the real lost ticks: update on {cov[0.02]:.2f} %, off {cov[0.0]:.2f} %",
              flush=True)


if __name__ == "__main__":
    main()
