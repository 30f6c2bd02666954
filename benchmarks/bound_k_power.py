"""Selection of ρ, the bound's growth with k inside a bin (r = q_bin · σ^β · k^ρ · e^θ), for damped velocity
(and a recheck of the online update's γ with it: ``--gammas``).

Damped velocity fitted on the training users (``fit_streams``), the bound calibrated on validation user C.
``--eval-set C`` (decides): calibrated on C's trace seeds 100-102, scored on C's 103-104. ``--eval-set test``:
calibrated on C's 100-104 (as shipped), scored once on the test users with the protocol's traces 0..4.
Every condition's bound starts from θ = 0 and carries θ from stream to stream in receiver order (every trial
of trace 0, then 1, ...). Printed per ρ: coverage of the lost steps (both arms) and mean radius / oracle per
condition (oracle: the exact 95 % quantile of the scored errors per k-bin), and coverage by band of k.

    PYTHONPATH=src python benchmarks/bound_k_power.py --data ../shared/data/jigsaws --task Knot_Tying \\
        --eval-set C --rhos 0,0.25,0.5,0.75,1 [--gammas 0,0.01,0.02]
"""

from __future__ import annotations

import argparse

import numpy as np

from tipcast.estimators import make_estimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound, k_bin
from tipcast.safety.conformal import calibrate
from tipcast.safety.offline import bound_stream
from tipcast.safety.shadow import arm_norms

BANDS = ((1, 15), (16, 30), (31, 60), (61, None))


def score(dv, bound: ConformalBound, trials, seeds) -> tuple[list[str], dict]:
    """Per condition 'cond coverage/ratio' and the pooled (covered, n) per band of k."""
    cells, bands = [], {b: [0, 0] for b in BANDS}
    for cond in CONDITIONS:
        b = ConformalBound.from_dict(bound.to_dict())  # θ = 0 for each condition
        err, rad, ks = [], [], []
        for seed in seeds:
            for s in make_streams(trials, cond, [seed]):
                est = dv.estimate(s)
                r = bound_stream(b, s, est)
                k = frames_since_received(s.received)
                lost = k >= 1
                err.append(arm_norms(est - s.truth)[lost].ravel())
                rad.append(r[lost].ravel())
                ks.append(np.repeat(k[lost], 2))
        e, r, k = (np.concatenate(x) for x in (err, rad, ks))
        kb = k_bin(k)
        oracle = np.zeros_like(e)
        for j in np.unique(kb):
            oracle[kb == j] = np.quantile(e[kb == j], 0.95)
        cells.append(f"{cond} {100 * (e <= r).mean():.1f}/{r.mean() / oracle.mean():.2f}")
        for lo, hi in BANDS:
            m = (k >= lo) & (k <= (hi or k.max()))
            bands[(lo, hi)][0] += int((e[m] <= r[m]).sum())
            bands[(lo, hi)][1] += int(m.sum())
    return cells, bands


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--eval-set", choices=("C", "test"), default="C")
    ap.add_argument("--rhos", default="0,0.25,0.5,0.75,1")
    ap.add_argument("--gammas", default="0.02", help="the online update's step(s) (0: off)")
    args = ap.parse_args()
    split = split_by_user(load_task(args.data, args.task))
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    if args.eval_set == "C":
        cal_seeds, trials, seeds = range(100, 103), split.val, range(103, 105)
    else:
        cal_seeds, trials, seeds = range(100, 105), split.test, range(5)
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, cal_seeds)]
    print(f"{args.task}, scored on {args.eval_set}: coverage % / radius over oracle; coverage by band of k")
    grid = [(float(g), float(r)) for g in args.gammas.split(",") for r in args.rhos.split(",")]
    for gamma, rho in grid:
        bound = calibrate(ConformalBound(dv.gain_, dv.tau_, feedback="reference", gamma=gamma,
                                         k_power=rho), cal, dv)
        cells, bands = score(dv, bound, trials, seeds)
        by_k = " ".join(f"{lo}-{hi or ''}: {100 * a / max(n, 1):.1f}" for (lo, hi), (a, n) in bands.items())
        print(f"gamma {gamma:g} rho {rho:g}: {' '.join(cells)} | {by_k}", flush=True)


if __name__ == "__main__":
    main()
