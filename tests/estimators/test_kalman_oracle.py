"""The Kalman estimators against an independent filter: filterpy's ``KalmanFilter``, one per coordinate.

Same model, built independently: F = exp(A·1 frame) by scipy's matrix exponential of the shift matrix A, Q
from filterpy's ``Q_continuous_white_noise``, H = [1, 0, ...], R = r; initialised at the first packet to the
measured position, rates 0, P0 = diag(r, rate_var, ...). filterpy updates with the Joseph form and keeps one
filter (and one P) per coordinate, tipcast the plain form and one P shared by the six, so agreement is a
check of the algebra, not a copy of it.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from scipy.linalg import expm

from tipcast.estimators import KalmanCA, KalmanCV
from tipcast.estimators.gate import PlausibilityGate

from .helpers import bursty_received, make_stream, random_walk_trial, training_streams


def filterpy_estimates(stream, order: int, q: float, r: float, rate_var: float,
                       mean_position: np.ndarray) -> np.ndarray:
    z_all = stream.trial.psm_position
    F = expm(np.eye(order, k=1))  # A = shift: d/dt [p, v, a] = [v, a, 0], dt = 1 frame
    filters = []
    for _ in range(6):
        kf = KalmanFilter(dim_x=order, dim_z=1)
        kf.F, kf.H, kf.R = F, np.eye(1, order), np.array([[r]])
        kf.Q = Q_continuous_white_noise(order, dt=1.0, spectral_density=q)
        filters.append(kf)
    out = np.empty((len(stream), 6))
    started = False
    for t in range(len(stream)):
        got = bool(stream.received[t])
        if not started and not got:
            out[t] = mean_position
            continue
        for i, kf in enumerate(filters):
            if not started:  # first packet: position measured, rates unknown
                kf.x = np.zeros((order, 1))
                kf.x[0, 0] = z_all[t, i]
                kf.P = np.diag([r] + [rate_var] * (order - 1))
            else:
                kf.predict()
                if got:
                    kf.update(np.array([[z_all[t, i]]]))
            out[t, i] = kf.x[0, 0]
        started = True
    return out


@pytest.mark.parametrize("cls", [KalmanCV, KalmanCA])
def test_kalman_equals_filterpy_on_a_lossy_stream(cls) -> None:
    rng = np.random.default_rng(11)
    T = 400
    stream = make_stream(random_walk_trial(rng, T, "T_E001"), bursty_received(rng, T, p_loss=0.35,
                                                                             mean_burst=6, first_lost=4))
    assert (~stream.received[5:]).sum() > 80  # a few hundred ticks, many of them lost, in runs
    # noise values where the filter neither ignores the measurements nor copies them
    q, r = (1e-9, 1e-8) if cls is KalmanCV else (1e-12, 1e-8)
    est = cls(process_noise=q, measurement_noise=r).fit([stream])
    ours = est.estimate(stream)
    ref = filterpy_estimates(stream, cls.order, q, r, est.rate_var, est.mean_position_)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)  # metres
    # the filter does something a trivial rule would not: neither the measurement nor hold-last
    rec = stream.received
    assert np.abs(ours[rec] - stream.truth[rec]).max() > 1e-6
    assert np.abs(np.diff(ours[5:], axis=0)[~rec[6:]]).max() > 1e-6


@pytest.mark.parametrize("cls", [KalmanCV, KalmanCA])
def test_tuned_kalman_equals_filterpy_with_the_tuned_noise(cls) -> None:
    rng = np.random.default_rng(12)
    train = training_streams(rng, 2, 300)
    est = cls().fit(train)
    T = 300
    stream = make_stream(random_walk_trial(rng, T, "T_E002"), bursty_received(rng, T, first_lost=2))
    # random walks wander 30 cm, beyond the training walks' workspace box: widen the gate to cover this one
    # (the oracle checks the filter's arithmetic; the gate is tested in test_gate.py)
    est.set_gate(PlausibilityGate.learn([s.trial for s in train] + [stream.trial]))
    ref = filterpy_estimates(stream, cls.order, est.process_noise_, est.measurement_noise_, est.rate_var,
                             est.mean_position_)
    np.testing.assert_allclose(est.estimate(stream), ref, rtol=0, atol=1e-12)
