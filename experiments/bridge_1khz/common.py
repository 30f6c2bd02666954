"""What the profile and the 1 kHz benchmark share: the fitted pipelines, a default-size Informer checkpoint.

The Informer checkpoint has the registry's default architecture and feature geometry (seq_len 48,
horizon 32) with random weights: its *cost* per forward pass is a trained one's (the same layers and
shapes), its estimates are not (nothing here scores accuracy). Exported to ONNX, inside ``combined``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch

from tipcast.bridge.live import build_pipeline
from tipcast.kinematics import load_or_synthesize, split_by_user
from tipcast.neural.checkpoint import save_checkpoint
from tipcast.neural.features import FeatureConfig, compute_stats
from tipcast.neural.models import build_model as build_net
from tipcast.neural.prior import DampedPrior
from tipcast.neural.registry import model_params
from tipcast.protocol.streams import fit_streams
from tipcast.runtime.pipeline import Pipeline
from tipcast.training.config import TrainConfig

JIGSAWS = Path(__file__).resolve().parents[3] / "shared" / "data" / "jigsaws"


def default_informer_checkpoint(split, directory: Path) -> Path:
    """A default-size Informer (random weights) in the training engineer's checkpoint format."""
    torch.manual_seed(0)
    fcfg = FeatureConfig()
    params = model_params("informer")
    model = build_net("informer", fcfg, params)
    streams = fit_streams(split.train[:4])
    prior = DampedPrior(gain=1.0, tau=8.0)
    stats = compute_stats(streams, prior, fcfg, streams)
    cfg = TrainConfig(model="informer", model_params=params, features=fcfg)
    path = directory / "best.pt"
    save_checkpoint(path, {"model_name": "informer", "model_params": params,
                           "model_state": model.state_dict(), "config": cfg.to_dict(),
                           "stats": stats.to_dict(), "prior": prior.to_dict()})
    return directory


def pipeline_model(kind: str, data: Path | None = None) -> tuple[Pipeline, object]:
    """The ("damped" | "combined") model fitted on ``data`` (default JIGSAWS if present, else synthetic)."""
    root = data if data is not None else (JIGSAWS if (JIGSAWS / "Knot_Tying").is_dir() else None)
    trials = load_or_synthesize(root, "Knot_Tying")
    split = split_by_user(trials)
    if kind == "damped":
        return build_pipeline(trials), split
    ckpt = default_informer_checkpoint(split, Path(tempfile.mkdtemp(prefix="tipcast-informer-")))
    return build_pipeline(trials, checkpoint=str(ckpt), backend="onnx"), split
