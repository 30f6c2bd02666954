"""Calibrated error bounds and the safety governor on JIGSAWS, for damped velocity (issue 11).

Knot_Tying: damped velocity fitted as ``tipcast evaluate`` fits it (``fit_streams``: training users,
c1..c6, seed 0); governor limits from the training users (p99.9 step/speed/acceleration, box ± 1 cm);
bound calibrated on validation user C only (all nine conditions, trace seeds 100..104); scored on test
users E, I with the protocol's K = 5 traces (seeds 0..4), estimator → bound → governor stepped tick by tick.
Needle_Passing: the same, fitted and calibrated on that task's own users (bound only, no governor).
Also: per-tick latency of estimate + radius + governor on one thread, and the r_max trade-off on b2.

Usage: ``python benchmarks/safety_bounds.py [JIGSAWS_ROOT] [OUT_JSON]``.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

from tipcast.estimators import make_estimator
from tipcast.io import write_json
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.bounds import ConformalBound, bound_stream, calibrate
from tipcast.safety.evaluate import SafetyTrace, governor_metrics, interval_metrics, run_safety
from tipcast.safety.governor import Governor, Limits

torch.set_num_threads(1)
root = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/jigsaws"
out_path = sys.argv[2] if len(sys.argv) > 2 else None
CAL_SEEDS, TEST_SEEDS = range(100, 105), range(5)


def seed_major(trials, cond, seeds):
    """The test streams in the order a receiver running on would meet them: all trials of trace 0, then 1 ...
    (the online update carries θ from stream to stream, so the same trial is never met twice in a row)."""
    return [s for seed in seeds for s in make_streams(trials, cond, [seed])]


def fresh(bound: ConformalBound) -> ConformalBound:
    """The calibrated bound with the online update restarted (θ = 0): once per condition."""
    return ConformalBound.from_dict(bound.to_dict())
results: dict = {}


def setup(task: str):
    split = split_by_user(load_task(root, task))
    dv = make_estimator("damped-velocity").fit(fit_streams(split.train))
    cal = [s for c in CONDITIONS for s in make_streams(split.val, c, CAL_SEEDS)]
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_), cal, dv)
    return split, dv, bound


def static_coverage(dv, bound, streams) -> dict:
    static = ConformalBound.from_dict({**bound.to_dict(), "gamma": 0.0})
    trs = []
    for s in streams:
        e = dv.estimate(s)
        trs.append(SafetyTrace(e, bound_stream(static, s, e), e, np.zeros((len(s), 2))))
    return interval_metrics([s.truth for s in streams], trs, [s.received for s in streams])


def knot_tying() -> None:
    split, dv, bound = setup("Knot_Tying")
    limits = Limits.from_trials(split.train)
    results["knot_tying"] = {"fitted": dv.fitted_params(), "bound": bound.to_dict(),
                             "limits": limits.to_dict(), "rows": {}}
    print(f"## Knot_Tying, damped velocity {dv.fitted_params()}, calibrated on user C (seeds 100-104)\n")
    print("| cond | coverage (static) | coverage | radius mm | oracle mm | radius/oracle | raw lost RMSE | "
          "cmd lost RMSE | cmd/raw | cmd all RMSE | cmd max step | truth step p99.9 | violations | held | "
          "raw >5mm | cmd >5mm |")
    print("|" + "---|" * 16)
    for cond in CONDITIONS:
        streams = seed_major(split.test, cond, TEST_SEEDS)
        b = fresh(bound)
        traces = [run_safety(s, dv, b, Governor(limits)) for s in streams]
        truths, recs = [s.truth for s in streams], [s.received for s in streams]
        m = interval_metrics(truths, traces, recs)
        g = governor_metrics(truths, traces, recs, limits)
        st = static_coverage(dv, bound, streams)
        results["knot_tying"]["rows"][cond] = {**m, **g, "coverage_lost_static": st["coverage_lost"],
                                               "radius_mean_mm_static": st["radius_mean_mm"]}
        print(f"| {cond} | {100 * st['coverage_lost']:.1f} % | {100 * m['coverage_lost']:.1f} % | "
              f"{m['radius_mean_mm']:.2f} | {m['oracle_radius_mm']:.2f} | "
              f"{m['radius_mean_mm'] / m['oracle_radius_mm']:.3f} | {g['raw_rmse_lost_mm']:.3f} | "
              f"{g['cmd_rmse_lost_mm']:.3f} | {g['cmd_rmse_lost_mm'] / g['raw_rmse_lost_mm']:.3f} | "
              f"{g['cmd_rmse_all_mm']:.3f} | {g['cmd_max_step_mm']:.2f} | {g['truth_step_p999_mm']:.2f} | "
              f"{g['limit_violations']} | {100 * g['held_fraction']:.1f} % | "
              f"{100 * g['raw_lost_over_5mm']:.1f} % | {100 * g['lost_over_5mm']:.1f} % |", flush=True)
    latency(split, dv, fresh(bound), limits)
    r_max_tradeoff(split, dv, bound, limits)
    accel_tradeoff(split, dv, bound)


def accel_tradeoff(split, dv, bound) -> None:
    """What the acceleration limit costs the command on the study's conditions (seeds 0-1)."""
    print("\n| a_max quantile (seeds 0-1) | c1 | c3 | c6 (cmd / raw lost RMSE, max step mm) |\n"
          "|---|---|---|---|")
    results["accel_tradeoff"] = {}
    for q in (0.999, 0.9999, 1.0):
        limits = Limits.from_trials(split.train, accel_q=q)
        cells = []
        for cond in ("c1", "c3", "c6"):
            streams = seed_major(split.test, cond, TEST_SEEDS[:2])
            b = fresh(bound)
            traces = [run_safety(s, dv, b, Governor(limits)) for s in streams]
            g = governor_metrics([s.truth for s in streams], traces, [s.received for s in streams], limits)
            results["accel_tradeoff"][f"{q}/{cond}"] = g
            cells.append(f"{g['cmd_rmse_lost_mm'] / g['raw_rmse_lost_mm']:.3f}, {g['cmd_max_step_mm']:.2f}")
        print(f"| {q} ({limits.accel[0]:.1f}, {limits.accel[1]:.1f} m/s²) | " + " | ".join(cells)
              + " |", flush=True)


