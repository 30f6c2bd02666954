"""Train (or resume) neural estimators and score them beside the classical baselines; print the table.

    python benchmarks/neural.py --data ../shared/data/jigsaws --eval-set val  --models informer,gru \
        --seeds 0 --max-minutes 10 --out runs/neural                      # while tuning (user C)
    python benchmarks/neural.py --data ../shared/data/jigsaws --eval-set test \
        --models informer,lstm,gru,rnn,tcn,transformer --seeds 0,1,2 --out runs/neural   # config fixed

Each (model, seed) trains into OUT/<model>_s<seed> (resumed if present: a finished run is not retrained),
chosen on validation user C only. Then every run and every classical estimator is scored on the chosen
set with K = 5 traces per trial and condition (seeds 0..4, pooled) through ``tipcast.benchmark.evaluate``.
Printed: RMSE mm on lost steps per condition (mean ± std over seeds), the best classical estimator of each
condition, and each model's ratio to it (goal: Informer <= 0.8 on every condition).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tipcast.benchmark.evaluate import iter_cells
from tipcast.benchmark.tables import markdown
from tipcast.estimators import make_estimator
from tipcast.estimators.extrapolation import DampedVelocity
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json, write_text
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.neural.checkpoint import BEST, load_checkpoint
from tipcast.training import TrainConfig, train

CLASSICAL = ("hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca")
CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--models", default="informer")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--config", type=Path, default=None, help="TrainConfig JSON/TOML (model is overridden)")
    ap.add_argument("--max-minutes", type=float, default=None)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--eval-set", choices=("val", "test"), default="val")
    ap.add_argument("--traces", type=int, default=5)
    ap.add_argument("--conditions", default=",".join(CONDS))
    ap.add_argument("--classical", default=",".join(CLASSICAL))
    ap.add_argument("--no-train", action="store_true", help="only score existing runs")
    ap.add_argument("--no-eval", action="store_true", help="only train (e.g. two trainings in parallel)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()

    conds = [c for c in a.conditions.split(",") if c]
    split = split_by_user(load_or_synthesize(a.data, a.task))
    base = TrainConfig.load(a.config) if a.config else TrainConfig()
    runs: list[tuple[str, int, Path]] = []
    for model in [m for m in a.models.split(",") if m]:
        for seed in [int(s) for s in a.seeds.split(",") if s]:
            run = a.out / f"{model}_s{seed}"
            if a.no_train and not (run / BEST).is_file():
                print(f"skip {run}: no {BEST}")
                continue
            if not a.no_train:
                cfg = base.with_overrides(model=model, seed=seed, max_minutes=a.max_minutes,
                                          max_steps=a.max_steps, num_threads=a.threads)
                t0 = time.perf_counter()
                res = train(cfg, split.train, split.val, run, resume=True, progress=True)
                print(f"{model} seed {seed}: val score {res.best_score:.4f} at step {res.best_step}/"
                      f"{res.steps}, {(time.perf_counter() - t0) / 60:.1f} min this call, "
                      f"{res.steps_per_s:.2f} steps/s")
            runs.append((model, seed, run))

    if a.no_eval:
        return
    torch.set_num_threads(1)
    classical = [make_estimator(n) for n in a.classical.split(",") if n]
    if runs:  # the neural models' prior alone (damped velocity with g, τ fitted on all training conditions)
        p = load_checkpoint(runs[0][2] / BEST)["prior"]
        prior = DampedVelocity(gain=p["gain"], tau=p["tau"])
        prior.name = "prior (damped-velocity, g/τ fit c1..b3)"
        classical.append(prior)
    results = [c.metrics for c in iter_cells(classical, split, conds, traces=a.traces, eval_set=a.eval_set,
                                             progress=False)]
    neural = []
    for model, seed, run in runs:
        ck = load_checkpoint(run / BEST)
        est = NeuralEstimator.from_checkpoint(run, name=model)
        for cell in iter_cells(est, split, conds, traces=a.traces, eval_set=a.eval_set, progress=False):
            r = cell.metrics
            r.update(seed=seed, run=str(run), best_step=ck["best_step"], steps=ck["step"],
                     train_minutes=ck["elapsed_s"] / 60)
            neural.append(r)

    cell = {(r["estimator"], r["condition"]): r["rmse_lost_mm"] for r in results}
    best = {c: min((cell[(n, c)], n) for n in dict.fromkeys(r["estimator"] for r in results)) for c in conds}
    names = list(dict.fromkeys(r["estimator"] for r in results))
    rows = [[n, *(f"{cell[(n, c)]:.3f}" for c in conds)] for n in names]
    rows.append(["**best classical**", *(f"{best[c][0]:.3f} ({best[c][1]})" for c in conds)])
    summary = {}
    for model in dict.fromkeys(m for m, _, _ in runs):
        vals = {c: [r["rmse_lost_mm"] for r in neural if r["estimator"] == model and r["condition"] == c]
                for c in conds}
        nseed = len(vals[conds[0]])
        rows.append([f"{model} (mean ± sd, {nseed} seeds)",
                     *(f"{np.mean(vals[c]):.3f} ± {np.std(vals[c]):.3f}" for c in conds)])
        summary[model] = {c: {"mean_mm": float(np.mean(vals[c])), "sd_mm": float(np.std(vals[c])),
                              "ratio_to_best_classical": float(np.mean(vals[c]) / best[c][0])} for c in conds}
    ratios = [[model, *(f"{s[c]['ratio_to_best_classical']:.3f}" for c in conds)]
              for model, s in summary.items()]
    table = "\n".join([f"RMSE (mm) on lost steps, {a.eval_set} users, K={a.traces} traces, {a.task}",
                       markdown(["estimator", *conds], rows), "",
                       "Ratio to the best classical estimator of each condition (goal <= 0.80):",
                       markdown(["model", *conds], ratios)])
    print(table)
    write_json({"eval_set": a.eval_set, "task": a.task, "traces": a.traces, "classical": results,
                "neural": neural, "summary": summary,
                "best_classical": {c: {"mm": v, "estimator": n} for c, (v, n) in best.items()}},
               a.out / f"neural_{a.eval_set}.json")
    write_text(table + "\n", a.out / f"neural_{a.eval_set}.md")
    print(json.dumps({"wrote": str(a.out / f"neural_{a.eval_set}.json")}))


if __name__ == "__main__":
    main()
