"""CombinedEstimator: converges to the right candidate, causal, step == estimate, shadows = lost outputs."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from tests.estimators.helpers import (
    bursty_received,
    make_stream,
    make_trial,
    random_walk_trial,
    training_streams,
)
from tests.training.helpers import CFG, PRIOR, random_stream, short_trials, stats_for

from tipcast.estimators import ESTIMATORS, NAMES, make_estimator
from tipcast.estimators.base import NotFittedError
from tipcast.estimators.classical import CLASSICAL_ESTIMATORS
from tipcast.estimators.combined import DEFAULT_CLASSICAL, ETA_GRID, CombinedEstimator
from tipcast.estimators.hedge import combination_bins
from tipcast.estimators.neural import NeuralEstimator, TrainedNetwork
from tipcast.kinematics.schema import DT
from tipcast.kinematics.splits import split_by_user
from tipcast.kinematics.synthetic import synthetic_task
from tipcast.neural.models import build_model
from tipcast.protocol.streams import fit_streams
from tipcast.safety.calibration import calibrate_bound
from tipcast.safety.shadow import peek_lost

torch.set_num_threads(1)


def _neural(**params) -> NeuralEstimator:
    """A tiny random GRU with a horizon of 6 (so the bins beyond the horizon are exercised)."""
    torch.manual_seed(0)
    stats = stats_for(short_trials(2, T=160))
    model = build_model("gru", CFG, {"d_model": 16})
    for p in model.parameters():
        if torch.count_nonzero(p) == 0:
            torch.nn.init.normal_(p, std=0.5)
    return NeuralEstimator.from_parts(TrainedNetwork(model, CFG, stats, PRIOR), **params)


# every beyond-horizon rule of the neural candidate (k_max = 12 > H = 6: its shadow tables use the rule)
@pytest.fixture(scope="module", params=[{"beyond_horizon": "hold"}, {"beyond_horizon": "prior"},
                                        {"beyond_horizon": "decay", "beyond_tau": 3.0}],
                ids=["hold", "prior", "decay"])
def fitted(request) -> tuple[CombinedEstimator, list]:
    trials = short_trials(4, T=200)
    rng = np.random.default_rng(0)
    train = [random_stream(t, rng) for t in trials[:2]]
    val = [random_stream(t, rng) for t in trials[2:3]]
    # every classical candidate (not the default's two): each shadow law is exercised
    ce = CombinedEstimator(neural=_neural(**request.param), classical=tuple(ESTIMATORS), k_max_s=12 / 30,
                           shadow_every_s=3 / 30).fit(train, weight_streams=val)
    return ce, [random_stream(trials[3], rng, condition="t") for _ in range(2)]


def _step_loop(est, stream) -> np.ndarray:
    est.reset()
    out = []
    for t in range(len(stream)):
        out.append(est.step(stream.observed_frame(t), stream.features[t]))
        if t % 2:
            est.prepare()  # the live loop calls it between ticks; it must change no number
    return np.stack(out)


def test_step_equals_estimate(fitted) -> None:
    ce, streams = fitted
    for s in streams:
        np.testing.assert_allclose(_step_loop(ce, s), ce.estimate(s), rtol=0, atol=1e-9)  # float32 model


def test_a_received_tick_leaves_the_candidates_work_to_prepare(fitted) -> None:
    """The critical path of a received tick is its packet: the candidates step on it (and the neural one
    writes its feature row) in ``prepare``, or first thing at the next tick. A caller that reuses one
    features buffer for every tick still gets the stream's numbers (the deferred step keeps a copy)."""
    ce, streams = fitted
    s = streams[0]
    calls = []

    def counted(c):
        step = c.step

        def spy(*a, **k):
            calls.append(c.name)
            return step(*a, **k)
        return spy

    for c in ce.candidates_:
        c.step = counted(c)
    try:
        ce.reset()
        t = int(np.flatnonzero(s.received)[0])
        for i in range(t + 1):
            ce.step(s.observed_frame(i), s.features[i])
        n = len(calls)
        assert n == t * len(ce.candidates_)  # tick t's packet: no candidate stepped yet
        ce.prepare()
        assert len(calls) == n + len(ce.candidates_)
    finally:
        for c in ce.candidates_:
            del c.step
    ce.reset()
    buf = np.empty(s.features.shape[1])
    out = []
    for i in range(len(s)):
        buf[:] = s.features[i]
        out.append(ce.step(s.observed_frame(i), buf))
    np.testing.assert_allclose(np.stack(out), ce.estimate(s), rtol=0, atol=1e-9)


