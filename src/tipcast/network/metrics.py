"""Estimators from a trace: loss statistics, RFC 3611 burst/gap metrics, RFC 3550 jitter."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.signal import lfilter

from tipcast.network.channel import PACKET_INTERVAL_S
from tipcast.network.stream import runs

#: RFC 3611's recommended gap threshold: a gap needs at least Gmin consecutive received packets.
GMIN = 16


def run_lengths(lost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lengths of the runs of lost packets, lengths of the runs of received packets), in trace order."""
    x = np.asarray(lost, dtype=bool)
    return runs(x)[1], runs(~x)[1]


def trace_statistics(lost: np.ndarray) -> dict[str, float]:
    """Loss rate, P(lost | previous lost), P(lost | previous received), mean loss and received runs."""
    x = np.asarray(lost, dtype=bool)
    prev, cur = x[:-1], x[1:]
    n_prev_lost = int(prev.sum())
    n_prev_recv = len(prev) - n_prev_lost
    loss_runs, recv_runs = run_lengths(x)
    nan = float("nan")
    return {
        "n": len(x),
        "loss_rate": float(x.mean()) if len(x) else nan,
        "p_loss_after_loss": float((prev & cur).sum() / n_prev_lost) if n_prev_lost else nan,
        "p_loss_after_received": float((~prev & cur).sum() / n_prev_recv) if n_prev_recv else nan,
        "mean_loss_run": float(loss_runs.mean()) if len(loss_runs) else nan,
        "mean_received_run": float(recv_runs.mean()) if len(recv_runs) else nan,
        "loss_runs": len(loss_runs),
    }


@dataclass(frozen=True)
class BurstGapMetrics:
    """RFC 3611 section 4.7.2 burst/gap metrics (as fractions and packets, plus ms at the packet interval).

    ``burst_density``: fraction of packets lost within bursts; ``gap_density``: fraction LOST within gaps
    (RFC meaning; the protocol's "gap density" is the received fraction). Durations are means, in packets
    and in milliseconds; nan when the trace holds no burst that starts after a gap (c13 = 0).
    """

    burst_density: float
    gap_density: float
    burst_duration_packets: float
    gap_duration_packets: float
    burst_duration_ms: float
    gap_duration_ms: float
    counts: dict[str, int]

    def as_dict(self) -> dict:
        return asdict(self)


def rfc3611_burst_gap(lost: np.ndarray, gmin: int = GMIN,
                      packet_interval_s: float = PACKET_INTERVAL_S) -> BurstGapMetrics:
    """RFC 3611 burst/gap metrics, by the algorithm of its Appendix A.2 (vectorised, same counts).

    Per lost packet, with ``pkt`` = packets received since the previous loss:
      pkt >= gmin: the loss ends a gap; c14 += 1 if the current burst holds exactly one loss
                   (an isolated loss, so the gap continues) else c13 += 1 (a new burst); lost = 1;
                   c11 += pkt;
      else:        lost += 1; pkt == 0 -> c33 += 1, else c23 += 1 and c22 += pkt - 1.
    Received packets after the last loss are not counted (the RFC updates on losses only).
    """
    x = np.asarray(lost, dtype=bool)
    loss_at = np.flatnonzero(x)
    counts = dict.fromkeys(("c11", "c13", "c14", "c22", "c23", "c33"), 0)
    nan = float("nan")
    if len(loss_at) == 0:
        return BurstGapMetrics(0.0, 0.0, nan, nan, nan, nan, counts)
    pkt = np.diff(np.concatenate([[-1], loss_at])) - 1  # received packets before each loss
    big = pkt >= gmin
    # `lost` (losses in the current burst) equals 1 before loss i iff loss i-1 reset it to 1 (big) or
    # loss i-1 was the very first loss (0 -> 1); before the first loss it is 0.
    lost_is_one = np.zeros(len(pkt), dtype=bool)
    lost_is_one[1:] = big[:-1]
    if len(pkt) > 1:
        lost_is_one[1] = True
    counts["c14"] = int((big & lost_is_one).sum())
    counts["c13"] = int((big & ~lost_is_one).sum())
    counts["c11"] = int(pkt[big].sum())
    small = ~big
    counts["c33"] = int((small & (pkt == 0)).sum())
    counts["c23"] = int((small & (pkt > 0)).sum())
    counts["c22"] = int((pkt[small & (pkt > 0)] - 1).sum())

    c11, c13, c14, c22, c23, c33 = (counts[k] for k in ("c11", "c13", "c14", "c22", "c23", "c33"))
    c31, c32 = c13, c23
    ctotal = c11 + c14 + c13 + c22 + c23 + c31 + c32 + c33
    p32 = c32 / (c31 + c32 + c33) if (c31 + c32 + c33) else 0.0
    p23 = 1.0 if (c22 + c23) < 1 else 1.0 - c22 / (c22 + c23)
    burst_density = p23 / (p23 + p32) if (p23 + p32) > 0 else 0.0
    gap_density = c14 / (c11 + c14) if (c11 + c14) else 0.0
    if c13:
        gap_len = (c11 + c14 + c13) / c13
        burst_len = ctotal / c13 - gap_len
    else:
        gap_len = burst_len = nan
    ms = packet_interval_s * 1000.0
    return BurstGapMetrics(burst_density, gap_density, burst_len, gap_len, burst_len * ms, gap_len * ms,
                           counts)


