"""How strongly ``combined`` should hold on to the weights it brings from validation user C (``prior_ticks``).

The combination starts every stream from the state its weight streams (user C) gave, counted by default as
the steady state of its memory (1/(1 − γ) = 1000 scored ticks at γ = 0.999), so a stream's own shadows
move it little within one trial. User C is not a typical user (the fastest in both tasks), so the weights
it teaches may not suit another surgeon. This scores, per rule and prior strength, the lost-step RMSE over
the bare network's on users the weights were not fitted on and the network was not trained on:

- ``--task Needle_Passing`` with a Knot_Tying checkpoint: the weights from Needle_Passing's user C, scored
  on Needle_Passing's *training* users (B, D, F, H; out of sample for a Knot_Tying network, and no test
  user is touched), trace seeds 1..K;
- ``--task Knot_Tying``: scored on user C itself (trace seeds 1..K, not the fitting seed 0): the check that
  a weaker prior costs nothing on the task the network knows (its training users are in sample for it).

    PYTHONPATH=src python benchmarks/combined_prior.py --data ../shared/data/jigsaws --runs runs/kt_s0 \
        --task Needle_Passing
"""

from __future__ import annotations

import torch
from combined_scoring import CONDS, paired_sse, parser, ratio

from tipcast.benchmark.tables import markdown
from tipcast.estimators.combined import combined_from_checkpoint
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.protocol.streams import fit_streams, make_streams

VARIANTS = {"hedge (default)": {}, "hedge, prior 100": {"prior_ticks": 100.0},
            "stack": {"rule": "stack"}, "stack, prior 300": {"rule": "stack", "prior_ticks": 300.0},
            "stack, prior 100": {"rule": "stack", "prior_ticks": 100.0},
            "stack, prior 30": {"rule": "stack", "prior_ticks": 30.0}}


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--task", default="Needle_Passing")
    a = ap.parse_args()
    torch.set_num_threads(1)
    split = split_by_user(load_or_synthesize(a.data, a.task))
    train, val = fit_streams(split.train), fit_streams(split.val)
    scored = split.train if a.task != "Knot_Tying" else split.val
    users = "".join(sorted({t.user for t in scored}))
    for run in [r for r in a.runs.split(",") if r]:
        ces = {n: combined_from_checkpoint(run, **kw).fit(train, weight_streams=val)
               for n, kw in VARIANTS.items()}
        rows: dict[str, list[str]] = {n: [] for n in [*ces, "damped velocity"]}
        for c in CONDS:
            sse = paired_sse(ces, make_streams(scored, c, range(1, a.traces + 1)))
            for n in rows:
                rows[n].append(ratio(sse, n))
            print(f"  {c} done", flush=True)
        print(f"\n{a.task}, weights from user C, scored on users {users} (seeds 1..{a.traces}), {run}: "
              "lost-step RMSE over the bare network's\n")
        print(markdown(["rule", *CONDS], ([n, *v] for n, v in rows.items())) + "\n", flush=True)


if __name__ == "__main__":
    main()
