"""The demo's output: the end-of-run summary as text, and the truth-vs-estimate plot."""

from __future__ import annotations

import numpy as np

from tipcast.io import save_figure
from tipcast.kinematics.schema import DT, TARGET_NAMES


def _pct(d: dict) -> str:
    return f"p50 {d['p50_ms']:.3f} ms  p99 {d['p99_ms']:.3f} ms  max {d['max_ms']:.3f} ms"


def _auth(s: dict) -> str:
    return "HMAC-SHA256" if s["authenticated"] else "NO AUTHENTICATION (--insecure)"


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
    t = np.arange(len(a["truth"])) * DT
    fig, axes = plt.subplots(6, 1, figsize=(10, 11), sharex=True)
    lost = ~a["received"]
    for i, ax in enumerate(axes):
        ax.plot(t, a["truth"][:, i] * 1e3, lw=1.2, label="truth")
        ax.plot(t, a["estimate"][:, i] * 1e3, lw=0.9, ls="--", label="live estimate")
        ax.fill_between(t, 0, 1, where=lost, transform=ax.get_xaxis_transform(), color="0.85", lw=0)
        ax.set_ylabel(f"{TARGET_NAMES[i]}\n(mm)", fontsize=8)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{s['trial']} · {s['condition']} · {s['estimator']} · RMSE lost "
                      f"{s['rmse_lost_mm']:.2f} mm (grey: lost ticks)", fontsize=9)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


__all__ = ["format_summary", "plot_summary"]
