"""The bound over a whole stream: ``bound_stream`` (vectorised, for offline scoring) and
``bound_stream_steps`` (one causal ``ConformalBound.step`` per tick, the live path): the same numbers
(tested)."""

from __future__ import annotations

import numpy as np

from tipcast.kinematics.schema import SCHEMA
from tipcast.network.stream import ReceivedStream, last_received_index
from tipcast.protocol.metrics import GAP_BINS
from tipcast.safety.bounds import ConformalBound
from tipcast.safety.shadow import arm_norms


def bound_stream_steps(bound: ConformalBound, stream: ReceivedStream, estimates: np.ndarray,
                       tables: np.ndarray | None = None, scales: np.ndarray | None = None) -> np.ndarray:
    """(T, 2) radii of a whole stream, one causal ``step`` per tick (the live path; ``bound_stream`` is
    its vectorised twin). ``tables``: ``lost_tables`` of the estimator on the stream; ``scales``: with an
    error head, its ``error_scale_tables``."""
    bound.reset()
    frames, received = stream.trial.frames, stream.received
    _check_inputs(bound, tables, scales, "bound_stream_steps")
    assert tables is not None
    return np.stack([bound.step(frames[t] if received[t] else None, estimates[t],
                                tables[t] if received[t] else None,
                                scales[t] if bound.scaled and received[t] else None)
                     for t in range(len(stream))])


def _check_inputs(bound: ConformalBound, tables: np.ndarray | None, scales: np.ndarray | None,
                  where: str) -> None:
    if tables is None:
        raise ValueError(f"{where}: the bound's online update needs the estimator's lost tables "
                         "(Estimator.lost_tables)")
    if bound.scaled and scales is None:
        raise ValueError(f"{where}: a bound with an error head needs the estimator's error scales "
                         "(Estimator.error_scale_tables)")


def bound_stream(bound: ConformalBound, stream: ReceivedStream, estimates: np.ndarray,
                 tables: np.ndarray | None = None, scales: np.ndarray | None = None) -> np.ndarray:
    """(T, 2) radii of a whole stream: the numbers of ``reset`` + one ``step`` per tick (tested equal),
    with θ left as stepping leaves it (carried to the next stream); the rest of the per-stream state is
    reset, not advanced. Why vectorised: stepping costs ~30 small numpy calls per tick, which made the
    bound the slowest part of offline scoring. Only the online update (θ) is a tick-by-tick loop, over
    the received ticks, on precomputed arrays; the shadows and σ_1 are ``ShadowReference.offline``.
    ``tables`` (T, H_fb, 6): the estimator's lost table at each received tick
    (``Estimator.lost_tables``); its anchors' forecasts are the shadows then. ``scales`` (T, H_s, 2): with
    an error head (``bound.scaled``), the estimator's ``error_scale_tables``."""
    _check_inputs(bound, tables, scales, "bound_stream")
    if float(stream.trial.rate_hz) != bound.rate_hz:  # its bins are in seconds: another rate, other ticks
        raise ValueError(f"bound_stream: a {stream.trial.rate_hz} Hz stream, a bound of {bound.rate_hz} Hz")
    bound.reset()
    T = len(stream)
    received = np.asarray(stream.received, bool)
    pos = stream.trial.frames[:, SCHEMA.psm_position]
    _, ok, sigma1 = bound.reference.offline(stream.trial.frames, received)
    assert tables is not None
    err = own_shadow_errors(tables, pos, ok)
    out = np.full((T, 2), np.inf)
    out[received] = arm_norms(estimates[received] - pos[received])
    last = last_received_index(received)
    lost = ~received & (last >= 0)
    if not bound.calibrated:
        out[lost] = np.nan
        return out
    assert bound.quantiles is not None
    theta_at = np.empty((T, len(GAP_BINS), 2))  # θ after each tick's update (read at the lost ticks)
    theta_at[:] = bound.theta
    if bound.gamma > 0:
        _adapt_offline(bound, err, ok, sigma1, theta_at, scales)
    k = np.arange(T) - last
    kl = np.maximum(k[lost], 1)
    b = bound.k_bin(kl)
    sig = np.where(np.isnan(sigma1[lost]), bound.sigma_default, sigma1[lost])
    th = theta_at[last[lost], b]
    out[lost] = (bound.quantiles[b, None] * sig ** bound.power[b, None] * bound.k_factor(kl)[:, None]
                 * np.exp(th))
    if bound.scaled:
        assert scales is not None
        out[lost] *= bound.scale_factor(scales[last[lost]], kl)
    return out


