"""``tipcast evaluate``: score estimators on the protocol (thin: the work is in benchmark.evaluate)."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.main import app

ALL_ESTIMATORS = "hold-last,linear,velocity,damped-velocity,kalman-cv,kalman-ca"
ALL_CONDITIONS = "c1,c2,c3,c4,c5,c6,b1,b2,b3"


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


@app.command("evaluate")
def evaluate_command(
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root (holding <task>/); default: built-in "
                                              "synthetic data")] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    estimators: Annotated[str, typer.Option(help="comma-separated registry names")] = ALL_ESTIMATORS,
    conditions: Annotated[str, typer.Option(help="comma-separated preset ids or tc-style strings "
                                            "(separate tc strings with ';')")] = ALL_CONDITIONS,
    traces: Annotated[int, typer.Option(help="loss traces per test trial (seeds 0..K-1), pooled")] = 5,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the results as JSON here")] = None,
    save_predictions: Annotated[Path | None, typer.Option(help="write one .npz per (estimator, condition, "
                                                          "trial, trace) here")] = None,
    out: Annotated[Path | None, typer.Option(help="write results.json and results.md here")] = None,
    checkpoint: Annotated[list[Path] | None, typer.Option(
        help="a `tipcast train` run directory (or .pt): also score its neural model (repeatable)")] = None,
) -> None:
    """Fit each estimator on the training users, score it on the test users under each condition."""
    from tipcast.benchmark.evaluate import iter_cells, report_markdown
    from tipcast.benchmark.evaluate import save_predictions as save_cell_predictions
    from tipcast.estimators import make_estimator
    from tipcast.io import write_json, write_text
    from tipcast.kinematics import load_or_synthesize, split_by_user
    from tipcast.protocol.streams import FIT_CONDITIONS

    names = _names(estimators)
    conds = [c.strip() for c in conditions.split(";")] if ";" in conditions else _names(conditions)
    trials = load_or_synthesize(data, task)
    split = split_by_user(trials)
    specs = [functools.partial(make_estimator, n) for n in names]
    for n in names:  # fail before any work on a typo
        make_estimator(n)
    if checkpoint:
        from tipcast.estimators.neural import NeuralEstimator

        specs += [NeuralEstimator.from_checkpoint(c) for c in checkpoint]
    results = []
    for cell in iter_cells(specs, split, conds, traces=traces):  # one cell's estimates in memory at a time
        if save_predictions is not None:
            save_cell_predictions(save_predictions, [cell])
        results.append(cell.metrics)

    doc = {
        "command": "tipcast " + " ".join(sys.argv[1:]),
        "data": "synthetic" if data is None else str(data),
        "task": task if data is not None else "synthetic",
        "split": {part: list(getattr(split.users, part)) for part in ("train", "val", "test")},
        "fit_conditions": list(FIT_CONDITIONS),
        "traces": traces,
        "results": results,
    }
    report = report_markdown(results)
    typer.echo(report)
    if json_path is not None:
        write_json(doc, json_path)
    if out is not None:
        write_json(doc, out / "results.json")
        write_text(f"`{doc['command']}` (data: {doc['data']})\n\n{report}\n", out / "results.md")
        typer.echo(f"wrote {out / 'results.json'} and {out / 'results.md'}")
