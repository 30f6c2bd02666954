"""combined's stacking rule: least-squares weights per bin, step == estimate, converges, guarded."""

from __future__ import annotations

import numpy as np
import pytest
from tests.estimators.helpers import bursty_received, make_stream
from tests.estimators.test_combined import _linear_motion, _neural, _step_loop
from tests.training.helpers import random_stream, short_trials

from tipcast.estimators.combined import CombinedEstimator
from tipcast.estimators.stacking import W_CLIP, reference_index, stack_values, stack_weights
from tipcast.safety.shadow import peek_lost


@pytest.fixture(scope="module", params=[(("damped-velocity",), None),
                                        (("hold-last", "linear", "damped-velocity"), 50.0)],
                ids=["default-pair", "four-weak-prior"])
def fitted(request) -> tuple[CombinedEstimator, list]:
    """The default pair (one weight: a division) and four candidates (a 3 × 3 solve, linear unbounded)
    starting from a prior of 50 scored ticks."""
    classical, prior = request.param
    trials = short_trials(4, T=200)
    rng = np.random.default_rng(0)
    train = [random_stream(t, rng) for t in trials[:2]]
    val = [random_stream(t, rng) for t in trials[2:3]]
    ce = CombinedEstimator(neural=_neural(), classical=classical, rule="stack", k_max_s=12 / 30,
                           shadow_every_s=3 / 30, discount=None, prior_ticks=prior).fit(train,
                                                                                        weight_streams=val)
    return ce, [random_stream(trials[3], rng, condition="t") for _ in range(2)]


def test_step_equals_estimate_and_lost_tables(fitted) -> None:
    ce, streams = fitted
    assert ce.ref_ == len(ce.candidates_) - 1 and np.isnan(ce.eta_).all()
    for s in streams:
        np.testing.assert_allclose(_step_loop(ce, s), ce.estimate(s), rtol=0, atol=1e-9)
        tabs = ce.lost_tables(s, 15)  # past k_max too
        ce.reset()
        for t in range(len(s)):
            ce.step(s.observed_frame(t), s.features[t])
            if s.received[t]:
                np.testing.assert_allclose(ce.lost_table(15), tabs[t], rtol=0, atol=1e-9)
                np.testing.assert_allclose(peek_lost(ce), tabs[t, 0], rtol=0, atol=1e-9)
                break


def test_causal(fitted) -> None:
    ce, streams = fitted
    s = streams[0]
    base = ce.estimate(s)
    rec = s.received.copy()
    rec[101:] = ~rec[101:]
    np.testing.assert_array_equal(ce.estimate(make_stream(s.trial, rec, s.features))[:101], base[:101])


def test_weights_are_the_least_squares_ones() -> None:
    """Two candidates: w = ⟨r, u⟩ / ‖u‖² over the samples, the reference taking the rest; clipped to W_CLIP;
    past k_max an unbounded candidate's weight goes to the reference."""
    rng = np.random.default_rng(0)
    tab = rng.normal(size=(50, 2, 6))
    truth = tab[:, 1] + 0.3 * (tab[:, 0] - tab[:, 1]) + 0.01 * rng.normal(size=(50, 6))
    S = stack_values(tab, truth, ref=1).mean(axis=0, keepdims=True)
    u, r = (tab[:, 0] - tab[:, 1]).ravel(), (truth - tab[:, 1]).ravel()
    bounded = np.ones(2, bool)
    w = stack_weights(S, 2, 1, bounded, np.zeros(1, bool))[0]
    np.testing.assert_allclose(w, [u @ r / (u @ u), 1 - u @ r / (u @ u)], rtol=1e-12)
    assert 0.28 < w[0] < 0.32
    for scale, want in ((-3.0, W_CLIP[0]), (5.0, W_CLIP[1])):  # reversed or overshooting: clipped
        far = stack_values(tab, tab[:, 1] + scale * (tab[:, 0] - tab[:, 1]), 1).mean(0, keepdims=True)
        assert stack_weights(far, 2, 1, bounded, np.zeros(1, bool))[0, 0] == pytest.approx(want)
    wf = stack_weights(S, 2, 1, np.array([False, True]), np.ones(1, bool))[0]  # candidate 0 runs away
    np.testing.assert_array_equal(wf, [0.0, 1.0])
    assert reference_index(np.array([True, False, True, False])) == 2
    np.testing.assert_array_equal(stack_weights(np.zeros((1, 2)), 2, 1, bounded, np.zeros(1, bool)),
                                  [[0.0, 1.0]])  # no evidence (G = 0): the reference alone


@pytest.mark.parametrize("prior", [None, 3.0])
def test_converges_to_the_right_candidate(prior) -> None:
    """Starting sums from a stream where hold-last (the reference: it levels off) is right and velocity
    wrong; on a constant-velocity stream velocity is exact. With γ = 0.9 the weight of bin k = 1 after n of
    its updates is exactly (1 − γⁿ) / (1 − γⁿ + γⁿ·n₀·(1 − γ)) (the same ‖u‖² every tick; the prior counts
    as n₀ = 1/(1 − γ) ticks by default, or ``prior_ticks``): with the default 1 − γⁿ, past 0.9 after 22
    updates (~90 ticks with an anchor every 4), every bin's within 160 ticks; a weaker prior sooner."""
    v = np.array([0.02, -0.01, 0.015, 0.01, 0.02, -0.02])
    T = 400
    rng = np.random.default_rng(0)
    train = [make_stream(_linear_motion(T, v, v, "T_B001"), bursty_received(rng, T))]
    still = make_stream(_linear_motion(T, 0 * v, v, "T_C001"), bursty_received(rng, T))
    ce = CombinedEstimator(classical=("hold-last", "velocity"), rule="stack", discount=0.9, k_max_s=10 / 30,
                           shadow_every_s=4 / 30, prior_ticks=prior).fit(train, weight_streams=[still])
    assert ce.ref_ == 0  # velocity runs away: the reference is hold-last
    test = make_stream(_linear_motion(T, v, v, "T_E001"), np.ones(T, bool))
    w = ce.weights(test)[:, :, 1]
    assert (w[0] < 0.05).all()
    p = ce._pieces(ce.__dict__, test)
    n = np.cumsum(np.bincount(p["t"][p["bin"] == 0], minlength=T) > 0)  # bin 0's updates up to each tick
    fade, n0 = 0.9 ** n, 10.0 if prior is None else prior
    np.testing.assert_allclose(w[:, 0], (1 - fade) / (1 - fade + fade * n0 * 0.1), rtol=0, atol=1e-9)
    assert w[90, 0] > 0.9 and (w[160] > 0.9).all()
    rec = np.ones(T, bool)
    rec[200:205] = False
    est = ce.estimate(make_stream(test.trial, rec))
    hold_err = np.abs(test.truth[199] - test.truth[200:205])
    assert (np.abs(est[200:205] - test.truth[200:205]) <= 0.02 * hold_err + 1e-12).all()


def test_rule_is_checked() -> None:
    with pytest.raises(ValueError, match="rule"):
        CombinedEstimator(classical=("damped-velocity",), rule="average")
    with pytest.raises(ValueError, match="prior_ticks"):
        CombinedEstimator(classical=("damped-velocity",), prior_ticks=0.0)
