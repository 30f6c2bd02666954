"""Would a more cautious command during outages cost less at the rejoin? (issue 11, the ≤ 5 % target; user C)

The governor's extra lost-step error on c3..c6 is closing the jump a returning packet reveals
(``governor_excess.py``). A command that follows a shrunk forecast during an outage,
anchor + λ·(estimate − anchor), makes smaller excursions when the forecast is wrong and so has smaller jumps
to close, but it is farther off when the forecast is right. This measures the trade on validation user C only
(damped velocity fitted on the training users, its bound calibrated as shipped on C's traces 100-104, the
training users' limits; scored on C's traces 105-109): the command's lost-step RMSE over the raw (unshrunk)
estimate's, per λ.

    PYTHONPATH=src python benchmarks/governor_shrink.py --data ../shared/data/jigsaws [--lambdas 1,0.9,0.8]
"""

from __future__ import annotations

import argparse

import numpy as np

from tipcast.benchmark.evaluate import command_traces
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.kinematics import load_task, split_by_user
from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import last_received_index
from tipcast.protocol.streams import fit_streams, make_streams
from tipcast.safety.calibration import calibrate_bound
from tipcast.safety.evaluate import run_safety
from tipcast.safety.governor import Limits
from tipcast.safety.shadow import arm_norms

SEEDS = list(range(105, 110))
R_MAX = 0.025  # the governor's default r_max (m), as shipped


def shrunk(estimate: np.ndarray, frames: np.ndarray, received: np.ndarray, lam: float) -> np.ndarray:
    """The estimate with each lost tick's forecast pulled towards its anchor: anchor + λ·(est − anchor)."""
    last = last_received_index(received)
    lost = ~received & (last >= 0)
    out = estimate.copy()
    anchor = frames[last[lost]][:, SCHEMA.psm_position]
    out[lost] = anchor + lam * (estimate[lost] - anchor)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="../shared/data/jigsaws")
    ap.add_argument("--conditions", default="c1,c2,c3,c4,c5,c6")
    ap.add_argument("--lambdas", default="1,0.95,0.9,0.8")
    a = ap.parse_args()
    split = split_by_user(load_task(a.data, "Knot_Tying"))
    est = DampedVelocity().fit(fit_streams(split.train))
    bound = calibrate_bound(est, split)
    limits = Limits.from_trials(split.train)
    lams = [float(x) for x in a.lambdas.split(",")]
    print("Knot_Tying user C, traces 105-109, damped velocity: command / raw lost-step RMSE, per λ\n")
    print("| cond | " + " | ".join(f"λ = {x:g}" for x in lams) + " |")
    print("|---|" + "---|" * len(lams))
    for cond in a.conditions.split(","):
        raw2, cmd2 = 0.0, np.zeros(len(lams))
        for s in make_streams(split.val, cond, SEEDS):
            tr = run_safety(s, est, bound)
            rec = np.asarray(tr.received, bool)
            lost = np.repeat((~rec & (last_received_index(rec) >= 0))[:, None], 2, axis=1)
            raw2 += (arm_norms(tr.estimate - s.truth)[lost] ** 2).sum()
            for i, lam in enumerate(lams):
                target = shrunk(tr.estimate, s.trial.frames, rec, lam)
                cmd = command_traces([target], [tr.radius], [rec], limits, R_MAX)[0].command
                cmd2[i] += (arm_norms(cmd - s.truth)[lost] ** 2).sum()
        print(f"| {cond} | " + " | ".join(f"{np.sqrt(c / raw2):.3f}" for c in cmd2) + " |", flush=True)


if __name__ == "__main__":
    main()
