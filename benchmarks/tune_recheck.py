"""Is a study's best trial better than the default, or lucky? Retrain both configs with other training seeds
and score them with the study's own objective (validation user C, trace seeds ``tune.VAL_SEEDS``; lower is
better), paired by seed.

    python benchmarks/tune_recheck.py --data ../shared/data/jigsaws --study docs/results/tune/informer \\
        --seeds 1,2 --runs /tmp/recheck

The default is trial 0 of the study (``tipcast tune`` enqueues the shipped default first); the best is the
study's ``best_config.json``. Each run trains with the study's step budget (``max_steps`` of the best config).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import optuna

from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.protocol.streams import fit_streams
from tipcast.training.config import TrainConfig
from tipcast.training.trainer import train
from tipcast.training.tune import objective_streams, validation_score


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--task", default="Knot_Tying")
    ap.add_argument("--study", type=Path, required=True, help="tipcast tune --out folder")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--runs", type=Path, required=True, help="where the trainings go")
    a = ap.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(a.study / 'study.db').resolve()}"
    (name,) = optuna.get_all_study_names(storage)
    study = optuna.load_study(study_name=name, storage=storage)
    configs = {"default": TrainConfig.from_dict(study.trials[0].user_attrs["config"], source="trial 0"),
               "best": TrainConfig.load(a.study / "best_config.json")}
    split = split_by_user(load_or_synthesize(a.data, a.task))
    val_streams, prior_rmse = objective_streams(split)
    seeds = [int(s) for s in a.seeds.split(",")]
    scores: dict[str, list[float]] = {k: [] for k in configs}
    for seed in seeds:
        for label, cfg in configs.items():
            run = a.runs / f"{name}-{label}-s{seed}"
            train(cfg.with_overrides(seed=seed), split.train, split.val, run, progress=False)
            est = NeuralEstimator.from_checkpoint(run).fit(fit_streams(split.train))
            scores[label].append(validation_score(est, split, val_streams, prior_rmse))
            print(f"{name} {label} seed {seed}: {scores[label][-1]:.4f}", flush=True)
    diff = np.array(scores["best"]) - np.array(scores["default"])
    print(json.dumps({"study": name, "seeds": seeds, **scores, "best_minus_default": diff.tolist(),
                      "mean_diff": float(diff.mean())}))


if __name__ == "__main__":
    main()