def rfc3550_jitter(send_s: np.ndarray, arrival_s: np.ndarray) -> np.ndarray:
    """RFC 3550 (section 6.4.1, A.8) interarrival jitter after each arrival, in seconds.

    The packets are taken in order of arrival; D(i-1, i) = (R_i - R_{i-1}) - (S_i - S_{i-1}) and
    J_i = J_{i-1} + (|D(i-1, i)| - J_{i-1}) / 16, J_0 = 0. Returns J for every arrival (the last
    value is the report's jitter). Lost packets (nan arrival) are skipped.
    """
    send = np.asarray(send_s, dtype=float)
    arrival = np.asarray(arrival_s, dtype=float)
    if send.shape != arrival.shape:
        raise ValueError(f"send and arrival times must have the same shape, "
                         f"got {send.shape} and {arrival.shape}")
    ok = ~np.isnan(arrival)
    send, arrival = send[ok], arrival[ok]
    order = np.argsort(arrival, kind="stable")
    transit = arrival[order] - send[order]
    if len(transit) < 2:
        return np.zeros(len(transit))
    J = lfilter([1 / 16], [1.0, -15 / 16], np.abs(np.diff(transit)))
    return np.concatenate([[0.0], J])


def summarize_trace(config, trace) -> dict:
    """Measured statistics of a ``ChannelTrace`` next to the config's analytic values (for the CLI).

    ``config`` is a ``ChannelConfig``; loss statistics are on the loss model's drops (``trace.lost``);
    ``late`` counts packets that arrived after the playout deadline.
    """
    stats = trace_statistics(trace.lost)
    loss = config.loss
    analytic = {
        "loss_rate": config.loss_rate,
        "mean_loss_run": float(getattr(loss, "mean_loss_run", float("nan"))) if loss is not None else 0.0,
        "mean_received_run": (float(getattr(loss, "mean_received_run", float("nan")))
                              if loss is not None else float("inf")),
    }
    out: dict = {
        "condition": config.key,
        "model": "none" if loss is None else (getattr(loss, "description", "") or repr(loss)),
        "packets": stats["n"],
        "measured": {k: v for k, v in stats.items() if k != "n"},
        "analytic": analytic,
        "rfc3611": rfc3611_burst_gap(trace.lost).as_dict(),
        "late": int(trace.late.sum()),
        "unavailable_rate": float((~trace.received).mean()) if len(trace.received) else float("nan"),
    }
    if config.delay is not None:
        delay = trace.delay_s[~trace.lost]
        out["delay"] = {
            "mean_s": float(np.mean(delay)) if len(delay) else float("nan"),
            "std_s": float(np.std(delay)) if len(delay) else float("nan"),
            "analytic_mean_s": config.delay.mean_s,
            "analytic_std_s": float(config.delay.std_s),
            "rfc3550_jitter_s": (float(rfc3550_jitter(trace.send_s, trace.arrival_s)[-1])
                                 if len(delay) else 0.0),
            "deadline_s": config.deadline_s,
        }
    if config.warning:
        out["warning"] = config.warning
    return out