def test_causal_packets_after_t_never_change_estimates_up_to_t(fitted) -> None:
    ce, streams = fitted
    s = streams[0]
    base = ce.estimate(s)
    rng = np.random.default_rng(1)
    for t in (40, 97, 150):
        rec = s.received.copy()
        rec[t + 1:] = rng.random(len(s) - t - 1) < 0.5
        changed = make_stream(s.trial, rec, s.features)
        np.testing.assert_array_equal(ce.estimate(changed)[:t + 1], base[:t + 1])
        np.testing.assert_allclose(_step_loop(ce, changed)[:t + 1], base[:t + 1], rtol=0, atol=1e-9)


def test_shadow_forecast_is_what_the_candidate_outputs_had_the_packets_been_lost(fitted) -> None:
    """Anchor s of an all-received stream: its shadow forecast at s + k (every candidate, k up to k_max,
    past the neural horizon too) equals the candidate's estimate at s + k when s+1..s+k are lost."""
    ce, streams = fitted
    trial = streams[0].trial
    full = make_stream(trial, np.ones(len(trial), bool), streams[0].features)
    p = ce._pieces(ce.__dict__, full)
    s = 60  # a shadow anchor (60 % shadow_every == 0)
    rec = np.ones(len(trial), bool)
    rec[s + 1:s + 1 + ce.k_max_] = False
    lost = ce.estimate_all(make_stream(trial, rec, streams[0].features))
    for k in range(1, ce.k_max_ + 1):
        (row,) = np.flatnonzero((p["t"] == s + k) & (p["k"] == k))
        for j, name in enumerate(ce.names_):
            np.testing.assert_allclose(p["tab"][row, j], lost[name][s + k], rtol=0, atol=1e-9)


def _linear_motion(T: int, v: np.ndarray, v_column: np.ndarray, name: str):
    pos = 0.05 + np.arange(T)[:, None] * DT * v[None]
    return make_trial(pos, np.broadcast_to(v_column, (T, 6)).copy(), name=name)


def test_converges_to_the_right_candidate() -> None:
    """Weights start (from the weight streams) on hold-last, which is right there; on a stream where the
    tool moves at constant velocity, velocity extrapolation is exact and hold-last wrong: with η = 1,
    γ = 0.9 and a shadow anchor every 4 ticks, the velocity weight of bin k = 1 passes 0.9 within 60 ticks
    (≈ 15 scored updates), and every bin's within 120."""
    v = np.array([0.02, -0.01, 0.015, 0.01, 0.02, -0.02])  # m/s
    T = 400
    moving = _linear_motion(T, v, v, "T_B001")
    rng = np.random.default_rng(0)
    train = [make_stream(moving, bursty_received(rng, T))]  # velocity gain fits to 1 here
    still = make_stream(_linear_motion(T, 0 * v, v, "T_C001"), bursty_received(rng, T))  # hold-last right
    ce = CombinedEstimator(classical=("hold-last", "velocity"), eta=1.0, discount=0.9, k_max_s=10 / 30,
                           shadow_every_s=4 / 30).fit(train, weight_streams=[still])
    assert ce.candidates_[1].gain_ == pytest.approx(1.0)
    test = make_stream(_linear_motion(T, v, v, "T_E001"), np.ones(T, bool))
    w = ce.weights(test)[:, :, 1]  # (T, bins): the velocity candidate's weight
    assert (w[0] < 0.1).all()
    assert w[60, 0] > 0.9
    assert (w[120] > 0.9).all()
    # and the estimate follows: after the weights moved, a lost tick is within 2 % of hold-last's error
    rec = np.ones(T, bool)
    rec[200:205] = False
    est = ce.estimate(make_stream(test.trial, rec))
    hold_err = np.abs(test.truth[199] - test.truth[200:205])
    assert (np.abs(est[200:205] - test.truth[200:205]) <= 0.02 * hold_err + 1e-12).all()
    # past k_max no shadow vouches for a candidate: only the saturating ones (here hold-last) keep weight
    rec[250:290] = False
    est = ce.estimate(make_stream(test.trial, rec))
    far = est[250 + ce.k_max_:290]
    np.testing.assert_array_equal(far, np.broadcast_to(test.truth[249], far.shape))
    assert np.abs(est[250 + ce.k_max_ - 1] - test.truth[249]).max() > 1e-4  # at k = k_max still velocity


