"""Each estimator on hand-made streams, the vectorised ``estimate`` against the step loop, the registry."""

from __future__ import annotations

import numpy as np
import pytest

from tipcast.estimators import (
    ESTIMATORS,
    DampedVelocity,
    Estimator,
    HoldLast,
    KalmanCA,
    KalmanCV,
    LinearExtrapolation,
    VelocityExtrapolation,
    make_estimator,
)
from tipcast.kinematics.schema import DT
from tipcast.network.stream import frames_since_received, last_received_index

from .helpers import bursty_received, make_stream, make_trial, random_walk_trial, training_streams

NAMES = list(ESTIMATORS)


def _fitted(name: str, seed: int = 0) -> Estimator:
    rng = np.random.default_rng(seed)
    streams = training_streams(rng, 3, 400)
    return make_estimator(name).fit(streams)


def step_loop(est: Estimator, stream) -> np.ndarray:
    est.reset()
    return np.array([est.step(stream.observed_frame(t), stream.features[t]) for t in range(len(stream))])


def test_registry_has_the_six_names():
    assert NAMES == ["hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca"]
    assert isinstance(make_estimator("damped-velocity", tau=5.0), DampedVelocity)
    with pytest.raises(KeyError, match="unknown estimator 'nope'"):
        make_estimator("nope")


def test_gap_helpers():
    rec = np.array([0, 1, 0, 0, 1, 1, 0], bool)
    assert last_received_index(rec).tolist() == [-1, 1, 1, 1, 4, 5, 5]
    assert frames_since_received(rec).tolist() == [-1, 0, 1, 2, 0, 0, 1]


