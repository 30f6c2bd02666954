"""Summarise a `tipcast tune` study: is capacity what limits the network?

Prints the trial counts, the shipped default (trial 0) against the best trial, the five best trials, the
fANOVA importance of each searched parameter, and the best score reached at each width / depth (the
capacity knobs) — all on the study's own objective (validation user C; lower is better).

    python -m experiments tune docs/results/tune/informer docs/results/tune/tcn
    python -m experiments tune --tiny     # the committed TCN study only (seconds; the test suite)
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import optuna
from optuna.importance import FanovaImportanceEvaluator
from optuna.trial import TrialState

CAPACITY = ("d_model", "e_layers", "n_layers", "n_heads")


def summarise(folder: Path) -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(folder / 'study.db').resolve()}"
    (name,) = optuna.get_all_study_names(storage)
    st = optuna.load_study(study_name=name, storage=storage)
    done = [t for t in st.trials if t.state == TrialState.COMPLETE]
    pruned = [t for t in st.trials if t.state == TrialState.PRUNED]
    print(f"## {name}: {len(st.trials)} trials, {len(done)} complete, {len(pruned)} pruned, "
          f"{len(st.trials) - len(done) - len(pruned)} other")
    default = st.trials[0]
    print(f"default (trial 0): {default.value:.4f}  {default.params}")
    print(f"best (trial {st.best_trial.number}): {st.best_value:.4f}  {st.best_trial.params}")
    print(f"best / default: {st.best_value / default.value:.4f}")
    print("five best:")
    for t in sorted(done, key=lambda t: t.value)[:5]:
        print(f"  {t.number:3d}  {t.value:.4f}  {t.params}")
    imp = optuna.importance.get_param_importances(st, evaluator=FanovaImportanceEvaluator(seed=0))
    print("importance (fANOVA): " + ", ".join(f"{k} {v:.2f}" for k, v in imp.items()))
    for p in CAPACITY:
        by = defaultdict(list)
        for t in done:
            if p in t.params:
                by[t.params[p]].append(t.value)
        if by:
            cells = (f"{k}: {min(v):.4f} (n={len(v)})" for k, v in sorted(by.items()))
            print(f"best by {p}: " + ", ".join(cells))
    print()


RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "tune"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", type=Path, help="study folders (each with study.db); default: both "
                    "committed studies")
    ap.add_argument("--tiny", action="store_true", help="the committed TCN study only")
    args = ap.parse_args(argv)
    folders = args.folders or ([RESULTS / "tcn"] if args.tiny else [RESULTS / "informer", RESULTS / "tcn"])
    for f in folders:
        summarise(f)


if __name__ == "__main__":
    main()
