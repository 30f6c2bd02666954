"""The online update checks the bounded estimator's own shadow forecasts (its lost tables).

- ``lost_table(K)`` is what stepping K lost ticks would output, for every estimator, and changes nothing;
- the bound's vectorised ``bound_stream`` equals its tick-by-tick ``step`` (the live path) bit for bit;
- for damped velocity, its own shadows are the reference's (the same errors);
- the radius stays causal, and a received tick without a table is a clear error.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch
from tests.estimators.test_combined import _neural
from tests.training.helpers import random_stream, short_trials

from tipcast.estimators import make_estimator
from tipcast.estimators.base import Estimator
from tipcast.estimators.combined import CombinedEstimator
from tipcast.kinematics.schema import SCHEMA
from tipcast.safety.bounds import BoundConfig, ConformalBound
from tipcast.safety.conformal import calibrate
from tipcast.safety.evaluate import run_safety
from tipcast.safety.governor import Governor, Limits
from tipcast.safety.offline import bound_stream, bound_stream_steps, own_shadow_errors

from .helpers import changed_after, streams

torch.set_num_threads(1)
CLASSICAL = ["hold-last", "linear", "velocity", "damped-velocity", "kalman-cv", "kalman-ca"]


def _check_lost_table(est, stream, K: int) -> int:
    """At every tick: lost_table(K) == K lost steps of a deep copy, and asking changed nothing."""
    est.reset()
    checked = 0
    for t in range(len(stream)):
        frame = stream.trial.frames[t] if stream.received[t] else None
        est.step(frame, stream.features[t])
        before = copy.deepcopy(est)
        table = est.lost_table(K)
        twin = copy.deepcopy(before)
        stepped = np.stack([twin.step(None, stream.features[t]) for _ in range(K)])
        np.testing.assert_allclose(table, stepped, rtol=0, atol=1e-12)
        nxt = stream.trial.frames[t + 1] if t + 1 < len(stream) and stream.received[t + 1] else None
        np.testing.assert_array_equal(est.peek_lost(), before.peek_lost())
        if nxt is not None:
            np.testing.assert_array_equal(copy.deepcopy(est).step(nxt), before.step(nxt))
        checked += 1
    return checked


@pytest.mark.parametrize("name", CLASSICAL)
def test_classical_lost_table_is_k_lost_steps(name):
    rng = np.random.default_rng(3)
    (s,) = streams(rng, 1, T=80)
    est = make_estimator(name).fit(streams(rng, 2, T=120))
    assert _check_lost_table(est, s, 25) == len(s)


@pytest.mark.parametrize("beyond", ["hold", "prior", "decay"])
def test_neural_and_combined_lost_table_is_k_lost_steps(beyond):
    params = {"beyond_horizon": beyond} | ({"beyond_tau": 3.0} if beyond == "decay" else {})
    trials = short_trials(3, T=90)
    rng = np.random.default_rng(1)
    train = [random_stream(t, rng) for t in trials[:2]]
    s = random_stream(trials[2], rng)
    ne = _neural(**params).fit(train)
    _check_lost_table(ne, s, 14)  # horizon 6: the beyond-horizon rule is in the table too
    ce = CombinedEstimator(neural=_neural(**params), k_max_s=12 / 30, shadow_every_s=3 / 30).fit(train)
    _check_lost_table(ce, s, 14)


@pytest.fixture(scope="module")
def calibrated():
    rng = np.random.default_rng(0)
    train, cal, test = streams(rng, 3), streams(rng, 6), streams(rng, 3)
    lin = make_estimator("linear").fit(train)
    dv = make_estimator("damped-velocity").fit(train)
    bound = calibrate(ConformalBound(dv.gain_, dv.tau_, BoundConfig(gamma=0.05, feedback_horizon=20)),
                      cal, lin)
    return lin, dv, bound, test


def _own(bound: ConformalBound) -> ConformalBound:
    """A fresh copy (θ from 0)."""
    return ConformalBound.from_dict(bound.to_dict())


def test_offline_equals_stepping_and_differs_from_the_reference(calibrated):
    lin, dv, bound, test = calibrated
    H = bound.reference.horizon
    for s in test:
        est, tabs = lin.estimate(s), lin.lost_tables(s, H)
        own = bound_stream(_own(bound), s, est, tabs)
        np.testing.assert_array_equal(own, bound_stream_steps(_own(bound), s, est, tabs))
        lost = ~s.received & (np.cumsum(s.received) > 0)
        # linear extrapolation is not the damped-velocity reference: its own misses move θ differently
        # from the reference's shadows (damped velocity's own tables)
        ref = bound_stream(_own(bound), s, est, copy.deepcopy(dv).set_gate(None).lost_tables(s, H))
        assert not np.array_equal(own[lost], ref[lost])


def test_damped_velocity_own_shadows_are_the_reference(calibrated):
    _, dv, bound, test = calibrated
    dv = copy.deepcopy(dv).set_gate(None)  # the gate's box clamp is the estimator's, not the reference's
    ref = bound.reference
    for s in test:
        err, ok, _ = ref.offline(s.trial.frames, s.received)
        own = own_shadow_errors(dv.lost_tables(s, ref.horizon), s.trial.frames[:, SCHEMA.psm_position], ok)
        assert ok.any()
        np.testing.assert_allclose(own, err, rtol=1e-12, atol=1e-18)


def test_run_safety_passes_the_tables(calibrated):
    lin, _, bound, test = calibrated
    s = test[0]
    limits = Limits.from_trials([x.trial for x in test])
    tr = run_safety(s, lin, _own(bound), Governor(limits))
    H = bound.reference.horizon
    seen = replace(s, received=lin.admitted(s))  # what the bound sees: the gate's refusals are lost ticks
    np.testing.assert_array_equal(tr.radius, bound_stream(_own(bound), seen, lin.estimate(s),
                                                          lin.lost_tables(s, H)))


def test_own_radius_is_causal(calibrated):
    lin, _, bound, test = calibrated
    s = test[1]
    H = bound.reference.horizon
    r = bound_stream(_own(bound), s, lin.estimate(s), lin.lost_tables(s, H))
    cut = len(s) // 2
    s2 = changed_after(s, cut)
    r2 = bound_stream(_own(bound), s2, lin.estimate(s2), lin.lost_tables(s2, H))
    np.testing.assert_array_equal(r[:cut + 1], r2[:cut + 1])


def test_a_received_tick_without_its_table_is_a_clear_error(calibrated):
    lin, _, bound, test = calibrated
    s = test[0]
    b = _own(bound)
    with pytest.raises(ValueError, match="lost tables"):
        bound_stream(b, s, lin.estimate(s))
    b.reset()
    t = int(np.argmax(s.received))
    b.step(s.trial.frames[t], s.truth[t])
    assert b.owes_table
    with pytest.raises(ValueError, match="lost_table"):
        b.prepare()
    b.step(s.trial.frames[t], s.truth[t], np.zeros((3, 6)))
    with pytest.raises(ValueError, match="shape"):
        b.prepare()
    with pytest.raises(ValueError, match="carry=False is a variant that was removed"):
        ConformalBound.from_dict({**bound.to_dict(), "carry": False})


def test_neural_lost_tables_batched_equal_stepping():
    """The batched forecasts of ``lost_tables`` are the step path's, the gate's refusals included."""
    trials = short_trials(3, T=90)
    rng = np.random.default_rng(4)
    train = [random_stream(t, rng) for t in trials[:2]]
    s = random_stream(trials[2], rng)
    ne = _neural(beyond_horizon="decay", beyond_tau=3.0).fit(train)
    frames = s.trial.frames.copy()
    t = int(np.flatnonzero(s.received)[10])
    frames[t, SCHEMA.psm_position] += 1.0  # a forged jump the gate refuses: no table there
    s = replace(s, trial=replace(s.trial, frames=frames))
    fast, slow = ne.lost_tables(s, 14), Estimator._lost_tables(ne, s, 14)
    assert np.isnan(fast[t]).all() and np.isnan(slow[t]).all()
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow))
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)


@pytest.mark.parametrize("which", ["damped-velocity", "velocity", "combined"])
def test_vectorised_lost_tables_equal_stepping(which):
    trials = short_trials(3, T=120)
    rng = np.random.default_rng(6)
    train = [random_stream(t, rng) for t in trials[:2]]
    s = random_stream(trials[2], rng)
    if which == "combined":
        est = CombinedEstimator(neural=_neural(beyond_horizon="decay", beyond_tau=3.0), k_max_s=12 / 30,
                                shadow_every_s=3 / 30).fit(train, weight_streams=train[:1])
    else:
        est = make_estimator(which).fit(train)
    fast, slow = est.lost_tables(s, 16), Estimator._lost_tables(est, s, 16)  # 16 > k_max: the far rule
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(slow))
    assert (~np.isnan(fast[:, 0, 0])).sum() > 30
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
