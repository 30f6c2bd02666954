"""NeuralEstimator: the step loop (ring buffer) equals the batched estimate, causality, short streams."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tests.training.helpers import CFG, PRIOR, random_stream, short_trials, stats_for

from tipcast.estimators.neural import NeuralEstimator, TrainedNetwork
from tipcast.network.stream import ReceivedStream
from tipcast.neural.features import FeatureConfig
from tipcast.neural.models import build_model

torch.set_num_threads(1)


def _estimator(name: str = "gru", cfg: FeatureConfig = CFG, beyond: str = "hold", tau: float = 3.0) -> tuple:
    torch.manual_seed(0)
    trials = short_trials(2, T=160)
    stats = stats_for(trials, cfg=cfg)
    model = build_model(name, cfg, {"d_model": 16} if name != "informer" else
                        {"d_model": 16, "n_heads": 2, "d_ff": 16})
    # a non-trivial model: randomise the zero-initialised output layer so forecasts differ from the prior
    for p in model.parameters():
        if torch.count_nonzero(p) == 0:
            torch.nn.init.normal_(p, std=0.5)
    # and the linear stage (fitted buffers, zero until fitted), so every test here runs through it too
    with torch.no_grad():
        model.stage.weight.normal_(0.0, 0.05)
        model.stage.bias.normal_(0.0, 0.05)
    est = NeuralEstimator.from_parts(TrainedNetwork(model, cfg, stats, PRIOR), beyond_horizon=beyond,
                                     beyond_tau=tau)
    return est, trials


def _step_loop(est: NeuralEstimator, stream: ReceivedStream) -> np.ndarray:
    est.reset()
    f, r = stream.trial.frames, stream.received
    return np.stack([est.step(f[t] if r[t] else None, stream.features[t]) for t in range(len(stream))])


_PH = FeatureConfig(seq_len=CFG.seq_len, label_len=CFG.label_len, horizon=CFG.horizon,
                    anchor_velocity_placeholders=True)
_NO_MASTER = FeatureConfig(seq_len=CFG.seq_len, label_len=CFG.label_len, horizon=CFG.horizon,
                           master_features=False)


@pytest.mark.parametrize("name,beyond,cfg", [("gru", "hold", CFG), ("informer", "hold", CFG),
                                             ("tcn", "prior", CFG), ("informer", "hold", _PH),
                                             ("gru", "hold", _NO_MASTER), ("informer", "decay", CFG),
                                             ("gru", "decay", _NO_MASTER)])
def test_step_loop_equals_estimate(name: str, beyond: str, cfg: FeatureConfig) -> None:
    est, trials = _estimator(name, cfg=cfg, beyond=beyond)
    rng = np.random.default_rng(1)
    stream = random_stream(trials[0], rng, p_loss=0.5)
    stream.received[:4] = False  # starts with losses
    stream.received[60:75] = False  # longer than the horizon (H = 6): the beyond-horizon rule is used
    est.fit([stream])
    a = est.estimate(stream)
    b = _step_loop(est, stream)
    np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
    # received ticks carry their own position; lost ticks are forecasts that differ from the prior
    rec = stream.received
    np.testing.assert_array_equal(a[rec], stream.truth[rec])
    np.testing.assert_array_equal(a[:4], np.broadcast_to(est.mean_position_, (4, 6)))
    k = np.flatnonzero(~rec[4:])[0] + 4
    assert np.abs(a[k] - stream.truth[k - 1]).max() > 0


@pytest.mark.parametrize("name", ["informer", "gru"])
def test_prepare_changes_no_number_only_when_the_forward_runs(name: str) -> None:
    est, trials = _estimator(name)
    rng = np.random.default_rng(3)
    stream = random_stream(trials[0], rng, p_loss=0.4)
    stream.received[:3] = False  # a loss run before the first packet: no forecast to run
    stream.received[50:70] = False  # one run beyond the horizon
    est.fit([stream])
    f, r, feats = stream.trial.frames, stream.received, stream.features
    lazy = _step_loop(est, stream)  # no prepare: a forward at the first tick of each loss run
    lazy_forwards = est.forwards
    est.reset()
    eager = []
    for t in range(len(stream)):
        eager.append(est.step(f[t] if r[t] else None, feats[t]))
        est.prepare()  # what the live loop does between ticks
    np.testing.assert_array_equal(np.stack(eager), lazy)  # bit-identical
    first = np.flatnonzero(r)[0]
    runs = int((~r[first + 1:] & r[first:-1]).sum())  # loss runs that start after a received tick
    assert lazy_forwards == runs
    assert est.forwards == int(r.sum())  # prepare pays one forward per received tick, off the critical path
    assert 0 < runs < r.sum()


def test_a_received_tick_writes_its_feature_row_in_prepare() -> None:
    """A received tick's estimate is its packet; its feature row and window wait for ``prepare`` (or the
    next tick), and a reused features buffer does not leak the next tick's values into them."""
    est, trials = _estimator("informer")
    rng = np.random.default_rng(5)
    stream = random_stream(trials[0], rng, p_loss=0.4)
    est.fit([stream])
    f, r = stream.trial.frames, stream.received
    est.reset()
    t = int(np.flatnonzero(r)[0])
    for i in range(t):
        est.step(None, stream.features[i])
    ring = est._ring.copy()
    est.step(f[t], stream.features[t])
    np.testing.assert_array_equal(est._ring, ring)  # nothing written on the critical path
    est.prepare()
    assert not np.array_equal(est._ring, ring) and est.forwards == 1
    est.reset()
    buf = np.empty(stream.features.shape[1])
    out = []
    for i in range(len(stream)):
        buf[:] = stream.features[i]
        out.append(est.step(f[i] if r[i] else None, buf))
        buf[:] = 1e3  # the caller's buffer moves on before the deferred row is written
    np.testing.assert_allclose(np.stack(out), est.estimate(stream), atol=1e-6, rtol=0)


