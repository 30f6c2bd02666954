"""Print facts about a kinematics data set (real JIGSAWS or the synthetic generator), to compare the two.

    python -m experiments data_facts --data ../shared/data/jigsaws [--task Knot_Tying]
    python -m experiments data_facts --synthetic [--seed 0]
    python -m experiments data_facts --tiny          # two synthetic users, one trial each (the test suite)
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from math import comb

import numpy as np
from scipy.spatial.transform import Rotation

from tipcast.kinematics import FRAME_RATE_HZ, Trial, field, load_task

ARMS = ("psm_left", "psm_right", "master_left", "master_right")


def frozen_runs(x: np.ndarray, min_run: int = 30) -> list[int]:
    """Lengths of stretches where the row x[t] is bit-identical to x[t-1] for >= min_run frames."""
    same = np.all(x[1:] == x[:-1], axis=1)
    runs, n = [], 0
    for s in same:
        if s:
            n += 1
        else:
            if n + 1 >= min_run:
                runs.append(n + 1)
            n = 0
    if n + 1 >= min_run:
        runs.append(n + 1)
    return runs


def facts(trials: list[Trial]) -> None:
    users = Counter(t.user for t in trials)
    lengths = np.array([len(t) for t in trials])
    starts = np.concatenate([[0], np.cumsum(lengths)])  # trial boundaries in the pooled arrays
    print(f"trials: {len(trials)}  frames: {lengths.sum()}  per user: {dict(sorted(users.items()))}")
    print(f"length: min {lengths.min()}  median {int(np.median(lengths))}  max {lengths.max()}")
    for arm in ARMS:
        pos = np.concatenate([t.frames[:, field(arm, "position")] for t in trials])
        vel = [t.frames[:, field(arm, "linear_velocity")] for t in trials]
        diff = [np.gradient(t.frames[:, field(arm, "position")], axis=0) * FRAME_RATE_HZ for t in trials]
        d, v = np.concatenate(diff), np.concatenate(vel)
        speed = np.linalg.norm(d, axis=1) * 100  # cm/s
        gain = np.sum(v * d, axis=0) / np.sum(d * d, axis=0)  # per axis, least squares v ~ gain * d
        corr = [np.corrcoef(v[:, k], d[:, k])[0, 1] for k in range(3)]
        grip = np.concatenate([t.frames[:, field(arm, "gripper")] for t in trials])
        rot = np.concatenate([t.frames[:, field(arm, "rotation")] for t in trials]).reshape(-1, 3, 3)
        orth = np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max()
        runs = [r for t in trials for r in frozen_runs(t.frames[:, field(arm, "position")])]
        print(f"\n[{arm}]")
        print(f"  position mean (m): {np.round(pos.mean(0), 4)}  std (m): {np.round(pos.std(0), 4)}"
              f"  |pos| max {np.abs(pos).max():.3f}")
        print(f"  speed cm/s p5/p25/p50/p75/p95/p99: "
              f"{np.round(np.percentile(speed, [5, 25, 50, 75, 95, 99]), 2)}")
        print(f"  velocity column vs 30 Hz position difference: gain {np.round(gain, 3)}  "
              f"corr {np.round(corr, 3)}")
        print(f"  gripper range [{grip.min():.2f}, {grip.max():.2f}] "
              f"mean {grip.mean():.2f} std {grip.std():.2f}")
        q, _, vt = np.linalg.svd(rot)  # nearest rotation (real matrices are orthonormal to ~1e-3)
        r = Rotation.from_matrix(q @ vt)
        rate = np.concatenate([(r[a + 1:b] * r[a:b - 1].inv()).magnitude() * FRAME_RATE_HZ
                               for a, b in zip(starts[:-1], starts[1:], strict=True)])
        print(f"  rotation max |R R^T - I|: {orth:.2e}  rotation rate rad/s p50/p95/p99: "
              f"{np.round(np.percentile(rate, [50, 95, 99]), 2)}")
        print(f"  frozen stretches (>=30 identical frames): {len(runs)}  frames {sum(runs)} "
              f"({100 * sum(runs) / lengths.sum():.1f} %)  longest {max(runs, default=0)}")
        # white measurement noise of variance s² gives Var(Δⁿp) = C(2n, n)·s²: an RMS of the n-th
        # differences that grows with n is its signature, and the implied s is the noise floor
        pos_t = [t.frames[:, field(arm, "position")] for t in trials]
        for n in (2, 3, 4):
            dn = np.concatenate([np.diff(p, n=n, axis=0) for p in pos_t])
            rms = np.sqrt((dn**2).mean(0))
            print(f"  order-{n} position differences RMS (mm): {np.round(1e3 * rms, 3)}  implied white-noise "
                  f"sigma (mm): {np.round(1e3 * rms / np.sqrt(comb(2 * n, n)), 3)}")
    # Motion scale: PSM step size over master step size, per side.
    for side in ("left", "right"):
        dp = np.concatenate([np.diff(t.frames[:, field(f"psm_{side}", "position")], axis=0)
                             for t in trials])
        dm = np.concatenate([np.diff(t.frames[:, field(f"master_{side}", "position")], axis=0)
                             for t in trials])
        scale = np.sum(dp * dm) / np.sum(dm * dm)
        print(f"\nPSM/master displacement scale ({side}): least squares {scale:.3f}  "
              f"std ratio {np.round(dp.std(0) / dm.std(0), 3)}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", help="JIGSAWS root (folder holding <task>/)")
    parser.add_argument("--task", default="Knot_Tying")
    parser.add_argument("--synthetic", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tiny", action="store_true", help="two synthetic users, one trial each (seconds)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    if args.tiny:
        from tipcast.kinematics import synthetic_task
        trials = synthetic_task(seed=args.seed, n_users=2, trials_per_user=1)
        print(f"== synthetic_task(seed={args.seed}, n_users=2, trials_per_user=1)")
    elif args.synthetic or not args.data:
        from tipcast.kinematics import synthetic_task
        trials = synthetic_task(seed=args.seed)
        print(f"== synthetic_task(seed={args.seed}) in {time.perf_counter() - t0:.2f} s")
    else:
        trials = load_task(args.data, args.task)
        print(f"== load_task({args.data!r}, {args.task!r}) in {time.perf_counter() - t0:.2f} s")
    facts(trials)


if __name__ == "__main__":
    main()
