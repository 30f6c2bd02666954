"""A tiny neural checkpoint in the training engineer's format, built once per test session.

Weights are randomised (the model's last layer is zero-initialised, so an untrained model outputs zeros
and any export would trivially "match").
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tests.runtime.helpers import random_stream

from tipcast.neural.checkpoint import save_checkpoint
from tipcast.neural.features import FeatureConfig, compute_stats
from tipcast.neural.models import build_model
from tipcast.neural.prior import DampedPrior
from tipcast.neural.registry import model_params
from tipcast.training.config import TrainConfig

TINY = {"d_model": 16, "n_heads": 2, "e_layers": 2, "d_layers": 1, "d_ff": 32, "dropout": 0.0}


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    fcfg = FeatureConfig(seq_len=24, label_len=8, horizon=8)
    cfg = TrainConfig(model="informer", model_params=TINY, features=fcfg)
    model = build_model("informer", fcfg, TINY)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.2 * torch.randn_like(p))
        # the fitted linear stage (buffers) too, so exports are checked with it
        model.stage.weight.normal_(0.0, 0.05)
        model.stage.bias.normal_(0.0, 0.05)
    streams = [random_stream(seed=s) for s in (1, 2)]
    prior = DampedPrior(gain=1.0, tau=8.0)
    stats = compute_stats(streams, prior, fcfg, streams)
    path = tmp_path_factory.mktemp("ckpt") / "best.pt"
    save_checkpoint(path, {"model_name": "informer", "model_params": model_params("informer", TINY),
                           "model_state": model.state_dict(),
                           "config": cfg.to_dict(), "stats": stats.to_dict(), "prior": prior.to_dict()})
    return path.parent
