"""``tipcast simulate``: one channel trace and its measured statistics (the work is in tipcast.network)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from tipcast.cli.main import app
from tipcast.io import write_text

if TYPE_CHECKING:  # the command imports tipcast.network lazily, to keep `tipcast --help` fast
    from tipcast.kinematics import Trial
    from tipcast.network import ChannelConfig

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


def _usage_error(message: str) -> typer.Exit:
    """One line on stderr and exit code 2 (a user's mistake: no traceback, no usage box)."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(2)


def _channel(condition: str | None, netem: str | None, matrix: tuple[float, float] | None) -> ChannelConfig:
    """The ChannelConfig of exactly one of --condition, --netem, --matrix, or a usage error."""
    from tipcast.network import ChannelConfig, TcParseError, parse_tc, resolve_condition

    # `is not None`, not truthiness: --netem "" is a (bad) netem string, not a missing option.
    if sum(x is not None for x in (condition, netem, matrix)) != 1:
        raise _usage_error("give exactly one of --condition, --netem, --matrix")
    if netem is not None:
        # parse_tc directly (not resolve_condition): every bad string, "" included, is a TcParseError,
        # and a preset id is not taken for a netem string. The name is resolve_condition's (trace seeds).
        try:
            spec = parse_tc(netem)
        except TcParseError as e:
            raise _usage_error(f"--netem: {e}") from None
        return ChannelConfig(loss=spec.loss, delay=spec.delay, deadline_s=spec.deadline_s, name=netem.strip())
    option, text = "--condition", condition
    if matrix is not None:
        option, text = "--matrix", f"matrix {matrix[0]} {matrix[1]}"
    try:
        return resolve_condition(str(text))
    except ValueError as e:
        raise _usage_error(f"{option}: {e}") from None


def _load_plot_trial(data: Path | None, task: str) -> Trial:
    from tipcast.kinematics import KinematicsError, load_or_synthesize

    try:
        return load_or_synthesize(data, task)[0]
    except KinematicsError as e:
        raise _usage_error(f"--data: {e}") from None


@app.command("simulate")
def simulate_command(
    condition: Annotated[str | None, typer.Option(help="preset id: c1..c6, b1..b3")] = None,
    netem: Annotated[str | None, typer.Option(help=NETEM_HELP)] = None,
    matrix: Annotated[tuple[float, float] | None, typer.Option(help=MATRIX_HELP)] = None,
    steps: Annotated[int, typer.Option(help="packets to simulate (30 per second)")] = 10_000,
    seed: Annotated[int, typer.Option(help="trace seed")] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="print the statistics as JSON")] = False,
    trace_out: Annotated[Path | None, typer.Option(help="write one char per packet: '1' received, '0' lost")]
    = None,
    plot: Annotated[Path | None, typer.Option(help=PLOT_HELP + " (PNG)")] = None,
    data: Annotated[Path | None, typer.Option(help="JIGSAWS root for --plot (default: a synthetic trial)")]
    = None,
    task: Annotated[str, typer.Option(help="task folder under --data")] = "Knot_Tying",
) -> None:
    """Simulate one channel trace and print its measured statistics next to the analytic ones."""
    from tipcast.network import simulate_trace, transmit
    from tipcast.network.metrics import summarize_trace

    cfg = _channel(condition, netem, matrix)
    if steps < 1:
        raise _usage_error(f"--steps must be >= 1, got {steps}")
    trace = simulate_trace(cfg, steps, seed)
    summary = summarize_trace(cfg, trace)

    if trace_out is not None:
        write_text("".join("1" if r else "0" for r in trace.received.tolist()) + "\n", trace_out)
    if plot is not None:
        from tipcast.network.plot import plot_loss_figure

        trial = _load_plot_trial(data, task)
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
