"""``combined``'s weighting rule: Hedge or per-bin least squares ("stack"), on validation user C only.

Two questions, both tasks' user C (the combination fitted as ``tipcast evaluate`` fits it: candidates on the
training users, its starting state and γ on C's weight streams, c1..c6 seed 0; scored on C's trace seeds
1..K, every condition, not the fitting seed):

1. Per k-bin, the least-squares weight on the network's correction over damped velocity,
   w = ⟨p − dv, nn − dv⟩ / ‖nn − dv‖², on C's real lost ticks and on its shadow samples: do the shadows
   see what the outages see? (1 = the network as it is, 0 = damped velocity.)
2. The lost-step RMSE of each rule over the bare network's, paired on the same streams.

    PYTHONPATH=src python benchmarks/combined_stacking.py --data ../shared/data/jigsaws --runs runs/kt_s0
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

import numpy as np
import torch
from combined_scoring import CONDS, paired_sse, parser, ratio

from tipcast.benchmark.tables import markdown
from tipcast.estimators.combined import combined_from_checkpoint
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.protocol.streams import fit_streams, make_streams

RULES = {"hedge (default)": {}, "stack γ=0.999": {"rule": "stack"},
         "stack γ fit": {"rule": "stack", "discount": None}}


def ls_weight(nn: np.ndarray, dv: np.ndarray, truth: np.ndarray) -> float:
    u, r = (nn - dv).ravel(), (truth - dv).ravel()
    return float(u @ r / (u @ u)) if len(u) and u @ u > 0 else float("nan")


def collect(got: dict[str, list], p: dict) -> None:
    """A stream's (bin, network, damped velocity, truth) at its real lost ticks and at its shadow samples."""
    got["real"].append((p["bin_lost"], p["outs"][:, 0], p["outs"][:, 1], p["truth"]))
    got["shadow"].append((p["bin"], p["tab"][:, 0], p["tab"][:, 1], p["P"][p["t"]]))


def run(task: str, a: argparse.Namespace, run_dir: Path) -> None:
    split = split_by_user(load_or_synthesize(a.data, task))
    train, val = fit_streams(split.train), fit_streams(split.val)
    ces = {name: combined_from_checkpoint(str(run_dir), **kw).fit(train, weight_streams=val)
           for name, kw in RULES.items()}
    first = next(iter(ces.values()))
    labels = [f"{lo}-{hi}" if hi > lo else str(lo) for lo, hi in first.bins_]
    print(f"\n## {task}, user C, {run_dir.name}; γ per bin (stack γ fit): "
          f"{ces['stack γ fit'].discount_.tolist()}\n", flush=True)
    weights: dict[str, list[str]] = {}
    ratios: dict[str, list[str]] = {name: [] for name in [*ces, "damped velocity"]}
    for c in CONDS:
        got: dict[str, list] = {"real": [], "shadow": []}
        sse = paired_sse(ces, make_streams(split.val, c, range(1, a.traces + 1)), partial(collect, got))
        for name in ratios:
            ratios[name].append(ratio(sse, name))
        for kind, parts in got.items():
            b, nn, dv, y = (np.concatenate(x) for x in zip(*parts, strict=True))
            weights[f"{c} {kind}"] = [f"{ls_weight(nn[b == i], dv[b == i], y[b == i]):.2f}"
                                      if (b == i).sum() >= 20 else "-" for i in range(len(labels))]
        print(f"  {c} done", flush=True)
    print("Least-squares weight on the network's correction, per k-bin (real lost ticks / shadows):\n")
    print(markdown(["condition", *labels], ([k, *v] for k, v in weights.items())))
    print("\nLost-step RMSE over the bare network's (user C, seeds 1.."f"{a.traces}):\n")
    print(markdown(["rule", *CONDS], ([n, *v] for n, v in ratios.items())) + "\n", flush=True)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--tasks", default="Knot_Tying,Needle_Passing")
    a = ap.parse_args()
    torch.set_num_threads(1)
    for r in [Path(x) for x in a.runs.split(",") if x]:
        for task in [t for t in a.tasks.split(",") if t]:
            run(task, a, r)


if __name__ == "__main__":
    main()
