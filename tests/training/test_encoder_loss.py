"""The study's encoder loss, wired: the Informer's latent on the lossy window against the clean window's."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tests.training.helpers import CFG, PRIOR, random_stream, short_trials, stats_for

from tipcast.estimators.neural import NeuralEstimator
from tipcast.network.stream import ReceivedStream
from tipcast.neural.checkpoint import LAST
from tipcast.neural.forecast import forward, to_tensors
from tipcast.neural.models import build_model
from tipcast.neural.windows import build_source
from tipcast.training.config import TrainConfig
from tipcast.training.data import clean_rows, clean_windows
from tipcast.training.trainer import forward_with_latents, make_objective, train

torch.set_num_threads(1)

ENC = {"mode": "split", "w_enc": 1.0}


def _config(objective: dict | None = None, **kw) -> TrainConfig:
    base = dict(model="informer", model_params={"d_model": 16, "n_heads": 2, "d_ff": 16, "dropout": 0.2},
                features=CFG.model_dump(), max_steps=4, eval_every=2, batch_size=16, warmup_steps=1,
                train_conditions=("c3", "b1"), val_conditions=("c3", "b1"), num_threads=1, patience=100,
                objective=objective or {})
    base.update(kw)
    return TrainConfig.from_dict(base)


@pytest.fixture(scope="module")
def two_windows():
    """One stream, two loss windows: anchor 94 (its window 83..94 and tick 82 received: no hole) and
    anchor 99 (its window holds the lost ticks 95..97). Tensors with the clean windows, as in training."""
    trial = short_trials(1, T=200)[0]
    received = np.ones(len(trial), bool)
    received[[95, 96, 97, *range(100, 106)]] = False
    stream = ReceivedStream(trial=trial, received=received, features=np.zeros((len(trial), 3)), condition="x")
    stats = stats_for([trial])
    src = build_source([stream], PRIOR, stats, CFG)
    assert list(src.anchors - (CFG.seq_len - 1)) == [94, 99]
    idx = np.arange(len(src))
    t = to_tensors(src.batch(idx, PRIOR, stats))
    t.update({k: torch.from_numpy(v) for k, v in clean_windows(clean_rows([stream], PRIOR, stats, CFG), src,
                                                               idx).items()})
    return t, stats


def _one(t: dict, i: int) -> dict:
    return {k: v[i: i + 1] for k, v in t.items()}


def test_informer_exposes_its_encoder_output() -> None:
    torch.manual_seed(0)
    model = build_model("informer", CFG, {"d_model": 16, "n_heads": 2, "linear_ticks": 0}).eval()
    x_enc, x_dec, err = torch.randn(3, 12, CFG.c_in), torch.randn(3, 10, CFG.c_in), torch.randn(3, 12, 6)
    y, z = model.forward_with_latent(x_enc, x_dec, err)
    torch.testing.assert_close(y, model(x_enc, x_dec, err), rtol=0, atol=0)
    torch.testing.assert_close(z, model.encode(x_enc, err), rtol=0, atol=0)
    assert z.shape == (3, 6, 16)  # two encoder layers: one distilling halves 12 ticks to 6


def test_term_is_zero_without_loss_and_positive_with_holes(two_windows) -> None:
    """The objective with w_enc minus the one without is w_enc·L_enc: exactly 0 on the window that has no
    hole (dropout 0.2 and ProbSparse's sampling in training mode: the clean pass replays the random
    numbers), positive on the window with holes."""
    t, stats = two_windows
    torch.manual_seed(0)
    model = build_model("informer", CFG, _config().model_params).train()
    with_enc, without = make_objective(_config(ENC), stats), make_objective(_config(), stats)
    diffs = []
    for i in range(2):
        state = torch.get_rng_state()
        a = with_enc(model, _one(t, i))
        torch.set_rng_state(state)
        b = without(model, _one(t, i))
        diffs.append((a - b).item())
    assert diffs[0] == 0.0, diffs
    assert diffs[1] > 1e-4, diffs


def test_gradient_reaches_the_encoder_and_not_the_clean_target(two_windows) -> None:
    t, stats = two_windows
    torch.manual_seed(0)
    model = build_model("informer", CFG, _config().model_params).train()
    encoder = [p for n, p in model.named_parameters() if n.startswith(("net.encoder.", "net.enc_embedding."))]

    def encoder_grad(objective: dict) -> float:
        model.zero_grad(set_to_none=True)
        make_objective(_config(objective), stats)(model, t).backward()
        return sum(float(p.grad.abs().sum()) for p in encoder if p.grad is not None)

    # the output projection starts at zero, so the position loss alone cannot reach the encoder yet
    assert encoder_grad({}) == 0.0
    assert encoder_grad(ENC) > 0.0
    _, z = forward_with_latents(model, t)
    assert z["z_corrupt"].requires_grad and not z["z_clean"].requires_grad


def test_latents_leave_the_rng_as_a_plain_forward_does(two_windows) -> None:
    """Turning the term on does not shift the training run's random numbers (dropout, key samples)."""
    t, _ = two_windows
    model = build_model("informer", CFG, _config().model_params).train()
    torch.manual_seed(3)
    forward(model, t)
    after_plain = torch.get_rng_state()
    torch.manual_seed(3)
    forward_with_latents(model, t)
    assert torch.equal(torch.get_rng_state(), after_plain)


def test_trained_with_the_term_loads_and_estimates(tmp_path) -> None:
    trials = short_trials(3, T=250)
    cfg = _config(ENC, train_conditions=("c3",), val_conditions=("c3",), linear_traces=1)
    train(cfg, trials[:2], trials[2:], tmp_path, resume=False, progress=False)
    est = NeuralEstimator.from_checkpoint(tmp_path / LAST)
    stream = random_stream(trials[2], np.random.default_rng(1))
    a = est.estimate(stream)
    est.reset()
    f = stream.trial.frames
    b = np.stack([est.step(f[t] if stream.received[t] else None, stream.features[t]) for t in range(len(f))])
    assert np.isfinite(a).all()
    np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)


def test_encoder_loss_needs_the_informer() -> None:
    with pytest.raises(ValueError, match="objective.w_enc: the encoder loss needs the informer") as e:
        _config(ENC, model="gru", model_params={"d_model": 8})
    assert "\n" not in str(e.value)
    assert not _config({"mode": "split", "w_enc": 0.0}).uses_encoder_loss
    assert not _config({"w_enc": 1.0}).uses_encoder_loss  # "full" mode has no encoder term
