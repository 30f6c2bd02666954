"""The Informer's ablations on the protocol: each extension switched on/off, one switch away from the base.

    python benchmarks/ablations.py --data ../shared/data/jigsaws --seeds 0,1 --max-steps 800 \
        --out runs/ablations                                   # train every variant, score on the test users

Variants are ``tipcast.benchmark.profiles.ALL_ABLATIONS`` (the same ones ``tipcast benchmark`` runs) plus
the base Informer and the damped-velocity prior. Each (variant, seed) trains into OUT/<variant>_s<seed>
(resumed if present, a finished run is not retrained) and is chosen on validation user C only; then every
run is scored on ``--eval-set`` with K traces per trial and condition. Printed: the validation score each
variant was chosen by (mean over seeds; 1.0 = the prior, lower is better) and the RMSE mm on lost steps per
condition (mean over seeds), with the mean change relative to the base Informer.
``--no-eval`` / ``--no-train`` split training (e.g. two processes on disjoint ``--variants``) from scoring.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tipcast.benchmark.evaluate import iter_cells
from tipcast.benchmark.grid import train_config
from tipcast.benchmark.profiles import ALL_ABLATIONS, PROPOSED, Ablation, Profile
from tipcast.benchmark.tables import markdown
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json, write_text
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.neural.checkpoint import BEST, load_checkpoint
from tipcast.training import train

CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")
BASE = Ablation("base", "base Informer (trainer defaults)", {})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--variants", default=",".join(["base"] + [a.name for a in ALL_ABLATIONS]))
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--max-steps", type=int, default=800)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--eval-set", choices=("val", "test"), default="test")
    ap.add_argument("--traces", type=int, default=5)
    ap.add_argument("--no-train", action="store_true")
    ap.add_argument("--no-eval", action="store_true")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()

    known = {v.name: v for v in (BASE, *ALL_ABLATIONS)}
    names = [v for v in a.variants.split(",") if v]
    unknown = [v for v in names if v not in known]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; known: {sorted(known)}")
    seeds = [int(s) for s in a.seeds.split(",") if s]
    profile = Profile(name="ablations", train={"max_steps": a.max_steps, "num_threads": a.threads})
    split = split_by_user(load_or_synthesize(a.data, a.task))
    runs: dict[str, list[Path]] = {}
    for name in names:
        for seed in seeds:
            run = a.out / f"{name}_s{seed}"
            if not a.no_train:
                cfg = train_config(profile, PROPOSED, seed, None if name == "base" else known[name])
                res = train(cfg, split.train, split.val, run, resume=True, progress=True)
                print(f"{name} seed {seed}: val score {res.best_score:.4f} at step {res.best_step}/"
                      f"{res.steps}")
            if (run / BEST).is_file():
                runs.setdefault(name, []).append(run)
            else:
                print(f"skip {run}: no {BEST}")
    if a.no_eval or not runs:
        return

    torch.set_num_threads(1)
    rows: dict[str, dict] = {}
    first = next(iter(runs.values()))[0]
    p = load_checkpoint(first / BEST)["prior"]
    prior = DampedVelocity(gain=p["gain"], tau=p["tau"])
    prior.name = "prior"
    cells = iter_cells(prior, split, CONDS, traces=a.traces, eval_set=a.eval_set, progress=False)
    res = [c.metrics for c in cells]
    rows["prior"] = {"label": "damped-velocity prior alone (no training)", "val_score": 1.0,
                     "mm": {r["condition"]: r["rmse_lost_mm"] for r in res}, "seeds": 0}
    for name, dirs in runs.items():
        per_seed, scores = [], []
        for run in dirs:
            ck = load_checkpoint(run / BEST)
            scores.append(ck["best_score"])
            est = NeuralEstimator.from_checkpoint(run, name=name)
            cells = iter_cells(est, split, CONDS, traces=a.traces, eval_set=a.eval_set, progress=False)
            per_seed.append({c.metrics["condition"]: c.metrics["rmse_lost_mm"] for c in cells})
        rows[name] = {"label": known[name].label, "val_score": float(np.mean(scores)), "seeds": len(dirs),
                      "mm": {c: float(np.mean([s[c] for s in per_seed])) for c in CONDS},
                      "mm_per_seed": per_seed}
    base = rows.get("base")
    lines = []
    for name, r in rows.items():
        delta = (f"{100 * np.mean([r['mm'][c] / base['mm'][c] - 1 for c in CONDS]):+.1f} %"
                 if base is not None else "")
        mm = [f"{r['mm'][c]:.3f}" for c in CONDS]
        lines.append([name, r["label"], f"{r['val_score']:.4f}", *mm, delta])
    table = (f"Informer ablations: RMSE (mm) on lost steps, {a.eval_set} users, K={a.traces}, {a.task}, "
             f"mean over seeds {seeds}; val = validation score on user C (1 = prior, lower is better)\n"
             + markdown(["variant", "what", "val", *CONDS, "mean Δ vs base"], lines))
    print(table)
    write_json({"eval_set": a.eval_set, "task": a.task, "traces": a.traces, "seeds": seeds, "rows": rows},
               a.out / f"ablations_{a.eval_set}.json")
    write_text(table + "\n", a.out / f"ablations_{a.eval_set}.md")
    print(json.dumps({"wrote": str(a.out / f"ablations_{a.eval_set}.json")}))


if __name__ == "__main__":
    main()
