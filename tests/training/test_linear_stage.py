"""The closed-form linear stage: its layout, its fit, how it sits under a network and in checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tests.training.helpers import CFG, PRIOR, overfit, random_stream, short_trials, stats_for

from tipcast.estimators.neural import NeuralEstimator
from tipcast.neural.checkpoint import BEST, LAST, load_checkpoint, save_checkpoint
from tipcast.neural.forecast import forward, to_tensors
from tipcast.neural.linear_stage import LinearStage, WithLinearStage
from tipcast.neural.models import build_model
from tipcast.neural.windows import build_source
from tipcast.training.config import TrainConfig
from tipcast.training.linear_stage import design_matrix, fit_linear_stage
from tipcast.training.trainer import train

torch.set_num_threads(1)


def _sources(n_train: int = 3):
    trials = short_trials(4, T=300)
    stats = stats_for(trials[:3])
    rng = np.random.default_rng(0)
    train = [build_source([random_stream(t, rng) for t in trials[:3]], PRIOR, stats, CFG)
             for _ in range(n_train)]
    val = build_source([random_stream(trials[3], rng) for _ in range(3)], PRIOR, stats, CFG)
    return train, val, stats


def test_stage_computes_the_fitted_linear_map() -> None:
    """The (H, F, 6) solution loaded into the module gives exactly design(x) · W_k + b_k per step k."""
    train, val, stats = _sources()
    w, b, report = fit_linear_stage(train, val, PRIOR, stats, n_ticks=4)
    assert w.shape == (CFG.horizon, 4 * CFG.c_in, 6) and b.shape == (CFG.horizon, 6)
    stage = LinearStage(4, CFG.c_in, CFG.horizon).double()
    stage.load_solution(w, b)
    batch = val.batch(np.arange(len(val)), PRIOR, stats)
    X = design_matrix(batch, 4)
    want = np.einsum("nf,kfo->nko", X[:, :-1], w) + b
    got = stage(torch.from_numpy(batch["x_enc"]).double()).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert len(report["lambda"]) == CFG.horizon


def test_fit_only_corrects_where_validation_improves() -> None:
    """A step corrected by the stage has a lower validation MSE than no correction; an uncorrected step
    (λ = None) has an all-zero map, so the stage can only help on the validation windows."""
    train, val, stats = _sources()
    w, b, report = fit_linear_stage(train, val, PRIOR, stats, n_ticks=4)
    batch = val.batch(np.arange(len(val)), PRIOR, stats)
    pred = np.einsum("nf,kfo->nko", design_matrix(batch, 4)[:, :-1], w) + b
    for k, lam in enumerate(report["lambda"]):
        sel = batch["lost"][:, k]
        err = ((pred[sel, k] - batch["target"][sel, k]) ** 2).mean()
        base = (batch["target"][sel, k] ** 2).mean()
        if lam is None:
            assert not w[k].any() and not b[k].any()
        else:
            assert err < base and report["val_mse_ratio"][k] == pytest.approx(err / base)
    # the synthetic motion is smooth: the first steps are linearly predictable beyond the prior
    assert report["lambda"][0] is not None and report["val_mse_ratio"][0] < 0.9


def test_fit_rejects_empty_input() -> None:
    train, val, stats = _sources(1)
    with pytest.raises(ValueError, match="at least one"):
        fit_linear_stage([], val, PRIOR, stats, n_ticks=4)


def test_wrapper_adds_the_stage_to_the_network() -> None:
    torch.manual_seed(0)
    model = build_model("gru", CFG, {"d_model": 8, "linear_ticks": 3})
    assert isinstance(model, WithLinearStage) and model.stage.n_ticks == 3
    assert not any(p is model.stage.weight for p in model.parameters())  # buffers: SGD leaves them alone
    train, val, stats = _sources(1)
    t = to_tensors(val.batch(np.arange(8), PRIOR, stats))
    net_only = model.net(t["x_enc"], t["x_dec"], t["err_enc"])
    torch.testing.assert_close(forward(model, t), net_only)  # zero stage = the network alone
    model.stage.bias.fill_(0.5)
    torch.testing.assert_close(forward(model, t), net_only + 0.5)
    assert not isinstance(build_model("gru", CFG, {"d_model": 8, "linear_ticks": 0}), WithLinearStage)


def _config(**kw) -> TrainConfig:
    base = dict(model="gru", model_params={"d_model": 8}, features=CFG.model_dump(), max_steps=2,
                eval_every=2, batch_size=16, warmup_steps=1, train_conditions=("c3", "b1"),
                val_conditions=("c3", "b1"), num_threads=1, patience=100, linear_traces=1)
    base.update(kw)
    return TrainConfig.from_dict(base)


def test_trainer_fits_the_stage_and_the_checkpoint_keeps_it(tmp_path) -> None:
    trials = short_trials(3, T=250)
    train(_config(), trials[:2], trials[2:], tmp_path, resume=False, progress=False)
    ck = load_checkpoint(tmp_path / LAST)
    assert ck["model_params"]["linear_ticks"] == 16 and ck["linear_stage"]["n_ticks"] == CFG.seq_len
    assert ck["model_state"]["stage.weight"].abs().sum() > 0  # fitted, not the zero init
    est = NeuralEstimator.from_checkpoint(tmp_path / BEST)
    assert isinstance(est.model, WithLinearStage)
    torch.testing.assert_close(est.model.stage.weight, ck["model_state"]["stage.weight"])
    # the stage is part of the estimate: zeroing it changes the forecasts
    stream = random_stream(trials[2], np.random.default_rng(3))
    a = est.estimate(stream)
    est.model.stage.weight.zero_()
    est.model.stage.bias.zero_()
    assert not np.allclose(a, est.estimate(stream))


def test_checkpoint_from_before_the_stage_loads_without_one(tmp_path) -> None:
    trials = short_trials(3, T=250)
    train(_config(model_params={"d_model": 8, "linear_ticks": 0}), trials[:2], trials[2:], tmp_path,
          resume=False, progress=False)
    ck = load_checkpoint(tmp_path / BEST)
    del ck["model_params"]["linear_ticks"]  # what an older checkpoint stored
    save_checkpoint(tmp_path / "old.pt", {k: v for k, v in ck.items() if k != "format"})
    est = NeuralEstimator.from_checkpoint(tmp_path / "old.pt")
    assert not isinstance(est.model, WithLinearStage)
    assert np.isfinite(est.estimate(random_stream(trials[2], np.random.default_rng(1)))).all()


def test_resume_with_another_model_setting_says_so(tmp_path) -> None:
    trials = short_trials(3, T=250)
    train(_config(model_params={"d_model": 8, "linear_ticks": 0}), trials[:2], trials[2:], tmp_path,
          resume=False, progress=False)
    with pytest.raises(ValueError, match="linear_ticks.*another --out"):
        train(_config(max_steps=4), trials[:2], trials[2:], tmp_path, resume=True, progress=False)


def test_network_learns_on_top_of_the_stage() -> None:
    """Training the network with the stage in place lowers the loss below what the stage leaves."""
    torch.manual_seed(0)
    train_src, val, stats = _sources()
    model = build_model("gru", CFG, {"d_model": 24, "n_layers": 1, "linear_ticks": 4})
    w, b, _ = fit_linear_stage(train_src, val, PRIOR, stats, n_ticks=4)
    model.stage.load_solution(w, b)
    t = to_tensors(train_src[0].batch(np.arange(len(train_src[0])), PRIOR, stats))
    first, last = overfit(model, t, steps=60)
    assert last < 0.7 * first, (first, last)
