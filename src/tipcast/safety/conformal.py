"""Fitting the bound on calibration streams (validation user C only): the per-bin conformal quantiles of the
normalised scores and σ's default (``calibrate``), and the pieces it is made of (``calibration_scores``,
``head_factors``, ``fit_quantiles``), which the selection experiments reuse when only β or α changes. The
bound itself and what it normalises by: ``tipcast.safety.bounds``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tipcast.estimators.base import Estimator
from tipcast.network.stream import ReceivedStream, frames_since_received, last_received_index, stream_rate
from tipcast.protocol.metrics import GAP_BINS
from tipcast.safety.bounds import ConformalBound, conformal_quantile
from tipcast.safety.shadow import arm_norms


def calibration_scores(bound: ConformalBound, streams: Sequence[ReceivedStream],
                       estimator: Estimator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per (lost tick, arm) of the calibration streams: k, error ‖p̂ − p‖ and σ (NaN where unscored yet),
    plus the (n_streams, 2) σ at each stream's end (for ``sigma_default``)."""
    ks, errs, sigmas, finals = [], [], [], []
    if streams and stream_rate(streams, "calibrate") != bound.rate_hz:
        raise ValueError(f"calibrate: streams at {stream_rate(streams)} Hz for a bound of {bound.rate_hz} Hz "
                         "ticks (its bins are in seconds: make it with the streams' rate)")
    for s in streams:
        est = estimator.estimate(s)
        received = estimator.admitted(s)  # a frame the estimator's gate refuses is a lost tick here too
        k = frames_since_received(received)
        _, _, sig = bound.reference.offline(s.trial.frames, received)  # σ_1 after each tick, as stepped
        lost = k >= 1
        ks.append(np.repeat(k[lost], 2))
        errs.append(arm_norms(est - s.truth)[lost].ravel())
        sigmas.append(sig[lost].ravel())
        finals.append(sig[-1].copy() if len(s) else np.full(2, np.nan))
    return np.concatenate(ks), np.concatenate(errs), np.concatenate(sigmas), np.stack(finals)


def head_factors(bound: ConformalBound, streams: Sequence[ReceivedStream], estimator: Estimator
                 ) -> np.ndarray:
    """Per (lost tick, arm), in ``calibration_scores``' order: s(min(k, H_s))^β_s, the error head's factor
    at the lost tick's anchor (``bound.scaled``; the estimator must have a head)."""
    out = []
    for s in streams:
        scales = estimator.error_scale_tables(s)
        if scales is None:
            raise ValueError(f"calibrate: the bound uses an error head's scales (scale_power "
                             f"{bound.scale_power.tolist()}), and {estimator.name} has no error head")
        received = estimator.admitted(s)
        last = last_received_index(received)
        k = np.where(last >= 0, np.arange(len(s)) - last, -1)
        lost = k >= 1
        out.append(bound.scale_factor(scales[last[lost]], k[lost]).ravel())
    return np.concatenate(out) if out else np.zeros(0)


def calibrate(bound: ConformalBound, streams: Sequence[ReceivedStream],
              estimator: Estimator) -> ConformalBound:
    """Fit ``bound.quantiles`` (per k-bin) and ``sigma_default`` on calibration streams (user C only); with
    ``bound.scaled`` the scores are normalised by the estimator's error head too."""
    head = head_factors(bound, streams, estimator) if bound.scaled else None
    return fit_quantiles(bound, *calibration_scores(bound, streams, estimator), head=head)


def _bin_quantiles(scores: np.ndarray, bins: np.ndarray, alpha: float) -> np.ndarray:
    q = np.array([conformal_quantile(scores[bins == b], alpha) for b in range(len(GAP_BINS))])
    # a bin with too few calibration points to bound at this α borrows the next shorter bin's quantile
    for b in range(1, len(GAP_BINS)):
        if not np.isfinite(q[b]):
            q[b] = q[b - 1]
    return q


def fit_quantiles(bound: ConformalBound, k: np.ndarray, err: np.ndarray, sigma: np.ndarray,
                  finals: np.ndarray, head: np.ndarray | None = None) -> ConformalBound:
    """``calibrate`` from ``calibration_scores``' output (reused when only β or α changes); ``head``
    (``head_factors``) is the error head's factor per score (required when ``bound.scaled``)."""
    if len(k) == 0:
        raise ValueError("calibrate: the calibration streams have no lost tick after a packet")
    with np.errstate(all="ignore"):
        default = np.nanmedian(finals, axis=0)  # (2,); NaN only if no stream had two packets in a row
    bound.sigma_default = np.where(np.isnan(default), 1e-3, default)
    arm = np.tile([0, 1], len(k) // 2)
    sigma = np.where(np.isnan(sigma), bound.sigma_default[arm], sigma)
    bins = bound.k_bin(k)
    scale = np.maximum(sigma, 1e-9) ** bound.power[bins] * bound.k_factor(k)
    if bound.scaled:
        if head is None or len(head) != len(err):
            raise ValueError("fit_quantiles: a bound with an error head needs its factor per score (head)")
        scale = scale * head
    bound.quantiles = _bin_quantiles(err / scale, bins, bound.alpha)
    return bound
