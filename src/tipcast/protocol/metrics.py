"""The protocol's metrics (../shared/docs/PROTOCOL.md, "Metrics"), pooled over streams.

Scored steps: every step at or after the first received packet of its stream (before it nothing is known).
Lost steps: scored steps whose packet was lost. All numbers pool the scored steps of all streams given
(trials × loss traces), never a mean of per-stream numbers.

- ``rmse_lost_mm`` (primary) / ``rmse_all_mm``: RMSE in mm pooled over both arms and three axes, on the
  lost / on all scored steps.
- ``z_mse``, ``z_mae``, ``z_rmse``: on positions standardised per target with the TRAINING mean and std,
  pooled over the 6 targets, on the LOST steps (the primary context); ``*_all`` variants on all scored steps.
- ``r2_axis`` and ``accuracy_axis`` (per target, keyed by ``TARGET_NAMES``), on the LOST steps:
  R² = 1 − SSE/SST around the mean of the truth over those steps; accuracy = 100·(1 − RMSE/STD) with STD the
  (population) std of the ground truth over those same steps. ``*_all`` variants on all scored steps.
- ``rmse_by_gap``: RMSE mm of the lost steps by k = frames since the last received packet, in the gap bins
  (``gap_bins(rate_hz)``: edges in seconds, so a bin is the same stretch of time at every rate).
- ``loss_rate``: the measured fraction of lost packets over all steps (scored or not).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tipcast.kinematics.schema import FRAME_RATE_HZ, TARGET_NAMES, ticks
from tipcast.network.stream import frames_since_received

#: the bins' names: their span in JIGSAWS ticks (1/30 s), the same name at every rate (calibration files and
#: report tables key on them); ``gap_bin_ms`` gives the span in milliseconds
GAP_LABELS = ("1", "2", "3", "4", "5", "6-7", "8-10", "11-15", "16-20", "21-30", "31+")
#: upper edge (inclusive) of every bin but the open last one, in seconds: the JIGSAWS bins' last tick × 1/30 s
GAP_EDGES_S = tuple(n / FRAME_RATE_HZ for n in (1, 2, 3, 4, 5, 7, 10, 15, 20, 30))
_OPEN = int(np.iinfo(np.int64).max)


def gap_bins(rate_hz: float = FRAME_RATE_HZ) -> tuple[tuple[str, int, int], ...]:
    """(label, k_min, k_max inclusive) of the bins of k = ticks since the last packet at ``rate_hz``: the
    edges ``GAP_EDGES_S`` in ticks. At 30 Hz they are JIGSAWS' 1, 2, ..., 21-30, 31+; at 250 Hz a 1 s burst
    spreads over the bins as it does at 30 Hz instead of landing in the open one. Below 30 Hz a bin keeps at
    least one tick (the bins must stay distinct: every bin has its own quantile and weights)."""
    his: list[int] = []
    for edge in GAP_EDGES_S:
        his.append(ticks(edge, rate_hz, minimum=his[-1] + 1 if his else 1))
    los = [1] + [h + 1 for h in his]
    return tuple(zip(GAP_LABELS, los, [*his, _OPEN], strict=True))


def gap_bin_ms(rate_hz: float = FRAME_RATE_HZ) -> tuple[str, ...]:
    """The bins' upper edges in milliseconds at ``rate_hz`` ("≤33 ms", ..., "> 1000 ms"; PROTOCOL v3: the
    bins are also reported in ms)."""
    bins = gap_bins(rate_hz)
    return tuple(f"> {1e3 * (lo - 1) / rate_hz:.0f} ms" if hi == _OPEN else f"≤{1e3 * hi / rate_hz:.0f} ms"
                 for _, lo, hi in bins)


#: (label, k_min, k_max inclusive) of the "RMSE by frames since the last received packet" table, at 30 Hz
GAP_BINS: tuple[tuple[str, int, int], ...] = gap_bins(FRAME_RATE_HZ)

ArrayOrList = np.ndarray | Sequence[np.ndarray]


def _as_list(a: ArrayOrList, name: str) -> list[np.ndarray]:
    items = [np.asarray(a)] if isinstance(a, np.ndarray) else [np.asarray(x) for x in a]
    if not items:
        raise ValueError(f"compute_metrics: {name} is empty (no stream to score)")
    return items


def _per_target(err: np.ndarray, truth: np.ndarray, z_err: np.ndarray, suffix: str) -> dict:
    if len(err) == 0:
        nan = dict.fromkeys(TARGET_NAMES, float("nan"))
        return {f"z_mse{suffix}": float("nan"), f"z_mae{suffix}": float("nan"),
                f"z_rmse{suffix}": float("nan"), f"r2_axis{suffix}": nan, f"accuracy_axis{suffix}": dict(nan)}
    rmse_axis = np.sqrt((err**2).mean(axis=0))
    std_axis = truth.std(axis=0)
    sst = ((truth - truth.mean(axis=0)) ** 2).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = 1.0 - (err**2).sum(axis=0) / sst
        acc = 100.0 * (1.0 - rmse_axis / std_axis)
    return {
        f"z_mse{suffix}": float((z_err**2).mean()),
        f"z_mae{suffix}": float(np.abs(z_err).mean()),
        f"z_rmse{suffix}": float(np.sqrt((z_err**2).mean())),
        f"r2_axis{suffix}": dict(zip(TARGET_NAMES, map(float, r2), strict=True)),
        f"accuracy_axis{suffix}": dict(zip(TARGET_NAMES, map(float, acc), strict=True)),
    }


def compute_metrics(truth: ArrayOrList, estimate: ArrayOrList, received: ArrayOrList,
                    train_mean: np.ndarray, train_std: np.ndarray, rate_hz: float = FRAME_RATE_HZ) -> dict:
    """The protocol's metrics of one (estimator, condition) cell.

    ``truth`` and ``estimate`` are T×6 arrays in metres and ``received`` a (T,) bool array, for one stream,
    or lists of them (one entry per stream: trial × trace) to pool. ``train_mean`` / ``train_std`` (6,) are
    the training set's per-target mean and std (metres) for the standardised metrics; ``rate_hz`` the
    streams' rate (the gap bins are in seconds).
    """
    truths, estimates, receiveds = _as_list(truth, "truth"), _as_list(estimate, "estimate"), \
        _as_list(received, "received")
    if not len(truths) == len(estimates) == len(receiveds):
        raise ValueError(f"compute_metrics: {len(truths)} truth, {len(estimates)} estimate and "
                         f"{len(receiveds)} received streams; they must pair up")
    for i, (y, e, r) in enumerate(zip(truths, estimates, receiveds, strict=True)):
        if y.shape != e.shape or y.ndim != 2 or y.shape[1] != len(TARGET_NAMES) or r.shape != (len(y),):
            raise ValueError(f"compute_metrics: stream {i}: truth {y.shape}, estimate {e.shape}, received "
                             f"{r.shape}; expected T×{len(TARGET_NAMES)}, T×{len(TARGET_NAMES)} and (T,)")
    train_mean = np.asarray(train_mean, float)
    train_std = np.asarray(train_std, float)
    if np.any(train_std <= 0):
        raise ValueError(f"compute_metrics: train_std must be > 0 per target, got {train_std}")

    k = np.concatenate([frames_since_received(np.asarray(r, bool)) for r in receiveds])
    y = np.concatenate(truths)
    e = np.concatenate(estimates)
    scored = k >= 0
    lost = k >= 1
    err = e - y
    z_err = err / train_std  # (e - m)/s - (y - m)/s: the mean cancels, the std scales

    def rmse_mm(mask: np.ndarray) -> float:
        return float(1e3 * np.sqrt((err[mask] ** 2).mean())) if mask.any() else float("nan")

    by_gap = {}
    for label, lo, hi in gap_bins(rate_hz):
        m = (k >= lo) & (k <= hi)
        by_gap[label] = {"rmse_mm": rmse_mm(m), "steps": int(m.sum())}

    n_total = len(k)
    out = {
        "rmse_lost_mm": rmse_mm(lost),
        "rmse_all_mm": rmse_mm(scored),
        **_per_target(err[lost], y[lost], z_err[lost], ""),
        **_per_target(err[scored], y[scored], z_err[scored], "_all"),
        "rmse_by_gap": by_gap,
        "loss_rate": float(1.0 - np.concatenate(receiveds).mean()) if n_total else float("nan"),
        "lost_steps": int(lost.sum()),
        "scored_steps": int(scored.sum()),
        "steps": int(n_total),
        "metric_steps": "lost",  # r2_axis, accuracy_axis, z_* are on lost steps; *_all on all scored steps
    }
    return out
