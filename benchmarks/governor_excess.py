"""Where the governor's command loses accuracy on lost steps, and why (issue 11, the ≤ 5 % target).

Damped velocity (fitted on the training streams), its bound calibrated on validation user C, the governor with
the training users' limits; test users E, I, the given trace seeds. The excess of the command's squared
lost-step error over the raw estimate's is split by what the arm was doing:

- *fast truth*: the surgeon's own tool moved farther in one tick than ε_sync (the training users' p99.9 step)
  within the last 10 ticks — a command that may never step farther cannot follow, by construction;
- *lag carried in*: not that, but at the outage's last received tick the command was still off the packet
  (a rejoin after the previous outage not finished when the next began);
- *other*.

Usage: ``python benchmarks/governor_excess.py --data ../shared/data/jigsaws [--conditions c3,c6]
[--seeds 0,1]``
"""

from __future__ import annotations

import argparse

import numpy as np

from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics import load_task, split_by_user
from tipcast.network.stream import frames_since_received
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.calibration import calibrate_bound
from tipcast.safety.evaluate import run_safety
from tipcast.safety.governor import Governor, Limits
from tipcast.safety.shadow import arm_norms

CATEGORIES = ("fast truth (≤ 10 ticks before)", "lag carried into the outage", "other")


def categories(truth: np.ndarray, command: np.ndarray, estimate: np.ndarray, k: np.ndarray,
               step: np.ndarray) -> np.ndarray:
    """(T, 2) category index per tick and arm (``CATEGORIES``)."""
    tstep = np.zeros((len(truth), 2))
    tstep[1:] = arm_norms(np.diff(truth, axis=0))
    fast = tstep > step
    recent = fast.copy()
    for lag in range(1, 11):
        recent[lag:] |= fast[:-lag]
    off = arm_norms(command - estimate)
    lagging = np.zeros_like(fast)
    last = np.zeros(2)
    for t in range(len(k)):
        if k[t] == 0:
            last = off[t]
        lagging[t] = last > 1e-6
    return np.where(recent, 0, np.where(lagging, 1, 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--conditions", default="c1,c2,c3,c4,c5,c6")
    ap.add_argument("--seeds", default="0,1,2,3,4")
    a = ap.parse_args()
    split = split_by_user(load_task(a.data, a.task))
    est = DampedVelocity().fit(fit_streams(split.train))
    bound = calibrate_bound(est, split)
    limits = Limits.from_trials(split.train)
    step = np.minimum(limits.step, limits.speed / 30.0)
    seeds = [int(s) for s in a.seeds.split(",")]
    eps = np.round(step * 1e3, 2)
    print(f"{a.task}, damped velocity, test users, seeds {seeds}; ε_sync per arm {eps} mm\n")
    print("| cond | cmd/raw lost RMSE | " + " | ".join(f"excess share: {c}" for c in CATEGORIES) + " |")
    print("|---|---|" + "---|" * len(CATEGORIES))
    for cond in a.conditions.split(","):
        raw2 = cmd2 = 0.0
        excess = np.zeros(len(CATEGORIES))
        for s in make_streams(split.test, cond, seeds):
            tr = run_safety(s, est, bound, Governor(limits))
            k = frames_since_received(s.received)
            ce, re = arm_norms(tr.command - s.truth), arm_norms(tr.estimate - s.truth)
            cat = categories(s.truth, tr.command, tr.estimate, k, step)
            lost = np.repeat((k >= 1)[:, None], 2, axis=1)
            d = ce**2 - re**2
            for i in range(len(CATEGORIES)):
                excess[i] += d[lost & (cat == i)].sum()
            raw2 += (re[lost] ** 2).sum()
            cmd2 += (ce[lost] ** 2).sum()
        shares = excess / max(cmd2 - raw2, 1e-30)
        print(f"| {cond} | {np.sqrt(cmd2 / raw2):.3f} | " + " | ".join(f"{x:.2f}" for x in shares) + " |")


if __name__ == "__main__":
    main()
