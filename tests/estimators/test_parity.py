"""One law, one place: for every estimator, stepping a stream tick by tick (the live path) gives the batched
``estimate`` (the offline path) and ``lost_tables`` (the bound's shadows), exactly or to 1e-12 mm where the
float order differs (a neural model's batched forward passes: its batch-1 and batched matrix products
round differently in float32, so there the bound is the model's own precision, stated per estimator).

Every estimator: the six classical ones, ``combined`` over all six (every shadow law) and around a small
neural network, and a ``NeuralEstimator``; the plausibility gate included (a forged frame in each stream).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tests.estimators.test_combined import _neural
from tests.training.helpers import random_stream, short_trials

from tipcast.estimators import ESTIMATORS, make_estimator
from tipcast.kinematics.schema import SCHEMA

torch.set_num_threads(1)
MM = 1e-3  # metres per millimetre
#: the largest |step − batch| allowed, metres: 1e-12 mm, or the float32 model's batch-1 vs batched forwards
TOLERANCE = {**{name: 1e-12 * MM for name in ESTIMATORS}, "combined-classical": 1e-12 * MM,
             "neural": 1e-9, "combined-neural": 1e-9}
HORIZON = 15  # lost tables checked up to here


def _streams():
    trials = short_trials(4, T=220)
    rng = np.random.default_rng(3)
    train = [random_stream(t, rng) for t in trials[:2]]
    val = [random_stream(t, rng) for t in trials[2:3]]
    test = [random_stream(trials[3], rng, condition=c) for c in ("c3", "b1")]
    # a forged packet (20 cm off) the gate must refuse the same way on both paths
    s = test[1]
    t = int(np.flatnonzero(s.received)[len(np.flatnonzero(s.received)) // 2])
    s.trial.frames[t, SCHEMA.psm_position] += 0.2
    return train, val, test


def _estimator(kind: str, train, val):
    if kind in ESTIMATORS:
        return make_estimator(kind).fit(train)
    if kind == "combined-classical":
        return make_estimator("combined", classical=tuple(ESTIMATORS), k_max_s=12 / 30,
                              shadow_every_s=3 / 30).fit(train, weight_streams=val)
    if kind == "neural":
        return _neural(beyond_horizon="decay", beyond_tau=3.0).fit(train)
    return make_estimator("combined", neural=_neural(), k_max_s=12 / 30, shadow_every_s=3 / 30).fit(train,
                                                                                      weight_streams=val)


def _stepped(est, stream) -> tuple[np.ndarray, np.ndarray]:
    """The live path: ``reset``, then ``step`` (and ``prepare`` between ticks); ``lost_table`` after every
    admitted tick, NaN elsewhere (what ``lost_tables`` gives)."""
    est.reset()
    out = np.empty((len(stream), 6))
    tables = np.full((len(stream), HORIZON, 6), np.nan)
    for t in range(len(stream)):
        frame = stream.trial.frames[t] if stream.received[t] else None
        out[t] = est.step(frame, stream.features[t])
        if frame is not None and est.last_rejected is None:
            tables[t] = est.lost_table(HORIZON)
        est.prepare()
    return out, tables


@pytest.mark.parametrize("kind", [*ESTIMATORS, "combined-classical", "neural", "combined-neural"])
def test_stepping_equals_the_batch_estimate(kind: str) -> None:
    train, val, test = _streams()
    est = _estimator(kind, train, val)
    tol = TOLERANCE[kind]
    refused = 0
    for s in test:
        batch, tables = est.estimate(s), est.lost_tables(s, HORIZON)
        refused += sum(est.gate_counts.values())
        step, step_tables = _stepped(est, s)
        assert np.abs(step - batch).max() <= tol, (kind, np.abs(step - batch).max())
        both = ~np.isnan(tables)
        np.testing.assert_array_equal(both, ~np.isnan(step_tables))
        assert np.abs(step_tables[both] - tables[both]).max() <= tol
    assert refused >= 1  # the forged packet went through the gate on both paths


@pytest.mark.parametrize("name", ["hold-last", "linear", "velocity", "damped-velocity", "kalman-cv",
                                  "kalman-ca"])
def test_classical_paths_are_bit_identical(name: str) -> None:
    """Where no float32 model is involved the two paths evaluate the same law with the same float order:
    not just close, equal."""
    train, val, test = _streams()
    est = _estimator(name, train, val)
    for s in test:
        step, step_tables = _stepped(est, s)
        np.testing.assert_array_equal(step, est.estimate(s))
        np.testing.assert_array_equal(step_tables, est.lost_tables(s, HORIZON))
