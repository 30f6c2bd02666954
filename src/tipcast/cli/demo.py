"""``tipcast demo``: the loopback surgeon -> network -> patient run (thin: the work is in runtime.demo)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.app import app
from tipcast.cli.options import (
    MAX_RATE,
    MAX_SECONDS,
    MAX_SEED,
    bounded,
    condition,
    estimator_name,
    one_of,
    positive,
)
from tipcast.cli.options import netem as netem_channel
from tipcast.io import write_json
from tipcast.runtime.demo import DemoConfig, format_summary, loopback_session, plot_summary
from tipcast.runtime.export import BACKENDS
from tipcast.runtime.packet import load_key

_HELP = """Stream a trial over UDP through a lossy channel and estimate it live on the trial's clock.

Example: tipcast demo --condition c3 --seconds 10

Exit status: 0 when every tick met its deadline, no demo process crashed and every counter adds up; 1
otherwise. Datagrams from other senders are counted (by reason) and do not change the exit status.

\b
Threat model. Any local process can send UDP datagrams to the patient's port on 127.0.0.1.
Every packet carries an HMAC-SHA256 tag under a key shared by the surgeon and the patient: the --key
file, or by default a fresh random key known only to the demo's own processes. A replay window
accepts each sequence number once.
\b
- Protected: integrity and authenticity (without the key no one can make the patient use a position,
  or alter one in flight) and replay (an old genuine packet is dropped).
- Not protected: confidentiality (payloads are plaintext: whoever can read loopback traffic sees the
  positions) and denial of service (a flood can fill the socket buffer so genuine packets are lost;
  those are counted as kernel drops and sequence gaps and bridged by the estimator like any loss).
- --insecure turns authentication off: then any local process can inject positions.
"""


def _config(seconds: float, port: int, key: Path | None, insecure: bool, garbage_rate: float
            ) -> DemoConfig:
    """The run's ``DemoConfig`` from the flags; a bad flag is a usage error naming it."""
    if insecure and key is not None:
        raise ValueError("give --key or --insecure, not both")
    positive(seconds, "--seconds")
    bounded(seconds, "--seconds", 0, MAX_SECONDS, lo_open=True)
    bounded(garbage_rate, "--garbage-rate", 0, MAX_RATE)
    try:
        key_bytes = None if key is None else load_key(key)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--key") from exc
    if insecure:
        typer.echo("warning: --insecure: packets are not authenticated; any local process can inject "
                   "positions into this run", err=True)
    return DemoConfig(seconds=seconds, port=port, key=key_bytes, insecure=insecure, garbage_rate=garbage_rate)


@app.command("demo", help=_HELP)
def demo_command(
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root (holding <task>/); default: "
                                              "synthetic")] = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
    trial: Annotated[str | None, typer.Option(help="trial name; default: the first test-user trial")] = None,
    condition_id: Annotated[str, typer.Option("--condition", help="preset id c1..c6, b1..b3")] = "c3",
    netem: Annotated[str | None, typer.Option(help="tc-style channel instead of --condition, e.g. "
                                              "'loss state 5% 30% 10% 20% 1% delay 40ms 10ms'")] = None,
    estimator: Annotated[str | None, typer.Option(help="registry name (default damped-velocity)")] = None,
    checkpoint: Annotated[Path | None, typer.Option(help="neural run dir / checkpoint instead of "
                                                    "--estimator")] = None,
    backend: Annotated[str, typer.Option(help="for --checkpoint: eager, torchscript or onnx")] = "eager",
    bare: Annotated[bool, typer.Option("--bare", help="for --checkpoint: the network alone, not the default "
                                       "`combined` (network + damped velocity, weighted online by their "
                                       "shadow errors)")] = False,
    seconds: Annotated[float, typer.Option(help="how much of the trial to stream (> 0)")] = 20.0,
    port: Annotated[int, typer.Option(min=0, max=65535, help="patient UDP port on 127.0.0.1 (0: any free "
                                      "port)")] = 0,
    key: Annotated[Path | None, typer.Option(help="shared HMAC-SHA256 key file (>= 16 bytes); default: a "
                                             "fresh random key shared by the demo's processes")] = None,
    insecure: Annotated[bool, typer.Option("--insecure", help="accept UNAUTHENTICATED packets: any local "
                                           "process can then inject positions")] = False,
    garbage_rate: Annotated[float, typer.Option(min=0, help="bad datagrams per second sent to the "
                                                "patient")] = 0.0,
    seed: Annotated[int, typer.Option(help="channel trace seed (the offline comparison uses the same)")] = 0,
    json_path: Annotated[Path | None, typer.Option("--json", help="write the summary as JSON here")] = None,
    plot: Annotated[Path | None, typer.Option(help="write a truth-vs-estimate PNG here")] = None,
    adaptive: Annotated[bool, typer.Option("--adaptive/--no-adaptive", help="the error bound's online "
                                           "(adaptive conformal) update")] = True,
    r_max: Annotated[float | None, typer.Option("--r-max", help="governor: hold when the radius exceeds "
                                                "this (mm; default the governor's)")] = None,
) -> None:
    if estimator is not None and checkpoint is not None:
        raise ValueError("give --estimator or --checkpoint, not both")
    if bare and checkpoint is None:
        raise ValueError("--bare needs --checkpoint (it runs the checkpoint's network alone)")
    if estimator is not None:
        estimator_name(estimator, "--estimator")
    one_of(backend, BACKENDS, "--backend", "backend")
    if netem is not None:
        netem_channel(netem)
    else:
        condition(condition_id)
    config = _config(seconds, port, key, insecure, garbage_rate)
    if r_max is not None:
        positive(r_max, "--r-max")
        bounded(r_max, "--r-max", 0, 1000.0, lo_open=True)
    bounded(seed, "--seed", 0, MAX_SEED)

    def on_listen(address: tuple[str, int], cfg: DemoConfig) -> None:
        # One line on stderr so a companion process (e.g. an injector test) can find the port.
        auth = "no authentication" if cfg.key is None else (
            "HMAC-SHA256, key from " + str(key) if key is not None else "HMAC-SHA256, fresh random key")
        typer.echo(f"tipcast demo: patient listening on {address[0]}:{address[1]} ({auth})", err=True)

    summary = loopback_session(data=None if data is None else str(data), trial_name=trial,
                               condition=netem if netem is not None else condition_id, task=task,
                               estimator=estimator,
                               checkpoint=None if checkpoint is None else str(checkpoint),
                               backend=backend, config=config, trace_seed=seed, on_listen=on_listen,
                               adaptive=adaptive, r_max_mm=r_max, bare=bare)
    typer.echo(format_summary(summary))
    if plot is not None:
        plot_summary(summary, str(plot))
    if json_path is not None:
        doc = {"command": "tipcast " + " ".join(sys.argv[1:]),
               **{k: v for k, v in summary.items() if k != "arrays"}}
        write_json(json.loads(json.dumps(doc, default=float)), json_path)
    if summary["failures"]:
        raise typer.Exit(code=1)
