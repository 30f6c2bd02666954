"""The demo's output: the end-of-run summary as text, and the truth-vs-estimate plot."""

from __future__ import annotations

import numpy as np

from tipcast.io import save_figure
from tipcast.kinematics.schema import FRAME_RATE_HZ, TARGET_NAMES


def _pct(d: dict) -> str:
    return f"p50 {d['p50_ms']:.3f} ms  p99 {d['p99_ms']:.3f} ms  max {d['max_ms']:.3f} ms"


def _auth(s: dict) -> str:
    return "HMAC-SHA256" if s["authenticated"] else "NO AUTHENTICATION (--insecure)"


def safety_lines(s: dict) -> list[str]:
    """The bound and the governor of the live run (calibration source, states, coverage, command)."""
    z = s.get("safety")
    if z is None:
        return []
    states = ", ".join(f"{k} {v:.1f} s ({100 * z['state_fraction'][k]:.1f} %)"
                       for k, v in z["state_seconds"].items())
    update = "adaptive update on" if z["adaptive"] else "adaptive update off"
    return [
        f"  error bound ({100 * (1 - z['alpha']):.0f} %, {update}; calibration: {s['calibration']}): "
        f"live coverage on lost ticks {100 * z['coverage_lost']:.1f} %, mean radius "
        f"{z['radius_mean_mm']:.2f} mm",
        f"  governor (r_max {z['r_max_mm']:.1f} mm), time per state and arm: {states}",
        f"  command: max step {z['cmd_max_step_mm']:.2f} mm (truth p99.9 {z['truth_step_p999_mm']:.2f} mm), "
        f"limit violations {z['limit_violations']}, RMSE lost ticks {z['cmd_rmse_lost_mm']:.3f} mm "
        f"(estimate {z['raw_rmse_lost_mm']:.3f} mm)",
        "  live vs offline on the live receive pattern: radius "
        f"{z['live_vs_same_pattern_radius_max_abs_mm']:.2e} mm, "
        f"command {z['live_vs_same_pattern_command_max_abs_mm']:.2e} mm",
    ]


def format_summary(s: dict) -> str:
    """The end-of-run report, human-readable."""
    p, sock = s["packets"], s["socket"]
    reasons = ", ".join(f"{k} {v}" for k, v in p["rejected_by_reason"].items()) or "none"
    drops = "not reported by this OS" if p["kernel_drops"] is None else str(p["kernel_drops"])
    lost_here = p["genuine_lost_on_host"]
    on_host = "" if lost_here is None else f", genuine lost on this host {lost_here}"
    bad = [name for name, ok in s["counters_add_up"].items() if not ok]
    lines = [
        f"tipcast demo: {s['trial']} ({s['data']}), condition {s['condition']} "
        f"(trace seed {s['trace_seed']}), estimator {s['estimator']}, {s['ticks']} ticks = "
        f"{s['seconds']:.1f} s, {_auth(s)}, playout {s['playout_ms']:.1f} ms",
        f"  RMSE lost ticks  {s['rmse_lost_mm']:.3f} mm   "
        f"(offline, same trace: {s['offline_rmse_lost_mm']:.3f} mm)",
        f"  RMSE all ticks   {s['rmse_all_mm']:.3f} mm   "
        f"(offline, same trace: {s['offline_rmse_all_mm']:.3f} mm)",
        f"  live vs offline: max |diff| {s['live_vs_offline_max_abs_mm']:.2e} mm, "
        f"{s['ticks_received_differently_from_offline']} ticks received differently; "
        f"vs offline on the live receive pattern {s['live_vs_same_pattern_max_abs_mm']:.2e} mm",
        f"  deadline misses  {s['deadline_misses']} / {s['ticks']} "
        f"(budget {s['budget_ms']:.1f} ms after each tick)",
        f"  packets: sent {p['sent']}, lost in channel {p['lost_in_channel']}, received on time "
        f"{p['received_on_time']}, late {p['late']}, lost ticks {p['lost_ticks']}, "
        f"sequence gaps {p['sequence_gaps']}{on_host}",
        f"  garbage sent {p['garbage_sent']}, foreign datagrams {p['foreign']}; rejected {p['rejected']} "
        f"({reasons})",
        f"  socket: receive buffer {sock['rcvbuf_effective']} bytes (asked {sock['rcvbuf_requested']}), "
        f"kernel drops {drops}",
        f"  counters add up: {'yes' if not bad else 'NO: ' + '; '.join(bad)}",
        f"  estimate latency   {_pct(s['estimate_latency_ms'])}   (tick -> estimate, the critical path)",
        f"  tick work          {_pct(s['tick_work_ms'])}   (estimate + prepare, all compute of a tick)",
        f"  tick lateness      {_pct(s['tick_lateness_ms'])}",
        f"  packet latency     {_pct(s['packet_latency_ms'])}",
        *safety_lines(s),
        f"  status: {'ok' if not s['failures'] else 'FAILED: ' + '; '.join(s['failures'])}",
    ]
    return "\n".join(lines)


def plot_summary(s: dict, path: str) -> None:
    """Truth vs live estimate per PSM coordinate, lost ticks shaded; written atomically."""
    # local: matplotlib costs ~1 s to import and only --plot needs it
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = s["arrays"]
    # seconds; a summary written before the rate was stored is JIGSAWS' 30 Hz
    t = np.arange(len(a["truth"])) * (1.0 / s.get("rate_hz", FRAME_RATE_HZ))
    fig, axes = plt.subplots(6, 1, figsize=(10, 11), sharex=True)
    lost = ~a["received"]
    for i, ax in enumerate(axes):
        ax.plot(t, a["truth"][:, i] * 1e3, lw=1.2, label="truth")
        ax.plot(t, a["estimate"][:, i] * 1e3, lw=0.9, ls="--", label="live estimate")
        if "command" in a:
            ax.plot(t, a["command"][:, i] * 1e3, lw=0.9, label="command (governor)")
        ax.fill_between(t, 0, 1, where=lost, transform=ax.get_xaxis_transform(), color="0.85", lw=0)
        ax.set_ylabel(f"{TARGET_NAMES[i]}\n(mm)", fontsize=8)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{s['trial']} · {s['condition']} · {s['estimator']} · RMSE lost "
                      f"{s['rmse_lost_mm']:.2f} mm (grey: lost ticks)", fontsize=9)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


__all__ = ["format_summary", "plot_summary", "safety_lines"]
