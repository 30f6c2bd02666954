"""Does the bound, the governor and the combination hold at other rates? Synthetic recordings at 100, 250 and
1000 Hz (jittered per-arm clocks, one 0.5 s pause per trial: ``tipcast.kinematics.recordings.synthetic``),
imported through the tick grid like any recording, split by user as the protocol (train B D F G H, val C,
test E I), scored on c1..c6 with K traces.

Conditions per packet (one packet per tick at the rate, PROTOCOL v3) and in time (``@time``: the presets'
burst and gap lengths read as durations at 30 Hz, i.e. x rate / 30 packets).

Usage: ``PYTHONPATH=src python experiments/rates/run.py [--rates 100,250,1000] [--traces 5] [--time]``.
"""

from __future__ import annotations

import argparse
import functools
import time

from threadpoolctl import threadpool_limits

from tipcast.benchmark.evaluate import Safety, iter_cells
from tipcast.estimators import make_estimator
from tipcast.estimators.combined import CombinedEstimator
from tipcast.kinematics import split_by_user
from tipcast.kinematics.recordings.importer import ImportOptions, grid_all
from tipcast.kinematics.recordings.synthetic import synthetic_recordings
from tipcast.kinematics.synthetic import SyntheticConfig
from tipcast.network.channel import ChannelConfig
from tipcast.network.conditions import CONDITIONS, BurstGapConfig

CLASSICAL = ("hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca")
COMBINED = CLASSICAL  # no neural model here: the online combination of the six classical candidates
PACKET_CONDITIONS = ("c1", "c2", "c3", "c4", "c5", "c6")


def in_time(cid: str, rate: float) -> ChannelConfig:
    c = CONDITIONS[cid]
    s = rate / 30.0
    cfg = BurstGapConfig(c.burst_density, c.gap_density, c.burst_length * s, c.gap_length * s)
    return ChannelConfig(loss=cfg.model(), name=f"{cid}@time")


def trials_at(rate: float, per_user: int, frames: tuple[int, int], seed: int = 0) -> list:
    cfg = SyntheticConfig(min_frames=frames[0], max_frames=frames[1])  # counted at 30 Hz: 15-20 s by default
    recs = synthetic_recordings(rate, seed=seed, n_users=8, trials_per_user=per_user, jitter=0.1, pauses=1,
                                pause_s=0.5, config=cfg)
    gridded, grid_rate = grid_all(recs, ImportOptions())
    return [s.to_trial() for segs, _ in gridded for s in segs], grid_rate


def run(rate: float, traces: int, with_time: bool, per_user: int, frames: tuple[int, int]) -> None:
    t0 = time.time()
    trials, grid_rate = trials_at(rate, per_user, frames)
    split = split_by_user(trials)
    conds: list = list(PACKET_CONDITIONS)
    if with_time:
        conds += [in_time(c, grid_rate) for c in PACKET_CONDITIONS]
    names = [c if isinstance(c, str) else c.name for c in conds]
    safety = Safety(alpha=0.05, intervals=True, governor=True)
    rows: dict[str, dict[str, dict]] = {}
    timing: dict[str, float] = {}
    specs = [functools.partial(make_estimator, n) for n in CLASSICAL if n != "damped-velocity"]
    specs.append(functools.partial(CombinedEstimator, classical=COMBINED))
    jobs = [([functools.partial(make_estimator, "damped-velocity")], safety), (specs, None)]
    for spec_list, safe in jobs:
        tick = time.time()
        for cell in iter_cells(spec_list, split, conds, traces=traces, progress=False, safety=safe):
            m = cell.metrics
            cond = m["condition"]
            rows.setdefault(m["estimator"], {})[cond if isinstance(cond, str) else cond.name] = m
            timing[m["estimator"]] = time.time() - tick
    dv = rows["damped-velocity"]
    print(f"\n## {rate:g} Hz (grid {grid_rate:g} Hz; {len(trials)} segments, test users "
          f"{','.join(split.users.test)}; K={traces}; {time.time() - t0:.0f} s; "
          f"{', '.join(f'{k} {v:.0f} s' for k, v in timing.items())})")
    keys = names

    def line(label: str, values: list[str]) -> None:
        print(f"| {label} | " + " | ".join(values) + " |")

    line("condition", names)
    print("|---|" + "---|" * len(names))
    line("damped-velocity coverage_lost %", [f"{100 * dv[c]['coverage_lost']:.1f}" for c in keys])
    line("governor limit_violations", [str(dv[c]["limit_violations"]) for c in keys])
    for est, by_cond in rows.items():
        line(f"{est} rmse_lost_mm", [f"{by_cond[c]['rmse_lost_mm']:.4f}" for c in keys])
    comb = next(e for e in rows if e.startswith("combined"))
    best = [min(rows[e][c]["rmse_lost_mm"] for e in CLASSICAL) for c in keys]
    ratio = [rows[comb][c]["rmse_lost_mm"] / b for c, b in zip(keys, best, strict=True)]
    line("combined / best classical", [f"{r:.3f}" for r in ratio])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rates", default="100,250,1000")
    ap.add_argument("--traces", type=int, default=5)
    ap.add_argument("--time", action="store_true", help="also the conditions in time")
    ap.add_argument("--per-user", type=int, default=2, help="trials per user")
    ap.add_argument("--frames", default="450,600", help="trial length range, frames at 30 Hz (15-20 s)")
    args = ap.parse_args()
    with threadpool_limits(1):
        for rate in (float(r) for r in args.rates.split(",")):
            run(rate, args.traces, args.time, args.per_user, tuple(int(x) for x in args.frames.split(",")))


if __name__ == "__main__":
    main()
