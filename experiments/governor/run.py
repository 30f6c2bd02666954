"""Where the governor's command loses accuracy on lost steps, and why (issue 11, the ≤ 5 % target).

Damped velocity (fitted on the training streams), its bound calibrated on validation user C, the governor with
the training users' limits; test users E, I, the given trace seeds. The excess of the command's squared
lost-step error over the raw estimate's is split by what the arm was doing:

- *fast truth*: the surgeon's own tool moved farther in one tick than ε_sync (the training users' p99.9 step)
  within the last 10 ticks — a command that may never step farther cannot follow, by construction;
- *lag carried in*: not that, but at the outage's last received tick the command was still off the packet
  (a rejoin after the previous outage not finished when the next began);
- *other*.

Then a counterfactual that splits the excess by mechanism: the same governor on the same estimates and radii,
but allowed to snap to the packet at the first received tick after each outage ("free rejoin": it restarts
there, at rest). What it removes is the lag of closing the jump that the estimate's own error makes when a
packet returns; what is left is the lag of following the estimate's fast steps (predicted or received).

Beside it, a floor: the same governor fed the *truth* at every tick (a perfect estimator, every packet
in) lags only where the surgeon steps farther than ε_sync; its error on the condition's lost steps, added in
quadrature to the raw estimate's, gives √(1 + lag²/raw²), about what any command held to steps ≤ ε_sync costs
on those ticks even when it follows perfectly (the pursuit is greedy, so this is an estimate, not a proof).

Usage: ``python -m experiments governor --data ../shared/data/jigsaws [--conditions c3,c6] [--seeds 0,1]``;
``python -m experiments governor --tiny``: synthetic data, one condition, one trace (seconds; the test suite).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from tipcast.benchmark.evaluate import command_traces
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics import Trial, load_task, split_by_user, synthetic_task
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


def truth_lag(truth: np.ndarray, limits: Limits) -> np.ndarray:
    """(T, 2) distance of the governor's command from the truth when it is fed the truth at every tick."""
    T = len(truth)
    cmd = command_traces([truth], [np.zeros((T, 2))], [np.ones(T, bool)], limits, math.inf)[0].command
    return arm_norms(cmd - truth)


def free_rejoin(estimate: np.ndarray, radius: np.ndarray, k: np.ndarray, limits: Limits) -> np.ndarray:
    """(T, 6) the governor's command when it may snap to the packet at the first received tick after an
    outage (it restarts there); the same limits everywhere else."""
    gov = Governor(limits)
    out = np.empty_like(estimate)
    for t in range(len(k)):
        if k[t] == 0 and t > 0 and k[t - 1] >= 1:
            gov.reset()
        out[t] = gov.step(estimate[t], radius[t], bool(k[t] == 0))[0]
    return out


def tiny_trials(frames: int = 300) -> list[Trial]:
    """One short synthetic trial per user B..I (every split non-empty)."""
    return [Trial(name=t.name, task=t.task, user=t.user, frames=t.frames[:frames].copy())
            for t in synthetic_task(seed=0, n_users=8, trials_per_user=1)]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--conditions", default="c1,c2,c3,c4,c5,c6")
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--tiny", action="store_true", help="synthetic data, c3, one trace, one calibration seed")
    a = ap.parse_args(argv)
    if a.tiny:
        a.conditions, a.seeds, a.task = "c3", "0", "Synthetic"
    split = split_by_user(tiny_trials() if a.tiny else load_task(a.data, a.task))
    est = DampedVelocity().fit(fit_streams(split.train))
    bound = calibrate_bound(est, split, seeds=(100,)) if a.tiny else calibrate_bound(est, split)
    limits = Limits.from_trials(split.train)
    step = np.minimum(limits.step, limits.speed / 30.0)
    seeds = [int(s) for s in a.seeds.split(",")]
    eps = np.round(step * 1e3, 2)
    print(f"{a.task}, damped velocity, test users, seeds {seeds}; ε_sync per arm {eps} mm\n")
    print("| cond | cmd/raw lost RMSE | " + " | ".join(f"excess share: {c}" for c in CATEGORIES)
          + " | cmd/raw, free rejoin | excess share: closing the jump at rejoin"
          + " | truth follower's lag RMS, lost steps (mm) | floor √(1 + lag²/raw²) |")
    print("|---|---|" + "---|" * len(CATEGORIES) + "---|---|---|---|")
    for cond in a.conditions.split(","):
        raw2 = cmd2 = lag2 = free2 = 0.0
        n = 0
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
            lag2 += (truth_lag(s.truth, limits)[lost] ** 2).sum()
            free = free_rejoin(tr.estimate, tr.radius, k, limits)
            free2 += (arm_norms(free - s.truth)[lost] ** 2).sum()
            cmd2 += (ce[lost] ** 2).sum()
            n += int(lost.sum())
        shares = excess / max(cmd2 - raw2, 1e-30)
        print(f"| {cond} | {np.sqrt(cmd2 / raw2):.3f} | " + " | ".join(f"{x:.2f}" for x in shares)
              + f" | {np.sqrt(free2 / raw2):.3f} | {(cmd2 - free2) / max(cmd2 - raw2, 1e-30):.2f}"
              + f" | {1e3 * np.sqrt(lag2 / n):.3f} | {np.sqrt(1 + lag2 / raw2):.3f} |")


if __name__ == "__main__":
    main()
