"""``tipcast evaluate``: score estimators on the protocol (thin: the work is in benchmark.evaluate)."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Annotated

import typer

from tipcast.benchmark.evaluate import Safety, iter_cells, report_markdown
from tipcast.benchmark.evaluate import save_predictions as save_cell_predictions
from tipcast.cli.app import app
from tipcast.cli.options import MAX_TRACES, bounded, condition_list, estimator_list, load_split
from tipcast.estimators import make_estimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json, write_text
from tipcast.protocol.streams import FIT_CONDITIONS
from tipcast.safety.calibration import checkpoint_calibration

ALL_ESTIMATORS = "hold-last,linear,velocity,damped-velocity,kalman-cv,kalman-ca"
ALL_CONDITIONS = "c1,c2,c3,c4,c5,c6,b1,b2,b3"


@app.command("evaluate")
def evaluate_command(
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root (holding <task>/); default: built-in "
                                              "synthetic data")] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    estimators: Annotated[str, typer.Option(help="comma-separated registry names ('' with --checkpoint: "
                                            "only the neural models)")] = ALL_ESTIMATORS,
    conditions: Annotated[str, typer.Option(help="comma-separated preset ids or tc-style strings "
                                            "(separate tc strings with ';')")] = ALL_CONDITIONS,
    traces: Annotated[int, typer.Option(min=1, help="loss traces per test trial (seeds 0..K-1), pooled")] = 5,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the results as JSON here")] = None,
    save_predictions: Annotated[Path | None, typer.Option(help="write one .npz per (estimator, condition, "
                                                          "trial, trace) here")] = None,
    out: Annotated[Path | None, typer.Option(help="write results.json and results.md here")] = None,
    checkpoint: Annotated[list[Path] | None, typer.Option(
        help="a `tipcast train` run directory (or .pt): also score its neural model (repeatable)")] = None,
    intervals: Annotated[float | None, typer.Option(
        help="add the error bound at this level (e.g. 0.95): coverage_lost, radius_mean_mm, "
             "oracle_radius_mm; calibrated on the validation user (a checkpoint's calibration.json when it "
             "has one)")] = None,
    governor: Annotated[bool, typer.Option(
        "--governor", help="add the safety governor's command-stream columns (limits from the training "
                           "users; the bound at --intervals, default 0.95)")] = False,
    r_max: Annotated[float, typer.Option("--r-max", help="governor: hold when the bound exceeds this (mm)")
                     ] = 25.0,
    combined: Annotated[bool, typer.Option(
        "--combined/--no-combined", help="with --checkpoint: also score the row `combined` (the online "
                                         "combination of the model and damped velocity; its "
                                         "weights' settings fitted on the validation user)")] = True,
) -> None:
    """Fit each estimator on the training users and score it on the test users under each loss condition.

    Example: tipcast evaluate --data ../shared/data/jigsaws --estimators linear,damped-velocity
    """
    # every option is checked before any work: a typo fails at once, in one line
    names = estimator_list(estimators, allow_empty=bool(checkpoint))
    conds = condition_list(conditions)
    if intervals is not None and not 0.0 < intervals < 1.0:
        raise typer.BadParameter(f"must be in (0, 1), e.g. 0.95; got {intervals:g}", param_hint="--intervals")
    bounded(r_max, "--r-max", 0, 1000.0, lo_open=True)  # mm: a hold threshold of a metre is none
    bounded(traces, "--traces", 1, MAX_TRACES)
    # the checkpoints' calibrations first: a damaged one is refused (exit 2) before any data or model loads
    wants_bound = intervals is not None or governor
    bounds = [checkpoint_calibration(c) for c in checkpoint or []] if wants_bound else []
    neural = [NeuralEstimator.from_checkpoint(c) for c in checkpoint or []]
    split = load_split(data, task)
    safety = None
    if intervals is not None or governor:
        level = 0.95 if intervals is None else intervals
        safety = Safety(alpha=1.0 - level, intervals=intervals is not None, governor=governor,
                        r_max=r_max / 1e3)
        for est, bound in zip(neural, bounds, strict=True):
            if bound is not None:
                safety.preset[id(est)] = bound
    if neural:
        names = [n for n in names if n != "combined"]  # the checkpoint's combination is that row
    specs = [functools.partial(make_estimator, n) for n in names]
    for est in neural:
        specs.append(est)
        if combined:  # beside the bare model's row: the combination around the same network
            specs.append(functools.partial(make_estimator, "combined", neural=est))
    results = []
    # one cell's estimates in memory at a time
    for cell in iter_cells(specs, split, conds, traces=traces, safety=safety):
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