@pytest.mark.parametrize("name", NAMES)
def test_estimate_equals_step_loop(name):
    est = _fitted(name)
    rng = np.random.default_rng(7)
    for T in (1, 5, 250):
        stream = make_stream(random_walk_trial(rng, T, "T_E001"), bursty_received(rng, T, first_lost=2))
        np.testing.assert_allclose(est.estimate(stream), step_loop(est, stream), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_training_mean_before_the_first_packet(name):
    est = _fitted(name)
    trial = random_walk_trial(np.random.default_rng(1), 50)
    rec = np.ones(50, bool)
    rec[:10] = False
    out = est.estimate(make_stream(trial, rec))
    np.testing.assert_array_equal(out[:10], np.broadcast_to(est.mean_position_, (10, 6)))
    # a received tick reproduces the measured position for the extrapolators (Kalman: close to it)
    tol = 1e-15 if not name.startswith("kalman") else 1e-4
    np.testing.assert_allclose(out[10], trial.psm_position[10], atol=tol)


def test_hold_last_holds():
    pos = np.arange(10.0)[:, None] * np.ones(6) * 1e-3
    rec = np.array([1, 1, 0, 0, 0, 1, 0, 1, 1, 0], bool)
    stream = make_stream(make_trial(pos), rec)
    out = HoldLast().fit([stream]).estimate(stream)
    expected_src = [0, 1, 1, 1, 1, 5, 5, 7, 8, 8]
    np.testing.assert_array_equal(out, pos[expected_src])


def test_linear_extrapolation_is_exact_on_a_line_with_uneven_gaps():
    t = np.arange(40.0)
    pos = 0.01 + np.outer(t, [1, -2, 3, 0.5, 0, -1]) * 1e-4
    rng = np.random.default_rng(3)
    rec = rng.random(40) < 0.5
    rec[:2] = [True, False]
    rec[5] = True
    stream = make_stream(make_trial(pos), rec)
    out = LinearExtrapolation().fit([stream]).estimate(stream)
    first_slope = np.flatnonzero(rec)[1]
    np.testing.assert_allclose(out[first_slope:], pos[first_slope:], atol=1e-15)
    # one packet only: it holds
    np.testing.assert_array_equal(out[1], pos[0])


def test_velocity_extrapolation_is_exact_for_constant_velocity():
    v = np.array([0.01, -0.02, 0.005, 0.0, 0.03, -0.01])  # m/s
    t = np.arange(60)[:, None] * DT
    pos = 0.1 + t * v
    trial = make_trial(pos, np.broadcast_to(v, pos.shape).copy())
    rec = np.ones(60, bool)
    rec[10:40] = False
    stream = make_stream(trial, rec)
    est = VelocityExtrapolation().fit([stream])
    assert est.gain_ == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(est.estimate(stream), pos, atol=1e-12)


def test_velocity_gain_fit_recovers_a_scaled_velocity_column():
    # the recorded velocity is 2x the true one: the least-squares gain must be 0.5
    v = np.array([0.01, -0.02, 0.005, 0.01, 0.03, -0.01])
    pos = 0.1 + np.arange(100)[:, None] * DT * v
    trial = make_trial(pos, np.broadcast_to(2 * v, pos.shape).copy())
    rec = np.random.default_rng(0).random(100) < 0.6
    rec[0] = True
    for fit_on in ("one-step", "lost-steps"):
        est = VelocityExtrapolation(fit_on=fit_on).fit([make_stream(trial, rec)])
        assert est.gain_ == pytest.approx(0.5, rel=1e-9)
    assert VelocityExtrapolation(gain=0.7).fit([make_stream(trial, rec)]).gain_ == 0.7


def test_damped_velocity_recovers_tau_and_gain():
    # Motion whose velocity decays with time constant 6 frames after each packet: displacement after k frames
    # is g·v·Δt·τ(1−e^(−k/τ)). Build each lost run from its last received state, so the model is exact.
    tau, g = 6.0, 0.8
    rng = np.random.default_rng(5)
    T = 400
    rec = bursty_received(rng, T, p_loss=0.4, mean_burst=8, first_lost=0)
    rec[0] = True
    vel = rng.normal(0, 0.02, size=(T, 6))
    pos = np.zeros((T, 6))
    last = last_received_index(rec)
    for t in range(T):
        if rec[t]:
            pos[t] = (pos[t - 1] if t else 0.0) + rng.normal(0, 1e-4, 6)
        else:
            k = t - last[t]
            pos[t] = pos[last[t]] + g * vel[last[t]] * DT * tau * (1 - np.exp(-k / tau))
    est = DampedVelocity().fit([make_stream(make_trial(pos, vel), rec)])
    assert est.tau_ == pytest.approx(tau, rel=0.01)
    assert est.gain_ == pytest.approx(g, rel=0.01)
    # the limit k ≪ τ is the velocity extrapolation, k ≫ τ stops at g·v·Δt·τ
    unit = est.gain_ * DT  # c(k) = g·Δt·b(k)
    assert est.law.coef(np.array(1e-6)) / unit == pytest.approx(1e-6, rel=1e-3)
    assert est.law.coef(np.array(1e6)) / unit == pytest.approx(est.tau_)
    with pytest.raises(ValueError, match="tau"):
        DampedVelocity(tau=0.0)


@pytest.mark.parametrize("cls", [KalmanCV, KalmanCA])
def test_kalman_converges_on_constant_velocity(cls):
    v = np.array([0.01, -0.02, 0.005, 0.0, 0.03, -0.01])
    pos = 0.1 + np.arange(200)[:, None] * DT * v
    rec = np.ones(200, bool)
    rec[1] = False  # one packet only: the velocity is still unknown (prior 0) ...
    rec[150:170] = False  # ... after convergence the prediction through an outage follows the line
    stream = make_stream(make_trial(pos), rec)
    est = cls(process_noise=1e-14, measurement_noise=1e-12).fit([stream])  # fixed noise: fit = the mean only
    assert est.tuning_ == {}
    out = est.estimate(stream)
    err = np.abs(out - pos).max(axis=1)
    assert err[1] == pytest.approx(np.abs(v).max() * DT)
    assert err[100:].max() < 1e-6
    assert np.abs(pos[169] - pos[149]).max() > 1e-2  # and the outage is long enough to matter


@pytest.mark.parametrize("cls", [KalmanCV, KalmanCA])
def test_kalman_tuning_picks_the_grid_minimum(cls):
    rng = np.random.default_rng(2)
    streams = training_streams(rng, 2, 300)
    est = cls().fit(streams)
    rmse = np.array(est.tuning_["rmse_lost_mm"])
    best = int(np.argmin(rmse))
    assert (est.process_noise_, est.measurement_noise_) == (est.tuning_["q"][best], est.tuning_["r"][best])
    assert rmse.max() > rmse.min()  # the grid matters
    # the tuned filter is the one scored: its lost-step RMSE on the training streams is the grid minimum
    sq, n = 0.0, 0
    for s in streams:
        k = frames_since_received(s.received)
        e = est.estimate(s)[k >= 1] - s.truth[k >= 1]
        sq, n = sq + (e**2).sum(), n + e.size
    assert 1e3 * np.sqrt(sq / n) == pytest.approx(rmse.min(), rel=1e-9)


def test_fitting_without_lost_steps_is_a_clear_error():
    trial = random_walk_trial(np.random.default_rng(0), 50)
    clean = make_stream(trial, np.ones(50, bool))
    for est in (VelocityExtrapolation(fit_on="lost-steps"), DampedVelocity(), KalmanCV()):
        with pytest.raises(ValueError, match="no lost step"):
            est.fit([clean])
    # the one-step velocity calibration needs no loss
    assert VelocityExtrapolation().fit([clean]).gain_ > 0
    with pytest.raises(ValueError, match="fit_on"):
        VelocityExtrapolation(fit_on="nope")
