"""Deep baselines: shapes, start at the prior (zero output), causality of the sequence models."""

from __future__ import annotations

import pytest
import torch

from tipcast.models.baselines import TCNBaseline, TransformerBaseline, count_parameters
from tipcast.neural.features import FeatureConfig
from tipcast.neural.models import build_model
from tipcast.neural.registry import MODEL_NAMES

torch.set_num_threads(1)
BASELINES = [m for m in MODEL_NAMES if m != "informer"]


@pytest.mark.parametrize("name", BASELINES)
@pytest.mark.parametrize("L,H,label", [(48, 32, 16), (12, 1, 0), (5, 7, 5)])
def test_shapes_and_zero_start(name: str, L: int, H: int, label: int) -> None:
    torch.manual_seed(0)
    cfg = FeatureConfig(seq_len=L, label_len=label, horizon=H)
    model = build_model(name, cfg)
    x_enc, x_dec = torch.randn(3, L, cfg.c_in), torch.randn(3, label + H, cfg.c_in)
    y = model(x_enc, x_dec, torch.randn(3, L, 6))
    assert y.shape == (3, H, 6)
    assert torch.count_nonzero(y) == 0  # zero-initialised output layer: the untrained model is the prior
    y.sum().backward()  # gradients flow to the output layer
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


@pytest.mark.parametrize("name", BASELINES)
def test_similar_parameter_counts(name: str) -> None:
    n = count_parameters(build_model(name, FeatureConfig()))
    assert 60_000 <= n <= 100_000, n  # the Informer default has ~79 k


def _randomise_output(model: torch.nn.Module) -> None:
    torch.manual_seed(1)
    for p in model.parameters():
        if torch.count_nonzero(p) == 0:
            torch.nn.init.normal_(p, std=0.1)


def test_tcn_is_causal_and_covers_the_window() -> None:
    model = TCNBaseline(c_in=4, horizon=3, seq_len=48, d_model=8, kernel=3, dropout=0.0).eval()
    _randomise_output(model)
    assert model.receptive_field >= 48
    h = model.inp(torch.randn(1, 4, 48))
    out = model.blocks(h)
    h2 = h.clone()
    h2[:, :, 30:] += 1.0  # change the future of tick 29
    out2 = model.blocks(h2)
    torch.testing.assert_close(out[:, :, :30], out2[:, :, :30])
    assert not torch.allclose(out[:, :, 30:], out2[:, :, 30:])


def test_transformer_causal_mask() -> None:
    model = TransformerBaseline(
        c_in=4, horizon=5, seq_len=8, d_model=16, n_heads=2, n_layers=2, d_ff=16, dropout=0.0
    ).eval()
    _randomise_output(model)
    x_enc, x_dec = torch.randn(2, 8, 4), torch.randn(2, 5, 4)
    y = model(x_enc, x_dec)
    x_dec2 = x_dec.clone()
    x_dec2[:, 3:] += 5.0  # later placeholders must not change earlier outputs
    y2 = model(x_enc, x_dec2)
    torch.testing.assert_close(y[:, :3], y2[:, :3])
    assert not torch.allclose(y[:, 3:], y2[:, 3:])


def test_unknown_cell() -> None:
    from tipcast.models.baselines import RecurrentBaseline

    with pytest.raises(ValueError, match="unknown cell"):
        RecurrentBaseline("elman", 4, 3, d_model=8, n_layers=1, dropout=0.0)
