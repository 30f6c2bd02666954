"""``tipcast simulate``: one channel trace and its measured statistics (the work is in tipcast.network)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from tipcast.cli.app import app
from tipcast.cli.options import MAX_SEED, MAX_STEPS, bounded, load_trials
from tipcast.cli.options import condition as preset_condition
from tipcast.cli.options import netem as netem_channel
from tipcast.io import write_text
from tipcast.network import ChannelConfig, simulate_trace, transmit
from tipcast.network.metrics import summarize_trace
from tipcast.network.plot import plot_loss_figure

NETEM_HELP = ("tc-netem string, e.g. 'loss state 5% 30% 10% 20% 1%' (bare numbers are percent, as in tc), "
              "'loss gemodel 5% 30% 80% 1%', 'loss random 10%', optionally 'delay 50ms 10ms [25%] "
              "[distribution normal]' and tipcast's 'deadline 80ms'")
MATRIX_HELP = "the study's verbatim T(P_B, P_G). WARNING: its loss rate is exactly 50 % for every P_B, P_G"
PLOT_HELP = "draw the loss pattern over 1000 steps of a trial above the original and corrupted PSM x/y/z"


def _fmt(x: float | None, pct: bool = False) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.2%}" if pct else f"{x:.3f}"


def _duration(packets: float, ms: float) -> str:
    return f"{_fmt(packets)} packets ({_fmt(ms)} ms)"


def _print_summary(s: dict) -> None:
    m, a, r = s["measured"], s["analytic"], s["rfc3611"]
    rows = [
        ("condition", s["condition"]),
        ("model", s["model"]),
        ("packets", str(s["packets"])),
        ("loss rate", f"{_fmt(m['loss_rate'], True)}  (analytic {_fmt(a['loss_rate'], True)})"),
        ("mean loss run", f"{_fmt(m['mean_loss_run'])}  (analytic {_fmt(a['mean_loss_run'])})"),
        ("mean received run", f"{_fmt(m['mean_received_run'])}  (analytic {_fmt(a['mean_received_run'])})"),
        ("P(lost | prev lost)", _fmt(m["p_loss_after_loss"], True)),
        ("P(lost | prev received)", _fmt(m["p_loss_after_received"], True)),
        ("RFC 3611 burst density", _fmt(r["burst_density"], True)),
        ("RFC 3611 gap density", _fmt(r["gap_density"], True) + "  (lost fraction in gaps, Gmin 16)"),
        ("RFC 3611 burst duration", _duration(r["burst_duration_packets"], r["burst_duration_ms"])),
        ("RFC 3611 gap duration", _duration(r["gap_duration_packets"], r["gap_duration_ms"])),
    ]
    if "delay" in s:
        d = s["delay"]
        rows += [
            ("delay mean", f"{d['mean_s'] * 1e3:.2f} ms  (analytic {d['analytic_mean_s'] * 1e3:.2f} ms)"),
            ("delay std", f"{d['std_s'] * 1e3:.2f} ms  (analytic {d['analytic_std_s'] * 1e3:.2f} ms)"),
            ("RFC 3550 jitter", f"{d['rfc3550_jitter_s'] * 1e3:.2f} ms"),
        ]
        if d["deadline_s"] is not None:
            rows.append((f"late (> {d['deadline_s'] * 1e3:g} ms)", f"{s['late']} packets; unavailable at "
                         f"their tick {_fmt(s['unavailable_rate'], True)}"))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        typer.echo(f"{k:<{width}}  {v}")
    if "warning" in s:
        typer.echo(f"WARNING: {s['warning']}", err=True)


def _channel(condition: str | None, netem: str | None, matrix: tuple[float, float] | None) -> ChannelConfig:
    """The ChannelConfig of exactly one of --condition, --netem, --matrix, or a usage error."""
    # `is not None`, not truthiness: --netem "" is a (bad) netem string, not a missing option.
    if sum(x is not None for x in (condition, netem, matrix)) != 1:
        raise ValueError("give exactly one of --condition, --netem, --matrix")
    if netem is not None:
        # a netem string only: every bad string, "" included, is an error, and a preset id is not taken
        # for a netem string. The name is resolve_condition's (trace seeds).
        return netem_channel(netem)
    if matrix is not None:
        return preset_condition(f"matrix {matrix[0]} {matrix[1]}", "--matrix")
    return preset_condition(str(condition))


@app.command("simulate")
def simulate_command(
    condition: Annotated[str | None, typer.Option(help="preset id: c1..c6, b1..b3")] = None,
    netem: Annotated[str | None, typer.Option(help=NETEM_HELP)] = None,
    matrix: Annotated[tuple[float, float] | None, typer.Option(help=MATRIX_HELP)] = None,
    steps: Annotated[int, typer.Option(min=1, help="packets to simulate (30 per second)")] = 10_000,
    seed: Annotated[int, typer.Option(help="trace seed")] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="print the statistics as JSON")] = False,
    trace_out: Annotated[Path | None, typer.Option(help="write one char per packet: '1' received, '0' lost")]
    = None,
    plot: Annotated[Path | None, typer.Option(help=PLOT_HELP + " (PNG)")] = None,
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root for --plot (default: a synthetic trial)")]
    = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
) -> None:
    """Simulate one loss trace of a channel and print its measured statistics beside the analytic ones.

    Example: tipcast simulate --netem 'loss gemodel 5% 30% 80% 1%' --steps 10000
    """
    bounded(steps, "--steps", 1, MAX_STEPS)
    bounded(seed, "--seed", 0, MAX_SEED)
    cfg = _channel(condition, netem, matrix)
    trial = None if plot is None else load_trials(data, task)[0]  # fail on bad --data before any work
    trace = simulate_trace(cfg, steps, seed)
    summary = summarize_trace(cfg, trace)

    if trace_out is not None:
        write_text("".join("1" if r else "0" for r in trace.received.tolist()) + "\n", trace_out)
    if trial is not None:
        stream = transmit(trial, cfg, seed)
        plot_loss_figure(stream, plot, steps=1000, title=f"{trial.name} through '{cfg.key}' (seed {seed})")
        summary["plot"] = {"path": str(plot), "trial": trial.name}
    if json_out:
        typer.echo(json.dumps(summary, indent=2))
        if "warning" in summary:
            typer.echo(f"WARNING: {summary['warning']}", err=True)
        return
    _print_summary(summary)
    if trace_out is not None:
        typer.echo(f"trace written to {trace_out}")
    if plot is not None:
        typer.echo(f"plot written to {plot} (trial {summary['plot']['trial']})")
