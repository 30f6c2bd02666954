"""``tipcast demo``: the loopback surgeon -> network -> patient run (thin: the work is in runtime.demo)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.main import app


@app.command("demo")
def demo_command(
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root (holding <task>/); default: "
                                              "synthetic")] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    trial: Annotated[str | None, typer.Option(help="trial name; default: the first test-user trial")] = None,
    condition: Annotated[str, typer.Option(help="preset id c1..c6, b1..b3")] = "c3",
    netem: Annotated[str | None, typer.Option(help="tc-style channel instead of --condition, e.g. "
                                              "'loss state 5% 30% 10% 20% 1% delay 40ms 10ms'")] = None,
    estimator: Annotated[str | None, typer.Option(help="registry name (default damped-velocity)")] = None,
    checkpoint: Annotated[Path | None, typer.Option(help="neural run dir / checkpoint instead of "
                                                    "--estimator")] = None,
    backend: Annotated[str, typer.Option(help="for --checkpoint: eager, torchscript or onnx")] = "eager",
    seconds: Annotated[float, typer.Option(help="how much of the trial to stream")] = 20.0,
    port: Annotated[int, typer.Option(help="patient UDP port on 127.0.0.1 (0: any free port)")] = 0,
    key: Annotated[Path | None, typer.Option(help="shared HMAC-SHA256 key file (>= 16 bytes)")] = None,
    garbage_rate: Annotated[float, typer.Option(help="bad datagrams per second sent to the patient")] = 0.0,
    seed: Annotated[int, typer.Option(help="channel trace seed (the offline comparison uses the same)")] = 0,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the summary as JSON here")] = None,
    plot: Annotated[Path | None, typer.Option(help="write a truth-vs-estimate PNG here")] = None,
) -> None:
    """Stream a trial over UDP through a lossy channel and estimate it live on a 30 Hz clock."""
    from tipcast.io import write_json
    from tipcast.runtime.demo import DemoConfig, format_summary, loopback_session, plot_summary
    from tipcast.runtime.packet import load_key

    if estimator is not None and checkpoint is not None:
        raise typer.BadParameter("give --estimator or --checkpoint, not both")
    config = DemoConfig(seconds=seconds, port=port, key=None if key is None else load_key(key),
                        garbage_rate=garbage_rate)
    summary = loopback_session(data=None if data is None else str(data), trial_name=trial,
                               condition=netem if netem is not None else condition, task=task,
                               estimator=estimator,
                               checkpoint=None if checkpoint is None else str(checkpoint),
                               backend=backend, config=config, trace_seed=seed)
    typer.echo(format_summary(summary))
    if plot is not None:
        plot_summary(summary, str(plot))
    if json_path is not None:
        doc = {"command": "tipcast " + " ".join(sys.argv[1:]),
               **{k: v for k, v in summary.items() if k != "arrays"}}
        write_json(json.loads(json.dumps(doc, default=float)), json_path)
    if not summary["all_counters_add_up"]:
        raise typer.Exit(code=1)
