"""Plain vs speed-augmented checkpoints on the test users, from committed ``tipcast evaluate`` files: each
row's ratio to the best classical estimator of each condition (the classical files score the same traces;
damped velocity is checked equal), mean and per seed over the three training seeds.

    python -m experiments training_data           # reads the committed files under docs/results/
    python -m experiments training_data --tiny    # the same (it reads files only; well under a second)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

CLASSICAL = ("hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca")
CONDS = ("c1", "c2", "c3", "c4", "c5", "c6", "b1", "b2", "b3")
RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
S, C, A = RESULTS / "safety", RESULTS / "combined", RESULTS / "augment"
FAMILIES = {
    "KT": ([f"{S}/kt_eval_head_kt_s{s}.json" for s in range(3)],
           [f"{A}/kt_eval_aug_s{s}.json" for s in range(3)], f"{S}/kt_eval_own_classical.json"),
    "NP": ([f"{S}/np_eval_head_kt_s0.json", f"{C}/np_eval_all_kt_s1.json", f"{C}/np_eval_all_kt_s2.json"],
           [f"{A}/np_eval_aug_s{s}.json" for s in range(3)], f"{C}/np_eval_classical.json"),
}


def load(path: Path) -> dict[tuple[str, str], float]:
    with open(path) as f:
        return {(r["estimator"], r["condition"]): r["rmse_lost_mm"] for r in json.load(f)["results"]}


def ratios(files: list[Path], classical: dict) -> dict[str, np.ndarray]:
    best = {c: min(classical[(e, c)] for e in CLASSICAL) for c in CONDS}
    out: dict[str, list] = {}
    for path in files:
        r = load(path)
        for c in CONDS:  # the same traces: damped velocity, where the file has it, is the classical file's
            dv = r.get(("damped-velocity", c))
            assert dv is None or abs(dv - classical[("damped-velocity", c)]) < 1e-9, (path, c)
        for e in ("informer", "combined"):
            out.setdefault(e, []).append([r[(e, c)] / best[c] for c in CONDS])
    return {e: np.array(v) for e, v in out.items()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="the same run: it only reads committed files")
    ap.parse_args(argv)
    print("| row | " + " | ".join(CONDS) + " |\n" + "|---" * (len(CONDS) + 1) + "|")
    for task, (plain, aug, classical) in FAMILIES.items():
        cl = load(classical)
        got = {"plain": ratios(plain, cl), "speed augment": ratios(aug, cl)}
        for e in ("informer", "combined"):
            for name, r in got.items():
                mean = r[e].mean(axis=0)
                print(f"| {task} {e}, {name} | " + " | ".join(f"{x:.3f}" for x in mean) + " |")
                seeds = ["/".join(f"{x:.3f}" for x in r[e][:, i]) for i in range(len(CONDS))]
                print(f"| {task} {e}, {name}, per seed | " + " | ".join(seeds) + " |")


if __name__ == "__main__":
    main()
