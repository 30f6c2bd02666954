"""The error head: fitted by Gaussian NLL on a frozen network, carried by the model's output and its export.

- fitting recovers a scale that depends on the hidden state, and lowers the NLL;
- ``WithErrorHead`` appends log s and leaves the correction exactly the bare model's;
- the estimator's step path and its batched tables give the same scales, and its estimates do not move;
- the head travels in the checkpoint and through an ONNX export (parity);
- a model without an output projection, or a damaged head, is a clear error.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from tests.training.helpers import PRIOR, random_stream, short_trials, stats_for

from tipcast.estimators.neural import NeuralEstimator, TrainedNetwork
from tipcast.neural.checkpoint import save_checkpoint
from tipcast.neural.error_head import (
    SCALE_UNIT_M,
    ErrorHead,
    WithErrorHead,
    error_head_for,
    fit_error_head,
    gaussian_nll,
    hidden_tap,
)
from tipcast.neural.features import FeatureConfig
from tipcast.neural.models import build_model
from tipcast.neural.registry import model_params
from tipcast.runtime.export import export_model, load_backend, parity
from tipcast.training.config import TrainConfig
from tipcast.training.error_head import fit_checkpoint_head, supports_error_head

torch.set_num_threads(1)
CFG = FeatureConfig(seq_len=12, label_len=4, horizon=6)
# full attention: the batched and the single-window forward then pick the same keys (ProbSparse's top-u
# choice may flip on float noise between batch sizes)
TINY = {"d_model": 16, "n_heads": 2, "e_layers": 1, "d_layers": 1, "d_ff": 32, "attention": "full"}


def _informer() -> torch.nn.Module:
    torch.manual_seed(0)
    model = build_model("informer", CFG, TINY)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return model.eval()


@pytest.fixture(scope="module")
def data():
    trials = short_trials(4, T=220)
    rng = np.random.default_rng(0)
    return trials, [random_stream(t, rng) for t in trials]


@pytest.fixture(scope="module")
def with_head(data):
    trials, streams = data
    model = _informer()
    stats = stats_for(trials[:2])
    head = error_head_for(model, streams[:2], PRIOR, stats, CFG, steps=150)
    bare = NeuralEstimator.from_parts(TrainedNetwork(model, CFG, stats, PRIOR))
    est = NeuralEstimator.from_parts(TrainedNetwork(WithErrorHead(model, head), CFG, stats, PRIOR,
                                                    error_head=True))
    return bare, est, head


def test_fit_recovers_a_scale_that_depends_on_the_hidden_state():
    rng = np.random.default_rng(0)
    N, H, d = 4000, 5, 3
    hidden = rng.normal(size=(N, H, d)).astype(np.float32)
    log_s = -6.0 + 0.5 * hidden[..., :1] + np.array([0.0, -0.3])  # per arm, from the first feature
    err = np.exp(log_s) * np.linalg.norm(rng.normal(size=(N, H, 2, 3)), axis=-1)  # 3-D Gaussian norms
    valid = np.ones((N, H), bool)
    head = fit_error_head(hidden, err, valid, steps=400)
    with torch.no_grad():
        fitted = head(torch.from_numpy(hidden)).double().numpy() + np.log(SCALE_UNIT_M)  # mm → m
    assert np.abs(fitted - log_s).mean() < 0.05
    assert gaussian_nll(head, hidden, err, valid) < gaussian_nll(ErrorHead(d, H), hidden, err, valid) - 1.0


def test_with_error_head_appends_log_s_and_keeps_the_correction(with_head):
    bare, est, _ = with_head
    x = (torch.randn(3, CFG.seq_len, CFG.c_in), torch.randn(3, CFG.dec_len, CFG.c_in),
         torch.randn(3, CFG.seq_len, 6))
    with torch.no_grad():
        out, ref = est.model(*x), bare.model(*x)
    assert out.shape == (3, CFG.horizon, 8)
    torch.testing.assert_close(out[..., :6], ref, rtol=0, atol=0)


def test_estimates_do_not_move_and_step_scales_equal_batched(with_head, data):
    bare, est, _ = with_head
    _, streams = data
    s = streams[3]
    np.testing.assert_array_equal(est.estimate(s), bare.estimate(s))
    tables, scales = est.lost_tables_and_scales(s, 20)
    np.testing.assert_array_equal(tables, bare.lost_tables(s, 20))
    assert bare.error_scale_tables(s) is None and bare.error_head_steps == 0
    assert est.error_head_steps == CFG.horizon and scales.shape == (len(s), CFG.horizon, 2)
    np.testing.assert_array_equal(scales, est.error_scale_tables(s))
    est.reset()
    assert est.error_scales() is None  # no packet yet
    checked = 0
    for t in range(len(s)):
        est.step(s.trial.frames[t] if s.received[t] else None, s.features[t])
        if s.received[t]:
            np.testing.assert_allclose(est.error_scales(), scales[t], rtol=1e-5)
            checked += 1
        else:
            assert np.isnan(scales[t]).all()
    assert checked > 50 and np.all(np.nanmin(scales) > 0)


def test_head_travels_in_the_checkpoint_and_the_onnx_export(tmp_path, data):
    trials, streams = data
    model = _informer()
    stats = stats_for(trials[:2])
    cfg = TrainConfig(model="informer", model_params=TINY, features=CFG)
    ck = tmp_path / "best.pt"
    save_checkpoint(ck, {"model_name": "informer", "model_params": model_params("informer", TINY),
                         "model_state": model.state_dict(), "config": cfg.to_dict(),
                         "stats": stats.to_dict(), "prior": PRIOR.to_dict()})
    assert supports_error_head(tmp_path)
    assert NeuralEstimator.from_checkpoint(tmp_path).error_head_steps == 0
    head = fit_checkpoint_head(tmp_path, trials[:2])
    est = NeuralEstimator.from_checkpoint(tmp_path)
    assert est.error_head_steps == CFG.horizon
    torch.testing.assert_close(est.model.head.bias, head.bias)
    fit_checkpoint_head(tmp_path, trials[:2], seed=1)  # a second head replaces the first (not stacked)
    again = NeuralEstimator.from_checkpoint(tmp_path)
    assert isinstance(again.model.model, type(model)) and again.error_head_steps == CFG.horizon
    s = streams[3]
    for fmt in ("onnx", "torchscript"):
        backend = load_backend(fmt, export_model(est.model, CFG, fmt, tmp_path / f"model.{fmt}"))
        assert parity(est.model, backend, CFG) < 1e-4
        exported = est.with_model(backend)
        assert exported.error_head_steps == CFG.horizon
        np.testing.assert_allclose(exported.error_scale_tables(s), est.error_scale_tables(s), rtol=1e-3)


def test_clear_errors():
    gru = build_model("gru", CFG, {"d_model": 8})
    with pytest.raises(ValueError, match="no output projection"):
        hidden_tap(gru)
    with pytest.raises(ValueError, match="unusable error head"):
        ErrorHead.from_dict({"d_model": 16, "horizon": 6, "state": {}}, source="x.pt")
    with pytest.raises(ValueError, match="reads 4 hidden numbers"):
        WithErrorHead(_informer(), ErrorHead(4, CFG.horizon))
    with pytest.raises(ValueError, match="no forecast step"):
        fit_error_head(np.zeros((2, 3, 4), np.float32), np.zeros((2, 3, 2)), np.zeros((2, 3), bool))


def test_bare_network_of_a_head_model(with_head):
    _, est, _ = with_head
    net = replace(est.network_, model=est.model.model, error_head=False)
    assert NeuralEstimator.from_parts(net).error_head_steps == 0
