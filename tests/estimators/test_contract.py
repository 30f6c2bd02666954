"""scikit-learn's contract: parameters only at construction, fitted attributes only after ``fit``, a clear
``NotFittedError`` before it, ``get_params`` / ``set_params``; the neural estimator's construction paths."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tests.training.helpers import CFG, PRIOR, short_trials, stats_for

from tipcast.estimators import (
    ESTIMATORS,
    DampedVelocity,
    KalmanCV,
    NotFittedError,
    VelocityExtrapolation,
    make_estimator,
)
from tipcast.estimators.neural import NeuralEstimator, TrainedNetwork
from tipcast.neural.models import build_model

from .helpers import make_stream, random_walk_trial, training_streams

NAMES = list(ESTIMATORS)
FITTED = {  # what fit learns, per estimator (every one also its plausibility gate, ``gate_``)
    "hold-last": {"mean_position_", "gate_"},
    "linear": {"mean_position_", "gate_"},
    "velocity": {"mean_position_", "gate_", "gain_"},
    "damped-velocity": {"mean_position_", "gate_", "gain_", "tau_"},
    "kalman-cv": {"mean_position_", "gate_", "process_noise_", "measurement_noise_", "tuning_"},
    "kalman-ca": {"mean_position_", "gate_", "process_noise_", "measurement_noise_", "tuning_"},
}
PARAMS = {
    "hold-last": {},
    "linear": {},
    "velocity": {"gain": None, "fit_on": "one-step"},
    "damped-velocity": {"gain": None, "tau": None},
    "kalman-cv": {"process_noise": None, "measurement_noise": None, "rate_var": 1e-6},
    "kalman-ca": {"process_noise": None, "measurement_noise": None, "rate_var": 1e-6},
}


def _streams(seed: int = 0):
    return training_streams(np.random.default_rng(seed), 2, 300)


def _fitted_attributes(est) -> set[str]:
    return {k for k in vars(est) if k.endswith("_") and not k.startswith("_")}


@pytest.mark.parametrize("name", NAMES)
def test_fitted_attributes_exist_only_after_fit(name: str) -> None:
    est = make_estimator(name)
    assert _fitted_attributes(est) == set()
    assert not hasattr(est, "mean_position_")
    stream = _streams()[0]
    for call in (lambda: est.estimate(stream), lambda: est.step(None), est.reset, est.fitted_params):
        with pytest.raises(NotFittedError, match=r"call fit\(training_streams\)"):
            call()
    with pytest.raises(NotFittedError, match="mean_position_ does not exist yet"):
        _ = est.mean_position_
    assert est.fit(_streams()) is est
    assert _fitted_attributes(est) == FITTED[name]
    assert est.estimate(stream).shape == (len(stream), 6)


@pytest.mark.parametrize("name", NAMES)
def test_get_params_are_the_constructor_parameters(name: str) -> None:
    est = make_estimator(name)
    assert est.get_params() == PARAMS[name]
    fitted = make_estimator(name).fit(_streams())
    assert fitted.get_params() == PARAMS[name]  # fitting changes no parameter
    clone = type(est)(**fitted.get_params())
    stream = _streams(1)[0]
    np.testing.assert_array_equal(clone.fit(_streams()).estimate(stream), fitted.estimate(stream))
    assert repr(make_estimator("damped-velocity", tau=3.0)) == "DampedVelocity(gain=None, tau=3.0)"


def test_set_params_validates_and_forgets_the_fit() -> None:
    streams = _streams()
    est = DampedVelocity().fit(streams)
    assert est.set_params(tau=3.0) is est and est.get_params() == {"gain": None, "tau": 3.0}
    with pytest.raises(NotFittedError):  # the fitted tau_ / gain_ belonged to the old parameters
        est.estimate(streams[0])
    est.fit(streams)
    assert est.tau_ == 3.0
    fresh = DampedVelocity(tau=3.0).fit(streams)
    np.testing.assert_array_equal(est.estimate(streams[0]), fresh.estimate(streams[0]))
    with pytest.raises(ValueError, match="unknown parameter.*nope.*expected gain, tau"):
        est.set_params(nope=1)
    with pytest.raises(ValueError, match="tau must be > 0"):
        est.set_params(tau=-1.0)
    assert est.tau == 3.0 and est.tau_ == 3.0  # a rejected change changes nothing
    with pytest.raises(ValueError, match="fit_on"):
        VelocityExtrapolation().set_params(fit_on="nope")
    with pytest.raises(ValueError, match="process_noise must be > 0"):
        KalmanCV(process_noise=0.0)


def test_a_failed_fit_leaves_the_estimator_as_it_was() -> None:
    clean = make_stream(random_walk_trial(np.random.default_rng(0), 50), np.ones(50, bool))
    est = DampedVelocity()
    with pytest.raises(ValueError, match="no lost step"):
        est.fit([clean])
    assert _fitted_attributes(est) == set()  # not half fitted (no mean_position_ without tau_)
    est.fit(_streams())
    before = dict(vars(est))
    with pytest.raises(ValueError, match="no lost step"):
        est.fit([clean])
    assert est.tau_ == before["tau_"] and est.mean_position_ is before["mean_position_"]
    with pytest.raises(ValueError, match="at least one training stream"):
        est.fit([])


# -- NeuralEstimator --------------------------------------------------------------------------------------
def _network(projection=None) -> TrainedNetwork:
    torch.manual_seed(0)
    return TrainedNetwork(build_model("gru", CFG, {"d_model": 8}), CFG, stats_for(short_trials(1, T=120)),
                          PRIOR, projection)


def test_neural_needs_a_trained_network() -> None:
    est = NeuralEstimator(beyond_horizon="prior", batch_size=7)
    assert _fitted_attributes(est) == set()
    stream = _streams()[0]
    for call in (lambda: est.estimate(stream), lambda: est.fit([stream]), lambda: est.model):
        with pytest.raises(NotFittedError, match=r"from_checkpoint\(path\) or .from_parts\(network\)"):
            call()
    with pytest.raises(ValueError, match="beyond_horizon"):
        NeuralEstimator(beyond_horizon="nope")
    ready = NeuralEstimator.from_parts(_network(), beyond_horizon="prior")
    assert _fitted_attributes(ready) == {"mean_position_"}  # the network is a parameter, not fitted
    assert ready.network is ready.network_ and ready.get_params(deep=False)["network"] is ready.network
    np.testing.assert_array_equal(ready.mean_position_, np.zeros(6))  # a checkpoint stores no mean
    ready.fit([stream])
    np.testing.assert_allclose(ready.mean_position_, stream.truth.mean(axis=0))
    assert ready.estimate(stream).shape == (len(stream), 6)


def test_with_model_keeps_every_other_field() -> None:
    box = {"box_lo": [-1.0] * 6, "box_hi": [1.0] * 6, "eps_sync": [1e-3] * 6}
    est = NeuralEstimator.from_parts(_network(box), beyond_horizon="prior", batch_size=7, num_threads=1,
                                     name="mine").fit(_streams())
    other = build_model("gru", CFG, {"d_model": 8})
    copy = est.with_model(other, name="mine[x]")
    assert copy.model is other and copy.name == "mine[x]"
    assert {**copy.get_params(), "name": "mine", "network": est.network} == est.get_params()
    for f in dataclasses.fields(TrainedNetwork):
        if f.name != "model":
            assert getattr(copy.network_, f.name) is getattr(est.network_, f.name), f.name
    assert copy.projection == box and copy.projector is not None
    np.testing.assert_array_equal(copy.mean_position_, est.mean_position_)
    assert _fitted_attributes(copy) == _fitted_attributes(est)  # no fitted attribute left behind
    # the copy owns its buffers: estimating with one does not disturb the other's step state
    assert copy._ring is not est._ring
