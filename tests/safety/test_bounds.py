"""The conformal bound: crepes agrees on the quantiles, causality, plain-data state, coverage, peek_lost."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from tipcast.estimators import make_estimator
from tipcast.estimators.gate import PlausibilityGate
from tipcast.network.stream import frames_since_received
from tipcast.protocol.metrics import GAP_BINS
from tipcast.safety.bounds import BoundConfig, ConformalBound, k_bin
from tipcast.safety.conformal import calibrate, calibration_scores
from tipcast.safety.evaluate import SafetyTrace, interval_metrics
from tipcast.safety.shadow import peek_lost

from .helpers import changed_after, radii, streams

crepes = pytest.importorskip("crepes")


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    train, cal, test = streams(rng, 3), streams(rng, 6), streams(rng, 6)
    dv = make_estimator("damped-velocity").fit(train)
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, BoundConfig(gamma=0.0)), cal, dv)
    return dv, bound, cal, test


@pytest.mark.filterwarnings("ignore:the no. of calibration examples is too small")
def test_mondrian_quantiles_equal_crepes(fitted):
    """Our per-bin normalised split-conformal radius equals crepes' ConformalRegressor (Mondrian, sigmas
    σ^β · k^ρ)."""
    dv, bound, cal, _ = fitted
    k, err, sigma, _ = calibration_scores(bound, cal, dv)
    arm = np.tile([0, 1], len(k) // 2)
    bins = k_bin(k)
    sigma = np.where(np.isnan(sigma), bound.sigma_default[arm], sigma) ** bound.power[bins]
    assert bound.k_power > 0  # the default: the k-scaling is part of what crepes checks
    sigma = sigma * k.astype(float) ** bound.k_power
    cr = crepes.ConformalRegressor().fit(residuals=err, sigmas=sigma, bins=bins)
    probe_bins = np.unique(bins)
    hi = cr.predict_int(np.zeros(len(probe_bins)), sigmas=np.ones(len(probe_bins)), bins=probe_bins,
                        confidence=0.95)[:, 1]
    ours = bound.quantiles[probe_bins]
    finite = np.isfinite(hi)  # crepes says ∞ where a bin is too small; ours borrows the shorter bin's
    assert finite.sum() >= 3
    np.testing.assert_allclose(ours[finite], hi[finite], rtol=1e-12)


def test_radius_is_causal(fitted):
    """Changing the frames after t (values and losses) never changes a radius at or before t."""
    dv, bound, _, test = fitted
    online = {**bound.to_dict(), "gamma": 0.05}  # the online update on (θ from 0: a fresh bound)
    s = test[0]
    r = radii(ConformalBound.from_dict(online), dv, s)
    cut = len(s) // 2
    s2 = changed_after(s, cut)
    r2 = radii(ConformalBound.from_dict(online), dv, s2)
    np.testing.assert_array_equal(r[:cut + 1], r2[:cut + 1])
    assert not np.array_equal(r[cut + 1:], r2[cut + 1:])


def test_state_is_plain_data(fitted):
    dv, bound, _, test = fitted
    b = ConformalBound.from_dict(json.loads(json.dumps(bound.to_dict())))
    s = test[1]
    np.testing.assert_array_equal(radii(bound, dv, s), radii(b, dv, s))


def test_radius_on_received_and_before_first_packet(fitted):
    dv, bound, _, test = fitted
    s = test[2]
    r = radii(bound, dv, s)
    first = int(np.argmax(s.received))
    assert np.all(np.isinf(r[:first]))
    assert np.all(r[first:][s.received[first:]] == 0.0)  # damped velocity outputs the packet itself
    lost = ~s.received
    lost[:first] = False
    assert np.all((r[lost] > 0) & np.isfinite(r[lost]))


def test_coverage_near_nominal_and_online_update_restores_it():
    """Calibrated on one motion scale: ~95 % on the same scale; on 3× faster motion the static bound
    under-covers and the online update brings it back."""
    rng = np.random.default_rng(2)
    train, cal = streams(rng, 3), streams(rng, 12)
    same, faster = streams(rng, 12), streams(rng, 12, scale=3.0)
    dv = make_estimator("damped-velocity").fit(train)
    # the 3x faster walks would trip the plausibility gate learned on the slow ones (its job, tested in
    # tests/estimators/test_gate.py); here every packet must reach the estimator, as the bound assumes
    dv.set_gate(PlausibilityGate.learn([s.trial for s in train + cal + same + faster]))
    static = calibrate(ConformalBound(dv.gain_, dv.tau_, BoundConfig(gamma=0.0)), cal, dv)
    adaptive = ConformalBound.from_dict({**static.to_dict(), "gamma": 0.05})

    def coverage(bound, ss):
        trs = []
        for s in ss:
            e = dv.estimate(s)
            trs.append(SafetyTrace(e, radii(bound, dv, s, e), e, np.zeros((len(s), 2))))
        return interval_metrics([s.truth for s in ss], trs, [s.received for s in ss])["coverage_lost"]

    c_same, c_static = coverage(static, same), coverage(static, faster)
    c_adaptive = coverage(adaptive, faster)
    assert 0.92 <= c_same <= 0.985
    assert c_static < 0.93
    assert c_adaptive >= c_static + 0.02


@pytest.mark.parametrize("name", ["hold-last", "linear", "velocity", "damped-velocity", "kalman-cv"])
def test_peek_lost_is_the_next_lost_step_and_changes_nothing(name):
    rng = np.random.default_rng(3)
    (s,) = streams(rng, 1, T=120)
    est = make_estimator(name).fit(streams(rng, 2, T=120))
    est.reset()
    for t in range(len(s)):
        frame = s.trial.frames[t] if s.received[t] else None
        before = copy.deepcopy(est)
        peek = peek_lost(est)
        np.testing.assert_allclose(peek, copy.deepcopy(est).step(None), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(est.step(frame), before.step(frame))  # peeking changed nothing


def test_oracle_radius_is_the_exact_per_bin_quantile():
    """A bound equal to the oracle covers >= 95 % in every bin, and shaving it by 1 % drops below."""
    rng = np.random.default_rng(4)
    received = np.tile(np.array([True] + [False] * 6 + [True] * 3 + [False] * 2), 200)
    T = len(received)
    truth = rng.normal(0, 1e-3, size=(T, 6))
    est = np.zeros((T, 6))
    trace = SafetyTrace(est, np.zeros((T, 2)), est, np.zeros((T, 2)))
    m = interval_metrics([truth], [trace], [received])
    by = m["coverage_by_gap"]
    assert set(by) == {"1", "2", "3", "4", "5", "6-7"}
    k = frames_since_received(received)
    radius = np.zeros((T, 2))
    for label, lo, hi in GAP_BINS:
        if label in by:
            radius[(k >= lo) & (k <= hi)] = by[label]["oracle_mm"] * 1e-3
    m2 = interval_metrics([truth], [SafetyTrace(est, radius, est, radius)], [received])
    assert m2["coverage_lost"] >= 0.95
    assert m2["radius_mean_mm"] == pytest.approx(m["oracle_radius_mm"])
    m3 = interval_metrics([truth], [SafetyTrace(est, radius * 0.99, est, radius)], [received])
    assert m3["coverage_lost"] < 0.95


def test_radius_grows_as_k_to_the_rho_inside_a_bin(fitted):
    """Inside one bin (the open 31+) the radius scales as k^ρ; a file without ``k_power`` (older) loads with
    ρ = 0, a radius flat in the bin, as it was calibrated."""
    dv, bound, _, test = fitted
    frame = test[0].trial.frames[5]

    def outage(b: ConformalBound) -> np.ndarray:
        b.reset()
        b.step(frame, frame[:6], np.zeros((b.reference.horizon, 6)))  # one packet, then 130 lost ticks
        return np.stack([b.step(None, frame[:6]) for _ in range(130)])

    r = outage(ConformalBound.from_dict(bound.to_dict()))
    assert bound.k_power == pytest.approx(0.75)
    assert k_bin(40) == k_bin(120) == len(GAP_BINS) - 1
    np.testing.assert_allclose(r[119] / r[39], 3.0 ** bound.k_power, rtol=1e-12)
    old = {k: v for k, v in bound.to_dict().items() if k != "k_power"}
    flat = outage(ConformalBound.from_dict(old))
    np.testing.assert_array_equal(flat[119], flat[39])
