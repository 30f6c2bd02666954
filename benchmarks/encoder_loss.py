"""Ablation of the study's encoder loss on validation user C: does w_enc·L_enc help the default Informer?

    python benchmarks/encoder_loss.py --data ../shared/data/jigsaws --runs runs/encoder_loss \
        --weights 0,0.1,1.0 --seeds 0,1 --max-steps 800

Each (weight, seed) is ``TrainConfig()`` with ``objective = {"mode": "split", "w_enc": weight}`` (weight 0:
the default objective, no encoder term) and ``--max-steps``, trained on Knot_Tying's training users into
RUNS/enc_w<weight>_s<seed> (resumed there; a finished run is not retrained). Scored by the trainer's
validation score on user C only (model / prior RMSE on the lost horizon steps, mean over c1..b3; lower is
better) at the chosen checkpoint; the test users are never touched. Printed: the score per seed, mean ± sd,
and the paired change against weight 0 per seed. Keep the term only if it helps by more than the seed spread.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tipcast.benchmark.tables import markdown
from tipcast.io import write_json, write_text
from tipcast.kinematics import load_task, split_by_user
from tipcast.neural.checkpoint import BEST, LAST, load_checkpoint
from tipcast.training import TrainConfig, train


def config(weight: float, seed: int, max_steps: int, threads: int) -> TrainConfig:
    objective = {"mode": "split", "w_enc": weight} if weight > 0 else {}
    return TrainConfig().with_overrides(objective=objective, seed=seed, max_steps=max_steps,
                                        num_threads=threads)


def _finished(run: Path) -> bool:
    last = run / LAST
    return (run / BEST).is_file() and last.is_file() and load_checkpoint(last).get("stopped_by") is not None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--weights", default="0,0.1,1.0", help="w_enc values (as written: they name the runs)")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--max-steps", type=int, default=800)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    weights = [w for w in a.weights.split(",") if w]
    seeds = [int(s) for s in a.seeds.split(",") if s]
    split = None
    scores: dict[str, dict[int, float]] = {}
    for w in weights:
        for seed in seeds:
            run = a.runs / f"enc_w{w}_s{seed}"
            cfg = config(float(w), seed, a.max_steps, a.threads)
            if not _finished(run):
                split = split or split_by_user(load_task(a.data, "Knot_Tying"))
                train(cfg, split.train, split.val, run, resume=True)
            ck = load_checkpoint(run / LAST)
            if ck["config"]["objective"] != cfg.objective:
                raise SystemExit(f"{run}: trained with objective {ck['config']['objective']}, "
                                 f"expected {cfg.objective}")
            scores.setdefault(w, {})[seed] = float(ck["best_score"])
    base = scores[weights[0]]
    rows = []
    for w in weights:
        s = [scores[w][seed] for seed in seeds]
        d = [scores[w][seed] - base[seed] for seed in seeds]
        rows.append([w, *(f"{v:.4f}" for v in s), f"{np.mean(s):.4f} ± {np.std(s):.4f}",
                     f"{np.mean(d):+.4f} ± {np.std(d):.4f}"])
    text = ("Encoder loss ablation, Knot_Tying, validation user C (score = model / prior RMSE on lost "
            f"horizon steps, mean over c1..b3; lower is better), {a.max_steps} steps\n"
            + markdown(["w_enc", *(f"seed {s}" for s in seeds), "mean ± sd",
                        f"change vs w_enc={weights[0]} (paired)"], rows))
    print(text)
    write_json({"weights": weights, "seeds": seeds, "scores": scores}, a.runs / "encoder_loss.json")
    write_text(text + "\n", a.runs / "encoder_loss.md")


if __name__ == "__main__":
    main()
