"""Informer model: shapes, distilling, decoder causality, λ1 = 0, zero init, overfit, trace / ONNX parity."""

from __future__ import annotations

import io
import math
import time
import warnings

import numpy as np
import pytest
import torch

from tipcast.models.informer import DistilLayer, Informer, InformerConfig, distil_pool

torch.set_num_threads(1)

C_IN = 7


def small_cfg(**kw) -> InformerConfig:
    base = dict(c_in=C_IN, c_out=3, d_model=16, n_heads=2, e_layers=2, d_layers=1, d_ff=32, dropout=0.0)
    base.update(kw)
    return InformerConfig(**base)


def make_model(cfg: InformerConfig, seed: int = 0) -> Informer:
    """A model with a random (not zero) output layer, so outputs depend on the inputs."""
    torch.manual_seed(seed)
    model = Informer(cfg)
    torch.nn.init.normal_(model.projection.weight, std=0.5)
    return model.eval()


def inputs(B: int, L: int, L_dec: int, seed: int = 0, err_dim: int = 6):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(B, L, C_IN, generator=g),
        torch.randn(B, L_dec, C_IN, generator=g),
        torch.randn(B, L, err_dim, generator=g),
    )


@pytest.mark.parametrize("attention", ["prob", "full"])
@pytest.mark.parametrize("L", [1, 2, 3, 47, 48])
@pytest.mark.parametrize(("label_len", "horizon"), [(0, 1), (1, 1), (2, 3), (16, 32)])
def test_shapes_for_every_length(attention: str, L: int, label_len: int, horizon: int) -> None:
    lam = 0.5 if attention == "prob" else 0.0
    model = make_model(
        small_cfg(attention=attention, horizon=horizon, label_len=label_len, pos_aware_lambda=lam)
    )
    x, x_dec, err = inputs(2, L, label_len + horizon)
    y = model(x, x_dec, err if lam else None)
    assert y.shape == (2, horizon, 3)
    assert torch.isfinite(y).all()
    _assert_newest_tick_reaches_output(model, x, x_dec, err if lam else None, y)


def _assert_newest_tick_reaches_output(model, x, x_dec, err, y) -> None:
    """A right-shaped output is not yet a forecast: the newest encoder tick (the last packet) must reach
    every sample's output, through however many encoder layers and distilling steps."""
    x2 = x.clone()
    x2[:, -1] += 1.0
    y2 = model(x2, x_dec, err)
    assert all(not torch.allclose(y[b], y2[b]) for b in range(len(y)))


@pytest.mark.parametrize("distil", [True, False])
def test_shapes_without_distilling_and_deeper(distil: bool) -> None:
    model = make_model(small_cfg(e_layers=3, d_layers=2, distil=distil, pos_aware_lambda=1.0))
    x, x_dec, err = inputs(1, 47, 48)
    y = model(x, x_dec, err)
    assert y.shape == (1, 32, 3)
    _assert_newest_tick_reaches_output(model, x, x_dec, err, y)
    memory = model.encoder(model.enc_embedding(x), err)
    assert memory.shape == (1, 12 if distil else 47, 16)  # distilling halves 47 -> 24 -> 12; off: kept


@pytest.mark.parametrize("L", [1, 2, 3, 4, 5, 10, 47, 48])
def test_distilling_halves_length(L: int) -> None:
    x = torch.randn(2, L, 16)
    assert DistilLayer(16)(x).shape == (2, math.ceil(L / 2), 16)
    # err follows the sequence: output i is the max over input ticks 2i-1, 2i, 2i+1 (k 3, stride 2, pad 1)
    e = torch.randn(2, L, 6)
    want = torch.stack([e[:, max(2 * i - 1, 0): 2 * i + 2].amax(dim=1) for i in range(math.ceil(L / 2))], 1)
    torch.testing.assert_close(distil_pool(e), want, rtol=0, atol=0)


@pytest.mark.parametrize(("L", "e_layers", "expected"), [(48, 3, 12), (47, 3, 12), (48, 1, 48), (1, 3, 1)])
def test_encoder_output_length(L: int, e_layers: int, expected: int) -> None:
    model = make_model(small_cfg(e_layers=e_layers, pos_aware_lambda=1.0))
    x, _, err = inputs(2, L, 1)
    memory = model.encoder(model.enc_embedding(x), err)
    assert memory.shape == (2, expected, 16)
    x2 = x.clone()
    x2[:, -1] += 1.0  # the newest tick reaches the (shortened) memory
    assert not torch.allclose(model.encoder(model.enc_embedding(x2), err), memory)


def test_untrained_model_outputs_no_correction() -> None:
    torch.manual_seed(0)
    model = Informer(small_cfg()).eval()
    x, x_dec, _ = inputs(3, 48, 48)
    assert torch.equal(model(x, x_dec), torch.zeros(3, 32, 3))


@pytest.mark.parametrize("attention", ["prob", "full"])
@pytest.mark.parametrize("t", [0, 5, 20, 46])
def test_decoder_is_causal(attention: str, t: int) -> None:
    """Changing decoder tokens after t changes no decoder output at or before t (embedding conv included)."""
    model = make_model(small_cfg(attention=attention, label_len=0, horizon=48))
    x, x_dec, _ = inputs(2, 48, 48)
    x_dec2 = x_dec.clone()
    x_dec2[:, t + 1 :] = 5 * torch.randn_like(x_dec2[:, t + 1 :])
    a, b = model(x, x_dec), model(x, x_dec2)
    assert torch.equal(a[:, : t + 1], b[:, : t + 1])
    assert not torch.allclose(a[:, t + 1 :], b[:, t + 1 :])