def test_the_training_start_is_the_training_users_losses() -> None:
    """``start="training"`` (measured, not the default): the starting losses are the training streams'
    shadows, not the weight streams' own: where the two disagree (velocity right in training, hold-last on
    the weight user) the weights start on the training users' pick; η and γ are still chosen on the weight
    streams, and ``start="weights"`` starts where the weight user is."""
    v = np.array([0.02, -0.01, 0.015, 0.01, 0.02, -0.02])
    T = 400
    rng = np.random.default_rng(0)
    train = [make_stream(_linear_motion(T, v, v, "T_B001"), bursty_received(rng, T))]
    still = make_stream(_linear_motion(T, 0 * v, v, "T_C001"), bursty_received(rng, T))
    test = make_stream(_linear_motion(T, v, v, "T_E001"), np.ones(T, bool))
    kw = {"classical": ("hold-last", "velocity"), "eta": 1.0, "discount": 0.9, "k_max_s": 10 / 30,
          "shadow_every_s": 4 / 30}
    by_start = {s: CombinedEstimator(**kw, start=s).fit(train, weight_streams=[still])
                for s in ("training", "weights")}
    default = CombinedEstimator(**kw).fit(train, weight_streams=[still])
    np.testing.assert_array_equal(default.init_state_, by_start["weights"].init_state_)
    assert (by_start["training"].weights(test)[0, :, 1] > 0.5).all()  # velocity: the training users' pick
    assert (by_start["weights"].weights(test)[0, :, 1] < 0.1).all()  # hold-last: the weight user's
    with pytest.raises(ValueError, match="start"):
        CombinedEstimator(start="test")


def test_bins_split_at_the_horizon() -> None:
    bins = combination_bins(32, 60)
    assert bins[0] == (1, 1) and (21, 30) in bins and (31, 32) in bins and bins[-1] == (33, 60)
    assert combination_bins(6, 12) == [(1, 1), (2, 2), (3, 3), (4, 4), (5, 5), (6, 6), (7, 7), (8, 10),
                                       (11, 12)]


def test_contract() -> None:
    ce = CombinedEstimator(classical=("hold-last", "damped-velocity"), k_max_s=8 / 30)
    with pytest.raises(NotFittedError):
        ce.estimate(make_stream(random_walk_trial(np.random.default_rng(0), 50), np.ones(50, bool)))
    assert not hasattr(ce, "eta_")
    assert ce.get_params()["k_max_s"] == 8 / 30
    for bad in ({"k_max_s": 0}, {"eta": -1.0}, {"discount": 1.0}, {"neural": None, "classical": ()}):
        with pytest.raises(ValueError):
            CombinedEstimator(**bad)
    rng = np.random.default_rng(0)
    streams = [make_stream(random_walk_trial(rng, 200), bursty_received(rng, 200))]
    ce.fit(streams)
    assert ce.names_ == ("hold-last", "damped-velocity")
    assert ce.eta_.shape == ce.discount_.shape == (len(ce.bins_),)
    assert set(ce.fitted_params()) >= {"eta_1-1", "discount_1-1"}
    ce.set_params(k_max_s=6 / 30)
    assert not hasattr(ce, "eta_")


def test_peek_lost_is_the_next_lost_step_and_changes_nothing(fitted) -> None:
    """What the safe output asks of any estimator: the estimate ``step(None)`` would give, without a copy
    of the state, and without changing what the stream then produces."""
    ce, streams = fitted
    s = streams[0]
    ce.reset()
    lost_peeks = 0
    for t in range(len(s)):
        before = copy.deepcopy(ce)
        peek = peek_lost(ce)
        np.testing.assert_allclose(peek, copy.deepcopy(ce).step(None, s.features[t]), rtol=0, atol=1e-12)
        frame = s.observed_frame(t)
        np.testing.assert_array_equal(ce.step(frame, s.features[t]), before.step(frame, s.features[t]))
        lost_peeks += frame is None
    assert lost_peeks > 10


def test_with_model_runs_the_neural_candidate_on_another_model(fitted) -> None:
    """The same network: the same numbers and every fitted setting; a perturbed one: other numbers."""
    ce, streams = fitted
    s = streams[1]
    same = ce.with_model(ce.candidates_[0].model, name="gru[copy]")
    assert same.names_[0] == "gru[copy]" and same.names_[1:] == ce.names_[1:]
    assert same.candidates_[1] is not ce.candidates_[1]  # own per-stream state
    np.testing.assert_array_equal(same.eta_, ce.eta_)
    np.testing.assert_allclose(same.estimate(s), ce.estimate(s), rtol=0, atol=1e-12)
    other = copy.deepcopy(ce.candidates_[0].model)
    with torch.no_grad():
        next(other.parameters()).add_(0.5)
    lost = ~s.received
    # the neural candidate's own estimates (the combination may weigh it little on this random stream)
    moved = ce.with_model(other).candidates_[0].estimate(s)[lost] - ce.candidates_[0].estimate(s)[lost]
    assert np.abs(moved).max() > 1e-6


