"""Build any neural model of the study from its name, the feature config and plain keyword parameters.

The parameters are stored in the checkpoint so the same call rebuilds the model for loading; their
defaults are in ``tipcast.models.params`` (validated by ``tipcast.neural.registry.model_params``).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from tipcast.models.baselines import RecurrentBaseline, TCNBaseline, TransformerBaseline
from tipcast.models.informer import Informer, InformerConfig
from tipcast.neural.features import N_OUT, FeatureConfig
from tipcast.neural.linear_stage import LinearStage, WithLinearStage
from tipcast.neural.registry import model_params


def build_model(name: str, fcfg: FeatureConfig, params: dict[str, Any] | None = None,
                source: str = "model_params") -> nn.Module:
    """The model ``name`` with ``params`` (defaults filled in, validated) for inputs shaped by ``fcfg``;
    a bad parameter raises a one-line ``ValueError`` naming ``source`` (e.g. the checkpoint's path)."""
    p = model_params(name, params, source=source)
    linear_ticks = int(p.pop("linear_ticks"))
    far, gate = tuple(p.pop("linear_far")), int(p.pop("linear_gate"))
    net = _build_net(name, fcfg, p)
    if linear_ticks <= 0:
        return net
    try:
        stage = LinearStage(min(linear_ticks, fcfg.seq_len), fcfg.c_in, fcfg.horizon, far=far, gate=gate,
                            seq_len=fcfg.seq_len)
    except ValueError as e:
        raise ValueError(f"{source} ({name}): {e}") from None
    return WithLinearStage(net, stage)


def _build_net(name: str, fcfg: FeatureConfig, p: dict[str, Any]) -> nn.Module:
    c_in, H, L = fcfg.c_in, fcfg.horizon, fcfg.seq_len
    if name == "informer":
        cfg = InformerConfig(c_in=c_in, c_out=N_OUT, seq_len=L, label_len=fcfg.label_len, horizon=H, **p)
        return Informer(cfg)
    if name in RecurrentBaseline.CELLS:
        return RecurrentBaseline(name, c_in, H, N_OUT, **p)
    if name == "tcn":
        return TCNBaseline(c_in, H, L, N_OUT, **p)
    return TransformerBaseline(c_in, H, L, N_OUT, **p)
