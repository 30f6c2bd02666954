"""θ now or θ at the anchor, and the radius's growth ρ, on every user that is not a test user (issue 11, b2).

``bound_anchor_theta.py`` compared the online update's two checks on validation user C alone, and the burst
conditions' coverage on ten of C's traces scatters by about a point. This runs the same comparison on six
users: C and the five training users B, D, F, G, H (never the test users E, I). The estimator is damped
velocity, fitted on Knot_Tying's training users (two parameters: scoring it on those users flatters it
negligibly, and its bound adapts from its own shadows anyway); it is calibrated as shipped on Knot_Tying
C's traces 100-104 and scored on each user's traces 105-109 of Knot_Tying and of Needle_Passing, every
condition, for each variant (check at θ now / at the anchor's θ; ρ). Each variant is recalibrated on C.

    PYTHONPATH=src python benchmarks/bound_anchor_theta_users.py --data ../shared/data/jigsaws --rho 0.75,0.5

Prints per (task, user, condition) coverage, then per condition the mean over users, the cells outside
94-96 %, Σ|coverage − 95| and the mean radius against the shipped variant's.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch

from tipcast.benchmark.evaluate import Safety, bound_inputs, safety_columns
from tipcast.estimators import make_estimator
from tipcast.kinematics import load_task, split_by_user
from tipcast.network import CONDITIONS
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety import ConformalBound
from tipcast.safety.bounds import DEFAULT_POWER
from tipcast.safety.calibration import CAL_SEEDS, reference
from tipcast.safety.conformal import calibrate

SCORE_SEEDS = list(range(105, 110))
USERS = ("B", "C", "D", "F", "G", "H")  # every user but the protocol's test users E, I


Variant = tuple[str, bool, float, tuple[float, ...]]


def variants(rhos: list[float], betas: list[tuple[float, ...]]) -> list[Variant]:
    """(label, theta_at_anchor, ρ, β per bin); the first is the shipped bound. ``betas``: β of the last
    bins (16-20, 21-30, 31+ for three numbers), each tried with θ now and at the anchor."""
    out: list[Variant] = [("now ρ=0.75", False, 0.75, DEFAULT_POWER),
                          ("anchor ρ=0.75", True, 0.75, DEFAULT_POWER)]
    out += [(f"anchor ρ={r:g}", True, r, DEFAULT_POWER) for r in rhos if r != 0.75]
    for b in betas:
        power = DEFAULT_POWER[: len(DEFAULT_POWER) - len(b)] + b
        tag = "/".join(f"{x:g}" for x in b)
        out += [(f"now β={tag}", False, 0.75, power), (f"anchor β={tag}", True, 0.75, power)]
    return out


def score_user(job: tuple[str, str, str, list[Variant], list[str]]) -> list[tuple]:
    data, task, user, specs, conditions = job
    torch.set_num_threads(1)
    kt = split_by_user(load_task(data, "Knot_Tying"))
    est = make_estimator("damped-velocity").fit(fit_streams(kt.train))
    ref = reference(kt)
    cal = [s for c in CONDITIONS for s in make_streams(kt.val, c, CAL_SEEDS)]
    bounds = {label: calibrate(ConformalBound(ref.gain_, ref.tau_, k_power=rho, theta_at_anchor=at,
                                              power=power), cal, est)
              for label, at, rho, power in specs}
    trials = [t for t in load_task(data, task) if t.user == user]
    rows = []
    if not trials:
        return rows
    for cond in conditions:
        streams = make_streams(trials, cond, SCORE_SEEDS)
        estimates = [est.estimate(s) for s in streams]
        inputs = bound_inputs(est, streams, next(iter(bounds.values())))  # the same tables for every variant
        for label, b in bounds.items():
            cols, _ = safety_columns(streams, estimates, b, Safety(alpha=b.alpha), None, None, inputs)
            rows.append((task, user, cond, label, 100 * cols["coverage_lost"], cols["radius_mean_mm"],
                         cols["radius_mean_mm"] / cols["oracle_radius_mm"]))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--rho", default="0.75", help="ρ values to try with θ at the anchor (comma list)")
    ap.add_argument("--betas", default="", help="β of the last bins to try, e.g. '0.2,0.2,0;0,0,0'")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    specs = variants([float(r) for r in a.rho.split(",")],
                     [tuple(float(x) for x in b.split(",")) for b in a.betas.split(";") if b])
    conds = a.conditions.split(",")
    jobs = [(a.data, task, u, specs, conds) for task in ("Knot_Tying", "Needle_Passing") for u in USERS]
    rows = []
    with ProcessPoolExecutor(a.workers) as pool:
        for part in pool.map(score_user, jobs):
            rows += part
            if part:
                print(f"done {part[0][0]} {part[0][1]}", flush=True)
    report(rows, [v[0] for v in specs], conds)


def report(rows: list[tuple], labels: list[str], conds: list[str]) -> None:
    """Per cell "coverage (radius / oracle)"; per task and condition the mean over users; the totals."""
    cell = {(t, u, c, lab): (cov, rad, ratio) for t, u, c, lab, cov, rad, ratio in rows}
    keys = sorted({(t, u, c) for t, u, c, *_ in rows}, key=lambda k: (k[0], k[1], conds.index(k[2])))
    print("\n| task | user | condition | " + " | ".join(labels) + " |")
    print("|---|---|---|" + "---|" * len(labels))
    for t, u, c in keys:
        got = [cell[(t, u, c, lab)] for lab in labels]
        text = " | ".join(f"{cov:.2f} ({ratio:.2f})" for cov, _, ratio in got)
        print(f"| {t} | {u} | {c} | {text} |")
    for task in ("Knot_Tying", "Needle_Passing"):
        print(f"\n{task}, mean over users: coverage (cells outside 94-96 %), radius / shipped, "
              "radius / oracle [cells > 1.1]")
        print("| condition | " + " | ".join(labels) + " |")
        print("|---|" + "---|" * len(labels))
        for c in conds:
            us = [u for (t, u, cc) in keys if t == task and cc == c]
            parts = []
            for lab in labels:
                got = [cell[(task, u, c, lab)] for u in us]
                cov, rad, ratio = (np.array(x) for x in zip(*got, strict=True))
                base = np.array([cell[(task, u, c, labels[0])][1] for u in us])
                out = int(np.sum((cov < 94) | (cov > 96)))
                parts.append(f"{cov.mean():.2f} ({out}) ×{np.mean(rad / base):.3f} "
                             f"{ratio.mean():.3f} [{int(np.sum(ratio > 1.1))}]")
            print(f"| {c} | " + " | ".join(parts) + " |")
        for lab in labels:
            cov, _, ratio = (np.array(x) for x in
                             zip(*(cell[(task, u, c, lab)] for (t, u, c) in keys if t == task), strict=True))
            off, wide = (cov < 94) | (cov > 96), ratio > 1.1
            print(f"{task} {lab}: Σ|cov − 95| {np.abs(cov - 95).sum():.2f} over {len(cov)} cells; outside "
                  f"94-96 % {int(off.sum())}, radius > 1.1 × oracle {int(wide.sum())}, "
                  f"either {int((off | wide).sum())}")


if __name__ == "__main__":
    main()
