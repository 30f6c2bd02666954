"""Do two tasks of training data help one? The default Informer trained on Knot_Tying alone vs on
Knot_Tying + Needle_Passing, scored on each task's test users as a ratio to the best classical estimator.

    python benchmarks/multitask.py --data ../shared/data/jigsaws --runs runs/multitask --seeds 0,1,2 \
        --max-steps 800 --score Knot_Tying,Needle_Passing

Arms (``TrainConfig()`` defaults, ``--max-steps``, one run per seed, trained into RUNS/<arm>_s<seed> and
resumed there, so a finished run is not retrained; ``tipcast train --task ... --out RUNS/<arm>_s<seed>``
makes the same runs):
  kt: ``--task Knot_Tying`` (training users B D F G H, validation C),
  mt: ``--task Knot_Tying,Needle_Passing`` (the training users of each, validation C of each).
Scoring, per task of ``--score`` (each one separately): the classical estimators fitted on that task's
training users, every checkpoint on the task's test users E, I with K traces per trial and condition
(seeds 0..K-1, the same traces for every estimator: a paired comparison) through
``tipcast.benchmark.evaluate``; per condition the best classical estimator (computed, not assumed) and
each run's RMSE on lost steps over it. Printed per task: the ratios (mean ± sd over seeds) of both arms and
their paired difference mt − kt (per seed, then mean ± sd). ``--score`` one task per process lets two
processes share the work; each estimator's cells are cached under RUNS, so a later call only scores what
is new.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tipcast.benchmark.evaluate import iter_cells
from tipcast.benchmark.tables import markdown
from tipcast.estimators import make_estimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json, write_text
from tipcast.kinematics import load_task, split_by_user
from tipcast.neural.checkpoint import BEST, LAST, load_checkpoint
from tipcast.training import TrainConfig, train
from tipcast.training.data import load_tasks

CLASSICAL = ("hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca")
CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")
ARMS = {"kt": ["Knot_Tying"], "mt": ["Knot_Tying", "Needle_Passing"]}


def train_missing(data: Path, runs: Path, seeds: list[int], max_steps: int, threads: int) -> None:
    """Train every (arm, seed) whose run has no finished ``best.pt`` yet (resumed from ``last.pt``)."""
    for arm, tasks in ARMS.items():
        train_trials, val_trials = load_tasks(data, tasks)
        for seed in seeds:
            run = runs / f"{arm}_s{seed}"
            if _finished(run):
                continue
            cfg = TrainConfig().with_overrides(seed=seed, max_steps=max_steps, num_threads=threads)
            res = train(cfg, train_trials, val_trials, run, resume=True)
            print(f"{arm} seed {seed}: val score {res.best_score:.4f} at step {res.best_step}")


def _finished(run: Path) -> bool:
    last = run / LAST
    return (run / BEST).is_file() and last.is_file() and load_checkpoint(last).get("stopped_by") is not None


def score_task(data: Path, task: str, runs: Path, seeds: list[int], traces: int, reverse: bool = False,
               cached_only: bool = False) -> dict:
    """RMSE on lost steps of the classical estimators and of every run on ``task``'s test users.

    Each estimator's cells are kept in RUNS/scores_<task>_K<traces>/<name>.json and reused (the traces are
    a function of (condition, trial, seed), so cells scored by separate calls stay paired); runs not
    finished yet are skipped, so scoring can start while the last runs train."""
    split = split_by_user(load_task(data, task))
    cache = runs / f"scores_{task}_K{traces}"
    names = [*CLASSICAL, *(f"{arm}_s{s}" for arm in ARMS for s in seeds)]
    cells: dict[tuple[str, str], float] = {}
    for name in reversed(names) if reverse else names:
        path = cache / f"{name}.json"
        if not path.is_file():
            if cached_only:
                print(f"skip {name}: not scored yet")
                continue
            if name in CLASSICAL:
                est = make_estimator(name)
            elif _finished(runs / name):
                est = NeuralEstimator.from_checkpoint(runs / name, name=name)
            else:
                print(f"skip {name}: not trained yet")
                continue
            write_json({c.metrics["condition"]: c.metrics["rmse_lost_mm"]
                        for c in iter_cells(est, split, CONDS, traces=traces, progress=False)}, path)
        cells.update({(name, c): v for c, v in json.loads(path.read_text()).items()})
    best = {c: min((cells[(n, c)], n) for n in CLASSICAL) for c in CONDS}
    ratio = {n: {c: cells[(n, c)] / best[c][0] for c in CONDS} for n in names[len(CLASSICAL):]
             if (n, CONDS[0]) in cells}
    return {"task": task, "traces": traces, "test_users": list(split.users.test),
            "trials": [t.name for t in split.test],
            "rmse_lost_mm": {f"{n}|{c}": v for (n, c), v in cells.items()},
            "best_classical": {c: {"mm": v, "estimator": n} for c, (v, n) in best.items()}, "ratio": ratio}


def table(res: dict, seeds: list[int]) -> str:
    ratio, best = res["ratio"], res["best_classical"]

    def ms(vals: list[float]) -> str:
        return f"{np.mean(vals):.3f} ± {np.std(vals):.3f}" if vals else "n/a"

    rows = [["best classical (mm)", *(f"{best[c]['mm']:.3f} ({best[c]['estimator']})" for c in CONDS)]]
    for arm, tasks in ARMS.items():
        have = [s for s in seeds if f"{arm}_s{s}" in ratio]
        rows.append([f"{arm}: {'+'.join(tasks)} ({len(have)} seeds)",
                     *(ms([ratio[f"{arm}_s{s}"][c] for s in have]) for c in CONDS)])
    both = [s for s in seeds if f"kt_s{s}" in ratio and f"mt_s{s}" in ratio]
    rows.append([f"mt − kt (paired, {len(both)} seeds)",
                 *(ms([ratio[f"mt_s{s}"][c] - ratio[f"kt_s{s}"][c] for s in both]) for c in CONDS)])
    head = (f"{res['task']}, test users {','.join(res['test_users'])}, K={res['traces']} traces, seeds "
            f"{','.join(map(str, seeds))}: RMSE on lost steps / best classical estimator (mean ± sd, seeds)")
    return head + "\n" + markdown(["", *CONDS], rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="JIGSAWS root (Knot_Tying/, Needle_Passing/)")
    ap.add_argument("--runs", type=Path, required=True, help="RUNS/<arm>_s<seed> run directories")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--max-steps", type=int, default=800)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--traces", type=int, default=5)
    ap.add_argument("--score", default="Knot_Tying,Needle_Passing", help="tasks to score, each separately")
    ap.add_argument("--no-train", action="store_true", help="only score existing runs")
    ap.add_argument("--reverse", action="store_true", help="score the estimators in reverse order (a second "
                    "process on the same RUNS then meets the first one halfway)")
    ap.add_argument("--cached-only", action="store_true", help="only print what RUNS holds scores of")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",") if s]
    if not (a.no_train or a.cached_only):
        train_missing(a.data, a.runs, seeds, a.max_steps, a.threads)
    torch.set_num_threads(1)
    for task in [t for t in a.score.split(",") if t]:
        res = score_task(a.data, task, a.runs, seeds, a.traces, a.reverse, a.cached_only)
        text = table(res, seeds)
        print(text + "\n")
        write_json(res, a.runs / f"multitask_{task}.json")
        write_text(text + "\n", a.runs / f"multitask_{task}.md")
        print(json.dumps({"wrote": str(a.runs / f"multitask_{task}.json")}))


if __name__ == "__main__":
    main()