def test_registry_name_and_default_candidates() -> None:
    assert "combined" in NAMES and "combined" not in ESTIMATORS  # not in the classical benchmark grid
    made = make_estimator("combined")
    assert isinstance(made, CombinedEstimator) and made.classical is None and made.neural is None
    assert made.discount == 0.999
    # the default: the model and damped velocity (both level off: allowed past k_max)
    trials = short_trials(3, T=160)
    rng = np.random.default_rng(2)
    ce = make_estimator("combined", neural=_neural(), k_max_s=12 / 30).fit(
        [random_stream(t, rng) for t in trials[:2]], weight_streams=[random_stream(trials[2], rng)])
    assert ce.names_ == ("neural", *DEFAULT_CLASSICAL) and ce.bounded_.all()
    assert (ce.discount_ == 0.999).all()
    # without a model: all six classical estimators (one candidate would be no combination)
    alone = make_estimator("combined", k_max_s=12 / 30).fit(
        [random_stream(t, rng) for t in trials[:2]], weight_streams=[random_stream(trials[2], rng)])
    assert alone.names_ == tuple(CLASSICAL_ESTIMATORS)
    assert alone.bounded_.tolist() == [n in ("hold-last", "damped-velocity") for n in CLASSICAL_ESTIMATORS]
    with pytest.raises(KeyError, match="combined"):
        make_estimator("combind")


def test_calibrate_bound_works_on_it() -> None:
    """The safe-output machinery on the combination (classical candidates: the calibration runs user C's 45
    streams), its radius finite on lost ticks."""
    split = split_by_user(synthetic_task(seed=0, trials_per_user=1))
    ce = make_estimator("combined").fit(fit_streams(split.train), weight_streams=fit_streams(split.val))
    bound = calibrate_bound(ce, split)
    assert bound.calibrated and np.isfinite(bound.quantiles).all() and (bound.quantiles > 0).all()


def test_times_are_seconds_at_any_rate_and_old_files_load():
    """K_max, the shadow spacing, the bins and the memory are the same seconds at 30 and 250 Hz (exactly the
    old tick counts at 30 Hz), and a pipeline file written with the tick-counted parameters loads."""
    import dataclasses

    from tipcast.runtime.persist import Decoder, Encoder, decode_estimator, encode_estimator

    rng = np.random.default_rng(3)
    streams = training_streams(rng)
    ce = CombinedEstimator(classical=("hold-last", "damped-velocity")).fit(streams)
    assert (ce.rate_hz_, ce.k_max_, ce.shadow_every_) == (30.0, 60, 8)
    assert ce.bins_[:6] == [(1, 1), (2, 2), (3, 3), (4, 4), (5, 5), (6, 7)] and ce.bins_[-1] == (31, 60)
    assert ce.discount_[0] == 0.999 and set(ce.tuning_["eta"]) == set(ETA_GRID)
    fast = [dataclasses.replace(s, trial=dataclasses.replace(s.trial, rate_hz=250.0)) for s in streams]
    cf = CombinedEstimator(classical=("hold-last", "damped-velocity")).fit(fast)
    assert (cf.k_max_, cf.shadow_every_) == (500, 67) and cf.bins_[0] == (1, 8) and cf.bins_[-1] == (251, 500)
    assert cf.discount_[0] == pytest.approx(0.999 ** (30 / 250))  # memory: the same seconds
    assert max(cf.tuning_["eta"]) == pytest.approx(max(ETA_GRID) * 30 / 250)
    with pytest.raises(ValueError, match="one rate"):
        CombinedEstimator(classical=("hold-last",)).fit(streams[:1] + fast[1:])
    # a file from before: k_max / shadow_every in ticks of 30 Hz, no tick counts among the fitted values
    d = encode_estimator(ce, Encoder("", "eager"))
    d["params"] = {**{k: v for k, v in d["params"].items() if not k.endswith("_s")}, "k_max": 60,
                   "shadow_every": 8}
    d["fitted"] = {k: v for k, v in d["fitted"].items() if k not in ("rate_hz_", "k_max_", "shadow_every_")}
    old = decode_estimator(d, Decoder(None, None))
    np.testing.assert_array_equal(old.estimate(streams[0]), ce.estimate(streams[0]))
