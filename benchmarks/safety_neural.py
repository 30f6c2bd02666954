"""Calibrated error bounds for the Informer checkpoints (issue 11): the online update's reference quantiles.

Each checkpoint (trained on Knot_Tying by ``tipcast train``) is fitted as ``tipcast evaluate`` fits it
(``NeuralEstimator.from_checkpoint(DIR).fit(fit_streams(split.train))``) and its bound calibrated as
``tipcast train`` / ``evaluate --intervals`` calibrate it (``tipcast.safety.calibration.calibrate_bound``:
the current defaults, damped velocity fitted on the training streams as the shadow reference, Knot_Tying's
validation user C only, all nine conditions, trace seeds 100..104). Three bounds, scored on the same streams:

- ``static``: the split-conformal lookup alone (γ = 0);
- ``before``: the checkpoint's own ``calibration.json`` as ``tipcast train`` wrote it (no ``ref_quantiles``:
  the online update checks the reference's shadows against the *Informer's* quantiles, the old behaviour);
- ``after``: recalibrated with ``ref_quantiles`` (the checks use the reference's own quantiles).

Scored on Knot_Tying test users E, I (K traces, seeds 0..K-1, met seed-major as a receiver running on would:
θ carried from stream to stream, fresh per condition) and on Needle_Passing's test users with the same
(Knot_Tying) calibration. The first checkpoint gets every condition and K traces; the others (CPU time) the
conditions in ``--subset`` on ``--subset-traces`` traces. The estimates are the batched ``estimate``
(numerically the step loop's, tested in tests/estimators); the bound is stepped tick by tick.

Usage: ``python benchmarks/safety_neural.py ROOT OUT_JSON CKPT_DIR [CKPT_DIR ...] [--subset c1,c6,b2]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound
from tipcast.safety.calibration import calibrate_bound, calibration_path, load_calibration, reference
from tipcast.safety.evaluate import SafetyTrace, interval_metrics
from tipcast.safety.offline import bound_stream

torch.set_num_threads(1)
NAMES = ("static", "before", "after")


def rows(est, bounds: dict[str, ConformalBound], trials, conds, seeds) -> dict:
    """Per condition and bound: coverage, mean radius, oracle radius (interval_metrics), and its print."""
    out = {}
    for cond in conds:
        streams = [s for seed in seeds for s in make_streams(trials, cond, [seed])]  # seed-major
        ests = [est.estimate(s) for s in streams]
        truths, recs = [s.truth for s in streams], [est.admitted(s) for s in streams]
        row = {}
        for name, bound in bounds.items():
            b = ConformalBound.from_dict(bound.to_dict())  # θ = 0 for each condition
            trs = [SafetyTrace(e, bound_stream(b, s, e), e, np.zeros((len(s), 2)))
                   for s, e in zip(streams, ests, strict=True)]
            m = interval_metrics(truths, trs, recs)
            m["ratio"] = m["radius_mean_mm"] / m["oracle_radius_mm"]
            m["theta_mean"] = float(b.theta.mean())
            row[name] = m
        out[cond] = row
        cells = " | ".join(f"{100 * row[n]['coverage_lost']:.1f} % | {row[n]['ratio']:.3f}" for n in NAMES)
        print(f"| {cond} | {cells} | {row['after']['radius_mean_mm']:.2f} | "
              f"{row['after']['oracle_radius_mm']:.2f} | {row['before']['theta_mean']:+.2f} | "
              f"{row['after']['theta_mean']:+.2f} |", flush=True)
    return out


HEAD = ("| cond | static cov | static r/o | before cov | before r/o | after cov | after r/o | after radius mm"
        " | oracle mm | θ̄ before | θ̄ after |\n|---|---|---|---|---|---|---|---|---|---|---|")


def check_damped_velocity(kt, conds=("c6", "b2"), seeds=range(5)) -> dict:
    """Damped velocity bounded by itself: the two quantile sets must coincide and its numbers not move
    (coverage and radius with ``ref_quantiles`` = without them, on the test users)."""
    dv = reference(kt)
    bound = calibrate_bound(dv, kt, feedback="reference")
    rel = float(np.max(np.abs(bound.ref_quantiles / bound.quantiles - 1.0)))
    old = ConformalBound.from_dict({**bound.to_dict(), "ref_quantiles": None})
    out = {"max_rel_diff_quantiles": rel, "conditions": {}}
    print(f"\ndamped velocity: max |ref_quantiles / quantiles − 1| = {rel:.2e}", flush=True)
    for cond in conds:
        streams = [s for seed in seeds for s in make_streams(kt.test, cond, [seed])]
        ests = [dv.estimate(s) for s in streams]
        row = {}
        for name, b0 in (("with", bound), ("without", old)):
            b = ConformalBound.from_dict(b0.to_dict())
            trs = [SafetyTrace(e, bound_stream(b, s, e), e, np.zeros((len(s), 2)))
                   for s, e in zip(streams, ests, strict=True)]
            row[name] = interval_metrics([s.truth for s in streams], trs, [s.received for s in streams])
        same = all(row["with"][k] == row["without"][k] for k in ("coverage_lost", "radius_mean_mm"))
        print(f"  {cond}: coverage {100 * row['with']['coverage_lost']:.2f} % vs "
              f"{100 * row['without']['coverage_lost']:.2f} %, radius {row['with']['radius_mean_mm']:.4f} vs "
              f"{row['without']['radius_mean_mm']:.4f} mm: identical {same}", flush=True)
        flat = {n: {k: v for k, v in m.items() if k != "coverage_by_gap"} for n, m in row.items()}
        out["conditions"][cond] = {"identical": same, **flat}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("out")
    ap.add_argument("ckpts", nargs="+")
    ap.add_argument("--subset", default="c1,c6,b2")
    ap.add_argument("--traces", type=int, default=5)
    ap.add_argument("--subset-traces", type=int, default=2)
    ap.add_argument("--no-needle", action="store_true", help="skip Needle_Passing for the subset checkpoints")
    ap.add_argument("--subset-only", action="store_true", help="the first checkpoint on the subset too")
    ap.add_argument("--no-dv-check", action="store_true", help="skip the damped-velocity check")
    args = ap.parse_args()
    kt = split_by_user(load_task(args.root, "Knot_Tying"))
    np_test = split_by_user(load_task(args.root, "Needle_Passing")).test
    results: dict = {} if args.no_dv_check else {"damped_velocity_check": check_damped_velocity(kt)}
    for i, ckpt in enumerate(args.ckpts):
        if not Path(ckpt).is_dir():
            print(f"{ckpt}: not a directory, skipped", flush=True)
            continue
        t0 = time.time()
        est = NeuralEstimator.from_checkpoint(ckpt).fit(fit_streams(kt.train))
        before, _ = load_calibration(calibration_path(ckpt))
        after = calibrate_bound(est, kt, feedback="reference")
        same = np.allclose(before.quantiles, after.quantiles, rtol=1e-9)
        print(f"\n{ckpt}: calibrated in {time.time() - t0:.0f} s; the file's quantiles reproduced: {same}; "
              f"ref_quantiles / quantiles per bin: {np.round(after.ref_quantiles / after.quantiles, 3)}",
              flush=True)
        static = ConformalBound.from_dict({**after.to_dict(), "gamma": 0.0})
        bounds = {"static": static, "before": before, "after": after}
        full = i == 0 and not args.subset_only
        conds = list(CONDITIONS) if full else args.subset.split(",")
        seeds = range(args.traces) if full else range(args.subset_traces)
        res = {"bound_after": after.to_dict(), "bound_before": before.to_dict(), "file_quantiles_equal": same,
               "conditions": conds, "traces": len(seeds)}
        print(f"\n## {ckpt}: Knot_Tying test users E, I ({len(seeds)} traces), calibrated on KT user C"
              f"\n\n{HEAD}")
        res["knot_tying"] = rows(est, bounds, kt.test, conds, seeds)
        write_json({**results, ckpt: res}, args.out)
        if full or not args.no_needle:
            print(f"\n## {ckpt}: Needle_Passing test users, the Knot_Tying calibration ({len(seeds)} traces)"
                  f"\n\n{HEAD}")
            res["needle_passing"] = rows(est, bounds, np_test, conds, seeds)
        res["seconds"] = time.time() - t0
        results[ckpt] = res
        write_json(results, args.out)  # after each checkpoint: a long run keeps what it finished
        print(f"({res['seconds']:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
