"""Offline scoring of the bound and the governor, as PROTOCOL.md v2 defines the metrics.

Per (estimator, condition), pooled over the test trials and the K traces:

- ``interval_metrics``: ``coverage_lost``, ``radius_mean_mm``, ``oracle_radius_mm`` (per k-bin, the exact
  1 − α quantile of the *test* errors themselves — the sharpest bound that knows k alone), and coverage /
  radius by k-bin.
- ``governor_metrics``: ``cmd_rmse_lost_mm``, ``cmd_rmse_all_mm``, ``cmd_max_step_mm``,
  ``truth_step_p999_mm``, ``limit_violations``, ``held_fraction``, ``lost_over_5mm`` (command) and
  ``raw_lost_over_5mm`` / ``raw_rmse_lost_mm`` (the estimate, for comparison).
- ``run_safety``: estimator → bound → governor through one stream, tick by tick (the live order).

A frame the estimator's plausibility gate refuses is a lost tick for the estimator, so it is one for the
bound and the governor too (``Estimator.last_received``' offline twin, ``Estimator.admitted``): a forged
packet is neither an anchor for the bound's shadows nor a "received" tick the governor tracks. Scoring
uses the same mask (``received`` of the metrics below): a refused tick is scored as a lost one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.kinematics.schema import FRAME_RATE_HZ
from tipcast.network.stream import ReceivedStream, frames_since_received
from tipcast.protocol.metrics import GAP_BINS
from tipcast.safety.bounds import ConformalBound, k_bin
from tipcast.safety.governor import HOLDING, Governor, Limits, count_violations
from tipcast.safety.shadow import arm_norms


@dataclass
class SafetyTrace:
    """One stream through estimator, bound and governor: (T, 6) estimate and command, (T, 2) radius and
    per-arm state codes (``tipcast.safety.governor`` STATES); ``received``: (T,) the ticks the bound and
    the governor saw as received (the gate's refusals removed), where ``run_safety`` made it."""

    estimate: np.ndarray
    radius: np.ndarray
    command: np.ndarray
    state: np.ndarray
    received: np.ndarray | None = None


def run_safety(stream: ReceivedStream, estimator: Estimator, bound: ConformalBound,
               governor: Governor | None = None) -> SafetyTrace:
    """Step estimator, bound and (optionally) governor through ``stream``, causally, as a live loop would
    (a frame the estimator's gate refuses reaches neither bound nor governor)."""
    T = len(stream)
    est, rad = np.empty((T, 6)), np.empty((T, 2))
    cmd, state = np.empty((T, 6)), np.zeros((T, 2), dtype=np.int8)
    seen = np.zeros(T, dtype=bool)
    estimator.reset()
    bound.reset()
    if governor is not None:
        governor.reset()
    frames, received = stream.trial.frames, stream.received
    own, H = bound.feedback == "own", bound.reference.horizon
    for t in range(T):
        frame = frames[t] if received[t] else None
        est[t] = estimator.step(frame)
        if frame is not None and getattr(estimator, "last_rejected", None) is not None:
            frame = None  # the gate refused it: lost for the bound and the governor too
        seen[t] = frame is not None
        table = estimator.lost_table(H) if own and frame is not None else None
        scales = estimator.error_scales() if bound.scaled and frame is not None else None
        rad[t] = bound.step(frame, est[t], table, scales)
        if governor is not None:
            cmd[t], state[t] = governor.step(est[t], rad[t], frame is not None)
    if governor is None:
        cmd[:], state[:] = est, 0
    return SafetyTrace(est, rad, cmd, state, seen)


def _rmse_mm(err: np.ndarray) -> float:
    return float(1e3 * np.sqrt((err**2).mean())) if len(err) else float("nan")


def interval_metrics(truths: Sequence[np.ndarray], traces: Sequence[SafetyTrace],
                     receiveds: Sequence[np.ndarray], alpha: float = 0.05,
                     rate_hz: float = FRAME_RATE_HZ) -> dict:
    """Coverage and sharpness of the bound on the lost (step, arm) pairs, pooled over the streams (at
    ``rate_hz``: the bins are in seconds)."""
    k = np.concatenate([frames_since_received(r) for r in receiveds])
    err = np.concatenate([arm_norms(tr.estimate - y) for y, tr in zip(truths, traces, strict=True)])
    rad = np.concatenate([tr.radius for tr in traces])
    lost = k >= 1
    k, err, rad = np.repeat(k[lost], 2), err[lost].ravel(), rad[lost].ravel()
    bins = k_bin(k, rate_hz)
    oracle = np.empty_like(err)
    by_gap = {}
    for b, (label, _, _) in enumerate(GAP_BINS):
        m = bins == b
        if m.any():
            # "exact" quantile: the smallest error with empirical coverage >= 1 − α in the bin
            oracle[m] = np.quantile(err[m], 1.0 - alpha, method="inverted_cdf")
            by_gap[label] = {"coverage": float((err[m] <= rad[m]).mean()), "pairs": int(m.sum()),
                             "radius_mm": float(1e3 * rad[m].mean()), "oracle_mm": float(1e3 * oracle[m][0])}
    return {"coverage_lost": float((err <= rad).mean()) if len(err) else float("nan"),
            "radius_mean_mm": float(1e3 * rad.mean()) if len(err) else float("nan"),
            "oracle_radius_mm": float(1e3 * oracle.mean()) if len(err) else float("nan"),
            "coverage_by_gap": by_gap}


def governor_metrics(truths: Sequence[np.ndarray], traces: Sequence[SafetyTrace],
                     receiveds: Sequence[np.ndarray], limits: Limits) -> dict:
    """The command stream's accuracy and its limits, on the steps from each stream's first packet on."""
    cmd_lost, cmd_all, raw_lost, steps, truth_steps, held = [], [], [], [], [], []
    violations = 0
    for y, tr, r in zip(truths, traces, receiveds, strict=True):
        k = frames_since_received(r)
        scored, lost = k >= 0, k >= 1
        cmd_err, raw_err = tr.command - y, tr.estimate - y
        cmd_lost.append(cmd_err[lost])
        cmd_all.append(cmd_err[scored])
        raw_lost.append(raw_err[lost])
        c = tr.command[scored]
        steps.append(arm_norms(np.diff(c, axis=0)).ravel())
        truth_steps.append(arm_norms(np.diff(y[scored], axis=0)).ravel())
        held.append((tr.state[lost] == HOLDING).ravel())
        violations += count_violations(c, limits)
    cmd_lost_e, raw_lost_e = np.concatenate(cmd_lost), np.concatenate(raw_lost)
    steps_a = np.concatenate(steps)
    return {"cmd_rmse_lost_mm": _rmse_mm(cmd_lost_e), "cmd_rmse_all_mm": _rmse_mm(np.concatenate(cmd_all)),
            "raw_rmse_lost_mm": _rmse_mm(raw_lost_e),
            "cmd_max_step_mm": float(1e3 * steps_a.max()) if len(steps_a) else float("nan"),
            "truth_step_p999_mm": float(1e3 * np.quantile(np.concatenate(truth_steps), 0.999)),
            "limit_violations": int(violations),
            "held_fraction": float(np.concatenate(held).mean()),
            "lost_over_5mm": float((arm_norms(cmd_lost_e) > 5e-3).mean()),
            "raw_lost_over_5mm": float((arm_norms(raw_lost_e) > 5e-3).mean())}
