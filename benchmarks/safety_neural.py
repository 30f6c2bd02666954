"""Calibrated error bounds for the Informer checkpoints (issue 11, item 4).

Each checkpoint (trained on Knot_Tying) is fitted as ``tipcast evaluate`` fits it
(``NeuralEstimator.from_checkpoint(DIR).fit(fit_streams(split.train))``); its bound — the same settings as
damped velocity's, chosen on user C by ``benchmarks/safety_bounds.py`` (``--config`` its JSON; defaults
otherwise), the reference shadows from the checkpoint's own damped prior — is calibrated on Knot_Tying's
validation user C only (all nine conditions, trace seeds 100..104). Scored once on:

- Knot_Tying test users E, I, K traces (seeds 0..K-1), the online update on (and off: "static");
- Needle_Passing's test users with the same (Knot_Tying) calibration, the online update on (and off):
  the checkpoint carries the calibration of the task it was trained on.

The estimates are the batched ``estimate`` (numerically the step loop's, tested in tests/estimators);
the bound is stepped tick by tick. The first checkpoint gets the full table; the others (CPU time) the
conditions in ``--subset`` (default c1, c6, b2) on two traces.

Usage: ``python benchmarks/safety_neural.py ROOT OUT_JSON [--config SAFETY_JSON] [CKPT_DIR ...]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound, bound_stream, calibrate
from tipcast.safety.evaluate import SafetyTrace, interval_metrics

torch.set_num_threads(1)
CAL_SEEDS = range(100, 105)


def rows(est, bound, trials, conds, seeds) -> dict:
    out = {}
    for cond in conds:
        streams = [s for seed in seeds for s in make_streams(trials, cond, [seed])]  # seed-major
        ests = [est.estimate(s) for s in streams]
        truths, recs = [s.truth for s in streams], [s.received for s in streams]
        row = {}
        for name, gamma in (("adaptive", bound.gamma), ("static", 0.0)):
            b = ConformalBound.from_dict({**bound.to_dict(), "gamma": gamma})
            trs = [SafetyTrace(e, bound_stream(b, s, e), e, np.zeros((len(s), 2)))
                   for s, e in zip(streams, ests, strict=True)]
            m = interval_metrics(truths, trs, recs)
            row[name] = {k: v for k, v in m.items() if k != "coverage_by_gap"}
        out[cond] = row
        a, st = row["adaptive"], row["static"]
        print(f"| {cond} | {100 * st['coverage_lost']:.1f} % | {100 * a['coverage_lost']:.1f} % | "
              f"{a['radius_mean_mm']:.2f} | {a['oracle_radius_mm']:.2f} | "
              f"{a['radius_mean_mm'] / a['oracle_radius_mm']:.3f} |", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("out")
    ap.add_argument("ckpts", nargs="*", default=[f"/tmp/w2runs/kt_s{i}" for i in range(3)])
    ap.add_argument("--config", default=None)
    ap.add_argument("--subset", default="c1,c6,b2")
    ap.add_argument("--traces", type=int, default=5)
    args = ap.parse_args()
    config = {}
    if args.config:
        config = json.loads(Path(args.config).read_text())["chosen"]
    kt = split_by_user(load_task(args.root, "Knot_Tying"))
    np_test = split_by_user(load_task(args.root, "Needle_Passing")).test
    cal = [s for c in CONDITIONS for s in make_streams(kt.val, c, CAL_SEEDS)]
    results: dict = {"config": config}
    ckpts = [c for c in args.ckpts if Path(c).is_dir()]
    for i, ckpt in enumerate(ckpts):
        t0 = time.time()
        est = NeuralEstimator.from_checkpoint(ckpt).fit(fit_streams(kt.train))
        bound = calibrate(ConformalBound(est.prior.gain, est.prior.tau, **config), cal, est)
        full = i == 0
        conds = list(CONDITIONS) if full else args.subset.split(",")
        seeds = range(args.traces) if full else range(2)
        res = {"bound": bound.to_dict(), "conditions": conds, "traces": len(seeds)}
        head = ("| cond | coverage (static) | coverage (adaptive) | radius mm | oracle mm | radius/oracle |\n"
                "|---|---|---|---|---|---|")
        print(f"\n## {ckpt}: Knot_Tying test users E, I ({len(seeds)} traces), calibrated on KT user C"
              f"\n\n{head}")
        res["knot_tying"] = rows(est, bound, kt.test, conds, seeds)
        print(f"\n## {ckpt}: Needle_Passing test users, the Knot_Tying calibration\n\n{head}")
        res["needle_passing"] = rows(est, bound, np_test, conds, seeds)
        res["seconds"] = time.time() - t0
        results[ckpt] = res
        write_json(results, args.out)  # after each checkpoint: a long run keeps what it finished
        print(f"({res['seconds']:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
