"""``tipcast bench-latency``: per-tick latency of every estimator and backend (thin: runtime.latency)."""

from __future__ import annotations

import functools
import os
import platform
import sys
from pathlib import Path
from typing import Annotated

import torch
import typer
from tqdm import tqdm

from tipcast.cli.app import app
from tipcast.cli.options import MAX_THREADS, MAX_TICKS, bounded, estimator_list, load_split, name_list
from tipcast.cli.options import condition as channel_condition
from tipcast.estimators import make_estimator
from tipcast.io import write_json
from tipcast.protocol.streams import fit_streams
from tipcast.runtime.export import BACKENDS, load_neural_estimator, with_backend
from tipcast.runtime.latency import bench, default_informer, format_rows
from tipcast.runtime.session import calibrate_live
from tipcast.runtime.streaming import LiveSafety
from tipcast.safety.calibration import calibration_path

CLASSICAL = "hold-last,linear,velocity,damped-velocity,kalman-cv,kalman-ca"


@app.command("bench-latency")
def bench_latency_command(
    checkpoint: Annotated[Path | None, typer.Option(help="neural run dir / checkpoint; default: the default "
                                                    "Informer with untrained weights")] = None,
    threads: Annotated[int, typer.Option(min=1, help="torch / ONNX Runtime intra-op threads")] = 1,
    ticks: Annotated[int, typer.Option(min=1, help="timed ticks per estimator and backend")] = 10_000,
    condition: Annotated[str, typer.Option(help="loss condition of the timed stream")] = "c3",
    estimators: Annotated[str, typer.Option(help="classical estimators (comma-separated; '' for none)")]
    = CLASSICAL,
    backends: Annotated[str, typer.Option(help="neural backends: eager, torchscript, onnx ('' for none)")]
    = "eager,torchscript,onnx",
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root; default: synthetic")] = None,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the rows as JSON here")] = None,
    safety: Annotated[bool, typer.Option("--safety/--no-safety", help="also time estimate + error bound + "
                                         "governor (the safe output) beside the estimate alone")] = True,
    combined: Annotated[bool, typer.Option("--combined/--no-combined", help="also time `combined` around "
                                           "the neural model on each backend (every candidate stepped at "
                                           "every tick)")] = True,
) -> None:
    """Time each estimator's live path one tick at a time: p50 / p99 / max in microseconds.

    Two numbers per row: the estimate latency (tick to estimate, the critical path) and the tick work
    (estimate + prepare, all compute of a tick). With --safety (default) each estimator is timed also with
    the error bound (online update on) and the governor.

    Example: tipcast bench-latency --estimators damped-velocity --backends eager --ticks 2000
    """
    bounded(threads, "--threads", 1, MAX_THREADS)
    bounded(ticks, "--ticks", 1, MAX_TICKS)
    names = estimator_list(estimators, allow_empty=True)
    wanted = name_list(backends, BACKENDS, "--backends", "backend", allow_empty=True)
    if not names and not wanted:
        raise ValueError("nothing to time: --estimators and --backends are both empty")
    channel_condition(condition)
    torch.set_num_threads(threads)
    loaded = None if checkpoint is None or not wanted else load_neural_estimator(checkpoint, threads=threads)
    split = load_split(data, "Knot_Tying")
    train_streams = fit_streams(split.train)
    named = [(n, "numpy", functools.partial(lambda n: make_estimator(n).fit(train_streams), n))
             for n in names]
    if wanted:
        base = (loaded if loaded is not None else default_informer(split.train, threads)).fit(train_streams)
        for b in wanted:
            named.append((base.name, b, functools.partial(with_backend, base, b, threads)))
        if combined:  # fitted once (weights' settings on user C), then its neural candidate per backend
            comb = make_estimator("combined", neural=base).fit(train_streams,  # type: ignore[call-arg]
                                                               weight_streams=fit_streams(split.val))
            named += [("combined", b, functools.partial(with_backend, comb, b, threads)) for b in wanted]
    make_safety = neural_safety = None
    if safety:
        # One calibration (damped velocity's, on user C) times every classical estimator's safe path: the
        # bound's and the governor's per-tick work is the same arithmetic whatever the calibrated numbers
        # are. The neural rows take the checkpoint's own calibration where it has one (with an error head,
        # its scales are then looked up per lost tick, as live); calibrating each neural backend on user C's
        # 225 streams would take minutes, not change a µs.
        ref = make_estimator("damped-velocity").fit(train_streams)
        bound, limits, _ = calibrate_live(ref, split)
        make_safety = neural_safety = functools.partial(LiveSafety, bound, limits)
        if loaded is not None and calibration_path(checkpoint).is_file():
            ck_bound, ck_limits, _ = calibrate_live(ref, split, str(checkpoint))
            neural_safety = functools.partial(LiveSafety, ck_bound, ck_limits)
    rows = []
    for item in (bar := tqdm(named, desc="bench-latency", unit="estimator")):
        bar.set_postfix_str(f"{item[0]} [{item[1]}]")
        rows += bench([item], split.test, ticks=ticks, condition=condition,
                      safety=make_safety if item[1] == "numpy" else neural_safety)
    typer.echo(format_rows(rows))
    if json_path is not None:
        write_json({"command": "tipcast " + " ".join(sys.argv[1:]), "threads": threads,
                    "checkpoint": None if checkpoint is None else str(checkpoint),
                    "machine": {"platform": platform.platform(), "processor": platform.processor(),
                                "python": platform.python_version(), "torch": torch.__version__,
                                "cpus": os.cpu_count(), "loadavg_1_5_15": list(os.getloadavg())},
                    "rows": rows}, json_path)