def own_shadow_errors(tables: np.ndarray, pos: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(T, H, 2): at tick t, row h−1 is the error of the lost table of tick t − h at its step h (0 where
    ``ok``, the reference's anchor mask, is False): the bounded estimator's own shadow errors, as
    ``ConformalBound.prepare`` scores them tick by tick."""
    T, H = ok.shape
    if tables.shape != (T, H, 6):
        raise ValueError(f"lost tables of shape {tables.shape}, expected {(T, H, 6)}")
    src = np.arange(T)[:, None] - np.arange(1, H + 1)[None, :]
    fc = tables[np.maximum(src, 0), np.arange(H)[None, :]]  # (T, H, 6)
    return np.where(ok[:, :, None], arm_norms(np.where(ok[:, :, None], fc, 0.0) - pos[:, None, :]), 0.0)


def _adapt_offline(bound: ConformalBound, err: np.ndarray, ok: np.ndarray, sigma1: np.ndarray,
                   theta_at: np.ndarray, scales: np.ndarray | None = None) -> None:
    """``ConformalBound._adapt`` at every received tick with a shadow, in order, on the whole stream's
    arrays; fills ``theta_at`` (θ after each tick) and leaves ``bound.theta`` at the stream's end."""
    T, H = ok.shape
    hb = bound.k_bin(np.arange(1, H + 1))
    q = bound.quantiles
    assert q is not None
    # σ_1 right after each anchor, row h−1 for the anchor h ticks back (``anchor_sigma``), NaN → default
    src = np.arange(T)[:, None] - np.arange(1, H + 1)[None, :]
    sig = np.where((src >= 0)[:, :, None], sigma1[np.maximum(src, 0)], np.nan)
    sig = np.where(np.isnan(sig), bound.sigma_default, sig)
    ticks = np.flatnonzero(ok.any(axis=1))
    # (n, H, 2): r before the e^θ factor
    h = np.arange(1, H + 1)
    base = q[hb, None] * sig[ticks] ** bound.power[hb, None] * bound.k_factor(h)[:, None]
    if bound.scaled:  # the anchor h ticks back's scales at its step h (1 where there is no anchor: unused)
        assert scales is not None
        col = np.minimum(h, bound.scale_horizon) - 1
        rows = np.where((src[ticks] >= 0)[:, :, None], scales[np.maximum(src[ticks], 0), col[None, :]], 1.0)
        base = base * np.where(np.isnan(rows), 1.0, rows) ** bound.scale_power[hb][None, :, None]
    okf = ok[ticks].astype(float)
    bin_of_h = (np.arange(len(GAP_BINS))[:, None] == hb[None, :]).astype(float)  # one-hot (bin, h)
    counts = okf @ bin_of_h.T  # (n, bins)
    theta = bound.theta
    gamma, alpha = bound.gamma, bound.alpha
    prev = 0
    for j, t in enumerate(ticks):
        theta_at[prev:t] = theta
        r = base[j] * np.exp(theta[hb])
        miss = (err[t] > r) & ok[t][:, None]
        misses = bin_of_h @ miss.astype(float)
        seen = counts[j] > 0
        theta[seen] += gamma * (misses[seen] / counts[j, seen, None] - alpha)
        prev = t
    theta_at[prev:] = theta