@pytest.mark.parametrize("attention", ["prob", "full"])
def test_eval_deterministic_and_dropout_in_train_only(attention: str) -> None:
    model = make_model(small_cfg(attention=attention, dropout=0.3))
    x, x_dec, _ = inputs(2, 48, 48)
    torch.manual_seed(1)
    a = model(x, x_dec)
    torch.manual_seed(2)
    assert torch.equal(a, model(x, x_dec))
    model.train()
    torch.manual_seed(1)
    b = model(x, x_dec)
    torch.manual_seed(2)
    assert not torch.allclose(b, model(x, x_dec))


def test_lambda_zero_reproduces_plain_probsparse_exactly() -> None:
    x, x_dec, err = inputs(2, 48, 48)
    plain = make_model(small_cfg(pos_aware_lambda=0.0), seed=7)
    aware = make_model(small_cfg(pos_aware_lambda=3.0), seed=7)  # same seed: identical parameters
    assert plain.state_dict().keys() == aware.state_dict().keys()
    y_plain = plain(x, x_dec)
    assert torch.equal(plain(x, x_dec, err), y_plain)  # err is ignored when λ1 = 0
    assert not torch.allclose(aware(x, x_dec, err), y_plain)  # λ1 > 0 does change the model
    for module in aware.modules():
        if hasattr(module, "pos_aware_lambda"):
            module.pos_aware_lambda = 0.0
    assert torch.equal(aware(x, x_dec, err), y_plain)


def test_config_validation_and_round_trip() -> None:
    cfg = small_cfg(pos_aware_lambda=0.5)
    assert InformerConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="attention"):
        InformerConfig(attention="sparse")
    with pytest.raises(ValueError, match="divisible"):
        InformerConfig(d_model=30, n_heads=4)
    with pytest.raises(ValueError, match="needs attention='prob'"):
        InformerConfig(attention="full", pos_aware_lambda=1.0)
    with pytest.raises(ValueError, match="d_modle: unknown option"):
        InformerConfig.from_dict({"d_modle": 8})
    with pytest.raises(ValueError, match="dropout"):
        InformerConfig(dropout=1.0)


def test_bad_inputs_raise_clear_errors() -> None:
    model = make_model(small_cfg())
    x, x_dec, err = inputs(2, 48, 48)
    with pytest.raises(ValueError, match="x_enc"):
        model(x[..., :-1], x_dec)
    with pytest.raises(ValueError, match="fewer than the horizon"):
        model(x, x_dec[:, :10])
    with pytest.raises(ValueError, match="err_enc"):
        model(x, x_dec, err[:, :-1])


def test_tiny_model_overfits_tiny_batch() -> None:
    """120 Adam steps on 8 synthetic windows: the loss must drop by more than 10x."""
    torch.manual_seed(0)
    cfg = small_cfg(seq_len=24, label_len=8, horizon=12, pos_aware_lambda=0.5)
    model = Informer(cfg).train()
    t = torch.arange(24 + 12, dtype=torch.float32)
    phase = torch.rand(8, 1) * 6.28
    freq = 0.1 + 0.2 * torch.rand(8, 1)
    wave = torch.sin(freq * t + phase)  # [8, 36]
    x = wave[:, :24, None].expand(8, 24, C_IN).contiguous()
    x_dec = torch.cat([x[:, -8:], torch.zeros(8, 12, C_IN)], dim=1)
    y = wave[:, 24:, None].expand(8, 12, 3)
    err = 0.1 * torch.randn(8, 24, 6)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    start = time.perf_counter()
    losses = []
    for _ in range(120):
        loss = torch.nn.functional.mse_loss(model(x, x_dec, err), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])
    assert time.perf_counter() - start < 30


def _export_cases():
    return [("prob", 0.0), ("prob", 0.5), ("full", 0.0)]


@pytest.mark.parametrize(("attention", "lam"), _export_cases())
def test_jit_trace_matches_eager(attention: str, lam: float) -> None:
    model = make_model(InformerConfig(attention=attention, pos_aware_lambda=lam, c_in=C_IN))
    x, x_dec, err = inputs(2, 48, 48)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(model, (x, x_dec, err))
        torch.testing.assert_close(traced(x, x_dec, err), model(x, x_dec, err), atol=1e-6, rtol=1e-6)
        x2, x_dec2, err2 = inputs(2, 48, 48, seed=1)  # new data, same shapes
        torch.testing.assert_close(traced(x2, x_dec2, err2), model(x2, x_dec2, err2), atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize(("attention", "lam"), _export_cases())
def test_onnx_export_matches_eager(attention: str, lam: float) -> None:
    ort = pytest.importorskip("onnxruntime")
    model = make_model(InformerConfig(attention=attention, pos_aware_lambda=lam, c_in=C_IN))
    x, x_dec, err = inputs(2, 48, 48)
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model, (x, x_dec, err), buf, opset_version=17, dynamo=False,
            input_names=["x_enc", "x_dec", "err_enc"], output_names=["y"],
            dynamic_axes={name: {0: "batch"} for name in ("x_enc", "x_dec", "err_enc", "y")},
        )  # fmt: skip
    session = ort.InferenceSession(buf.getvalue())  # default (full) graph optimisations
    x2, x_dec2, err2 = inputs(1, 48, 48, seed=1)  # new data and batch 1 (exported with batch 2)
    feed = {"x_enc": x2.numpy(), "x_dec": x_dec2.numpy(), "err_enc": err2.numpy()}
    names = [i.name for i in session.get_inputs()]  # err_enc is pruned from the graph when λ1 = 0
    (y_onnx,) = session.run(None, {n: feed[n] for n in names})
    with torch.no_grad():
        y = model(x2, x_dec2, err2).numpy()
    np.testing.assert_allclose(y_onnx, y, atol=1e-5, rtol=0)