def latency(split, dv, bound, limits) -> None:
    """Per tick: estimator step + bound step + governor step, wall time on one thread (c6, one trace)."""
    s = make_streams(split.test[:2], "c6", [0])
    gov = Governor(limits)
    times = []
    for stream in s:
        dv.reset()
        bound.reset()
        gov.reset()
        frames, rec = stream.trial.frames, stream.received
        for t in range(len(stream)):
            frame = frames[t] if rec[t] else None
            t0 = time.perf_counter()
            e = dv.step(frame)
            r = bound.step(frame, e)
            gov.step(e, r, frame is not None)
            times.append(time.perf_counter() - t0)
    us = 1e6 * np.array(times)
    results["latency_us"] = {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
                             "max": float(us.max()), "ticks": len(us)}
    print(f"\nlatency per tick (estimate + radius + governor, 1 thread, c6): "
          f"p50 {np.percentile(us, 50):.0f} us, p99 {np.percentile(us, 99):.0f} us, "
          f"max {us.max():.0f} us over {len(us)} ticks")


def r_max_tradeoff(split, dv, bound, limits) -> None:
    streams = seed_major(split.test, "b2", TEST_SEEDS[:2])
    truths, recs = [s.truth for s in streams], [s.received for s in streams]
    print("\n| r_max (b2, seeds 0-1) | held | cmd lost RMSE | cmd all RMSE | cmd >5mm |\n"
          "|---|---|---|---|---|")
    results["r_max_b2"] = {}
    for r_max in (0.005, 0.01, 0.025, 0.05, np.inf):
        b = fresh(bound)
        traces = [run_safety(s, dv, b, Governor(limits, r_max=r_max)) for s in streams]
        g = governor_metrics(truths, traces, recs, limits)
        results["r_max_b2"][str(r_max)] = g
        print(f"| {1e3 * r_max:.0f} mm | {100 * g['held_fraction']:.1f} % | {g['cmd_rmse_lost_mm']:.3f} | "
              f"{g['cmd_rmse_all_mm']:.3f} | {100 * g['lost_over_5mm']:.1f} % |", flush=True)


def needle_passing() -> None:
    split, dv, bound = setup("Needle_Passing")
    results["needle_passing"] = {"fitted": dv.fitted_params(), "bound": bound.to_dict(), "rows": {}}
    print(f"\n## Needle_Passing, damped velocity {dv.fitted_params()}, calibrated on its user C\n")
    print("| cond | coverage (static) | coverage (adaptive) | radius mm | oracle mm | radius/oracle |\n"
          "|---|---|---|---|---|---|")
    for cond in CONDITIONS:
        streams = seed_major(split.test, cond, TEST_SEEDS)
        trs, b = [], fresh(bound)
        for s in streams:
            e = dv.estimate(s)
            trs.append(SafetyTrace(e, bound_stream(b, s, e), e, np.zeros((len(s), 2))))
        m = interval_metrics([s.truth for s in streams], trs, [s.received for s in streams])
        st = static_coverage(dv, bound, streams)
        results["needle_passing"]["rows"][cond] = {**m, "coverage_lost_static": st["coverage_lost"]}
        print(f"| {cond} | {100 * st['coverage_lost']:.1f} % | {100 * m['coverage_lost']:.1f} % | "
              f"{m['radius_mean_mm']:.2f} | {m['oracle_radius_mm']:.2f} | "
              f"{m['radius_mean_mm'] / m['oracle_radius_mm']:.3f} |", flush=True)


knot_tying()
needle_passing()
if out_path:
    write_json(results, out_path)