def _long_outage_stream(trials) -> ReceivedStream:
    stream = random_stream(trials[0], np.random.default_rng(4), p_loss=0.3)
    stream.received[40] = True
    stream.received[41:81] = False  # 40 lost ticks after one anchor: k runs far past H = 6
    return stream


def test_beyond_horizon_rules_share_the_forecast_and_differ_only_past_the_horizon() -> None:
    """decay = prior + exp(−(k − H)/τ) × (hold − prior), exactly, at every lost tick; τ → 0 is the prior,
    τ → ∞ the held correction; within the horizon the three rules agree."""
    est, trials = _estimator("gru", beyond="hold")  # not fitted: no gate, so no clip to a box either
    stream = _long_outage_stream(trials)
    params = {k: v for k, v in est.get_params().items() if k not in ("beyond_horizon", "beyond_tau")}
    out = {}
    for rule, tau in (("hold", 3.0), ("prior", 3.0), ("decay", 3.0), ("decay", 1e-6), ("decay", 1e9)):
        e = est.with_model(est.model, **params, beyond_horizon=rule, beyond_tau=tau)
        out[rule, tau] = e.estimate(stream)
    hold, prior, decay = out["hold", 3.0], out["prior", 3.0], out["decay", 3.0]
    last = np.maximum.accumulate(np.where(stream.received, np.arange(len(stream)), -1))
    k = np.arange(len(stream)) - last
    H = est.feature_config.horizon
    far = (k > H) & (last >= 0)
    # the rules do differ there
    assert far[41:81].sum() == 40 - H and np.abs(hold[far] - prior[far]).max() > 1e-4
    np.testing.assert_array_equal(hold[~far], prior[~far])
    np.testing.assert_array_equal(decay[~far], prior[~far])
    w = np.exp(-(k[far] - H) / 3.0)[:, None]
    np.testing.assert_allclose(decay[far], prior[far] + w * (hold[far] - prior[far]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["decay", 1e-6], prior, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["decay", 1e9], hold, rtol=0, atol=1e-9)


def test_peek_lost_follows_the_decay_rule() -> None:
    """``peek_lost`` at every tick of a long outage is the ``step(None)`` that follows it."""
    est, trials = _estimator("gru", beyond="decay")
    stream = _long_outage_stream(trials)
    est.reset()
    f = stream.trial.frames
    for t in range(81):
        if t > 40:
            peek = est.peek_lost()
            np.testing.assert_array_equal(est.step(None, stream.features[t]), peek)
        else:
            est.step(f[t] if stream.received[t] else None, stream.features[t])


@pytest.mark.parametrize("tau", [0.0, -1.0, float("inf"), float("nan"), "8"])
def test_beyond_tau_must_be_a_positive_number_of_frames(tau) -> None:
    with pytest.raises(ValueError, match="beyond_tau"):
        NeuralEstimator(beyond_horizon="decay", beyond_tau=tau)
    with pytest.raises(ValueError, match="beyond_horizon must be one of 'hold', 'prior', 'decay'"):
        NeuralEstimator(beyond_horizon="fade")


@pytest.mark.parametrize("name", ["informer", "gru", "tcn"])
def test_batched_numbers_do_not_depend_on_the_batch_size(name: str) -> None:
    # every window is forecast on its own: a batch of 256 (INFERENCE_BATCH), of 7 or of one window give the
    # same estimates and lost tables to float32 rounding (0.1 µm; a layer that mixed the rows of a batch
    # would not); at the sizes measured on the real checkpoints (32-1024) they are bit-identical
    est, trials = _estimator(name)
    stream = random_stream(trials[0], np.random.default_rng(3), p_loss=0.3)
    est.fit([stream])
    runs = []
    for bs in (256, 7, 1):
        est.batch_size = bs
        runs.append((est.estimate(stream), est.lost_tables_and_scales(stream, 10, scales=False)[0]))
    (estimate, tables), rest = runs[0], runs[1:]
    for other_estimate, other_tables in rest:
        np.testing.assert_allclose(other_estimate, estimate, atol=1e-7, rtol=0)
        np.testing.assert_allclose(other_tables, tables, atol=1e-7, rtol=0)
    assert np.isfinite(tables[stream.received]).all()


def test_causality() -> None:
    est, trials = _estimator("gru")
    rng = np.random.default_rng(2)
    stream = random_stream(trials[1], rng)
    a = est.estimate(stream)
    for cut in (30, 77, 120):
        frames = stream.trial.frames.copy()
        frames[cut + 1:] += rng.normal(scale=0.01, size=frames[cut + 1:].shape)
        received = stream.received.copy()
        received[cut + 1:] = rng.random(len(received) - cut - 1) < 0.5
        trial = type(stream.trial)(name=stream.trial.name, task=stream.trial.task, user=stream.trial.user,
                                   frames=frames)
        other = ReceivedStream(trial=trial, received=received, features=stream.features)
        b = est.estimate(other)
        np.testing.assert_array_equal(a[: cut + 1], b[: cut + 1])
        np.testing.assert_allclose(_step_loop(est, other)[: cut + 1], a[: cut + 1], atol=1e-6, rtol=0)


@pytest.mark.parametrize("T", [1, 2, 5, 11])
def test_streams_shorter_than_the_window(T: int) -> None:
    est, trials = _estimator("lstm")
    trial = type(trials[0])(name="short", task="t", user="B", frames=trials[0].frames[:T].copy())
    received = np.ones(T, bool)
    received[1::2] = False
    stream = ReceivedStream(trial=trial, received=received, features=np.zeros((T, 3)))
    a = est.estimate(stream)
    np.testing.assert_allclose(a, _step_loop(est, stream), atol=1e-6, rtol=0)
    assert np.isfinite(a).all()


def test_first_packet_only_and_all_lost() -> None:
    est, trials = _estimator("gru")
    T = 40
    trial = type(trials[0])(name="x", task="t", user="B", frames=trials[0].frames[:T].copy())
    received = np.zeros(T, bool)
    lost_all = ReceivedStream(trial=trial, received=received.copy(), features=np.zeros((T, 3)))
    np.testing.assert_array_equal(est.estimate(lost_all), np.broadcast_to(est.mean_position_, (T, 6)))
    received[3] = True  # one packet, then an outage longer than the horizon
    one = ReceivedStream(trial=trial, received=received, features=np.zeros((T, 3)))
    a = est.estimate(one)
    np.testing.assert_allclose(a, _step_loop(est, one), atol=1e-6, rtol=0)
    np.testing.assert_array_equal(a[3], trial.psm_position[3])


def test_untrained_model_is_the_prior() -> None:
    """Zero output layer: the estimator reproduces damped-velocity extrapolation exactly."""
    from tipcast.estimators.extrapolation import DampedVelocity

    trials = short_trials(1, T=150)
    stats = stats_for(trials)
    model = build_model("lstm", CFG, {"d_model": 8})
    est = NeuralEstimator.from_parts(TrainedNetwork(model, CFG, stats, PRIOR))
    stream = random_stream(trials[0], np.random.default_rng(3))
    est.fit([stream])
    ref = DampedVelocity(gain=PRIOR.gain, tau=PRIOR.tau).fit([stream]).estimate(stream)
    np.testing.assert_allclose(est.estimate(stream), ref, atol=1e-12)
