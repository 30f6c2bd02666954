"""Build any neural model of the study from its name, the feature config and plain keyword parameters.

The parameters are stored in the checkpoint so the same call rebuilds the model for loading.
Default sizes give every model a similar parameter count (see ``tipcast train --help`` / BENCHMARKS.md).
Every model also gets the same closed-form linear stage under it (``linear_ticks``, see
``tipcast.training.linear_stage``; 0 = none): same inputs, same budget, same starting point.
"""

from __future__ import annotations

from typing import Any

from torch import nn

from tipcast.models.baselines import RecurrentBaseline, TCNBaseline, TransformerBaseline
from tipcast.training.features import N_OUT, FeatureConfig
from tipcast.training.linear_stage import LinearStage, WithLinearStage

MODEL_NAMES = ("informer", "lstm", "gru", "rnn", "tcn", "transformer")

#: defaults per model, chosen for roughly equal parameter counts (75-90 k at c_in = 18, the Informer ~79 k)
DEFAULTS: dict[str, dict[str, Any]] = {
    "informer": {"d_model": 48, "n_heads": 4, "e_layers": 2, "d_layers": 1, "d_ff": 96, "dropout": 0.0,
                 "attention": "prob", "factor": 5, "distil": True},
    "lstm": {"d_model": 72, "n_layers": 2},
    "gru": {"d_model": 84, "n_layers": 2},
    "rnn": {"d_model": 144, "n_layers": 2},
    "tcn": {"d_model": 56},
    "transformer": {"d_model": 56, "n_heads": 4, "n_layers": 3, "d_ff": 112},
}
#: defaults every model shares: ticks the linear stage sees (checkpoints without the key: 0, no stage)
SHARED_DEFAULTS: dict[str, Any] = {"linear_ticks": 16}


def model_params(name: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; expected one of {MODEL_NAMES}")
    return {**SHARED_DEFAULTS, **DEFAULTS[name], **(overrides or {})}


def build_model(name: str, fcfg: FeatureConfig, params: dict[str, Any] | None = None) -> nn.Module:
    """The model ``name`` with ``params`` (defaults filled in) for inputs shaped by ``fcfg``."""
    p = model_params(name, params)
    linear_ticks = int(p.pop("linear_ticks"))
    net = _build_net(name, fcfg, p)
    if linear_ticks <= 0:
        return net
    return WithLinearStage(net, LinearStage(min(linear_ticks, fcfg.seq_len), fcfg.c_in, fcfg.horizon))


def _build_net(name: str, fcfg: FeatureConfig, p: dict[str, Any]) -> nn.Module:
    c_in, H, L = fcfg.c_in, fcfg.horizon, fcfg.seq_len
    if name == "informer":
        from tipcast.models.informer import Informer, InformerConfig

        cfg = InformerConfig(c_in=c_in, c_out=N_OUT, seq_len=L, label_len=fcfg.label_len, horizon=H, **p)
        return Informer(cfg)
    if name in RecurrentBaseline.CELLS:
        return RecurrentBaseline(name, c_in, H, N_OUT, **p)
    if name == "tcn":
        return TCNBaseline(c_in, H, L, N_OUT, **p)
    return TransformerBaseline(c_in, H, L, N_OUT, **p)
