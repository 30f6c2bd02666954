"""``tipcast evaluate``: score estimators on the protocol (thin: the work is in benchmark.evaluate)."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from tipcast.benchmark.evaluate import Safety, iter_cells, report_markdown
from tipcast.benchmark.evaluate import save_predictions as save_cell_predictions
from tipcast.cli.app import app
from tipcast.cli.options import (
    MAX_TRACES,
    Data,
    DataOption,
    RateOption,
    TaskOption,
    TestUsersOption,
    ValUsersOption,
    bounded,
    condition_list,
    estimator_list,
    load_data,
)
from tipcast.estimators import make_estimator
from tipcast.estimators.neural import NeuralEstimator
from tipcast.io import write_json, write_text
from tipcast.neural.checkpoint import check_rate, load_checkpoint, trained_rate
from tipcast.protocol.streams import FIT_CONDITIONS
from tipcast.safety.calibration import checkpoint_calibration

ALL_ESTIMATORS = "hold-last,linear,velocity,damped-velocity,kalman-cv,kalman-ca"
ALL_CONDITIONS = "c1,c2,c3,c4,c5,c6,b1,b2,b3"


@app.command("evaluate")
def evaluate_command(
    data: DataOption = None,
    task: TaskOption = None,
    rate: RateOption = None,
    test_users: TestUsersOption = None,
    val_users: ValUsersOption = None,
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
    resample: Annotated[bool, typer.Option(
        "--resample", help="with --checkpoint: resample the data to the rate the checkpoint was trained at "
                           "(else data at another rate are refused)")] = False,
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
    d = _load(checkpoint or [], resample, data, task, rate, test_users, val_users)
    split = d.split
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
        "data": d.label,
        "task": ",".join(d.tasks) if data else "synthetic",
        "split": {part: list(getattr(split.users, part)) for part in ("train", "val", "test")},
        "rate_hz": d.rate_hz,
        "datasets": d.describe()["datasets"],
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


def _load(checkpoints: list[Path], resample: bool, *args: Any) -> Data:
    """The data (``load_data(*args)``), at the checkpoints' rate with ``--resample``; data at another rate
    than a checkpoint's are refused: a model used at another rate than its own is silently wrong."""
    d = load_data(*args[:2], _checkpoint_rate(checkpoints, args[2], resample), *args[3:])
    for c in checkpoints:
        check_rate(c, trained_rate(load_checkpoint(c)), d.rate_hz)
    return d


def _checkpoint_rate(checkpoints: list[Path], rate: float | None, resample: bool) -> float | None:
    """The rate to load the data at: ``--rate``, or with ``--resample`` the checkpoints' own (one)."""
    if not resample:
        return rate
    if not checkpoints:
        raise typer.BadParameter("needs --checkpoint (it resamples to the checkpoint's rate; else --rate)",
                                 param_hint="--resample")
    rates = sorted({trained_rate(load_checkpoint(c)) for c in checkpoints})
    if len(rates) > 1 or (rate is not None and rate != rates[0]):
        raise typer.BadParameter(f"the checkpoints were trained at {', '.join(f'{r:g}' for r in rates)} Hz"
                                 f"{'' if rate is None else f' and --rate is {rate:g}'}: evaluate each rate "
                                 "on its own", param_hint="--resample")
    return rates[0]
