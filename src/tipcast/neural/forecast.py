"""The forecast call a running model and the trainer share: windows in, forecasts in metres out.

``forward`` is the model's call on a batch of tensors; ``predict_source`` runs it over every window of a
``WindowSource`` (batched, no gradient) and turns the normalised corrections into positions: prior +
scale·δ, optionally projected onto the constraints. The estimator's batched ``estimate`` and the trainer's
validation both go through it, so what is validated is what is deployed.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from tipcast.neural.features import N_OUT, FeatureStats
from tipcast.neural.prior import DampedPrior
from tipcast.neural.projection import project_forecast_np
from tipcast.neural.windows import INFERENCE_BATCH, WindowSource


def split_output(out: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(correction [..., 6], an error head's raw output [..., 2] or None) of a model's output (a model with
    an error head, ``tipcast.neural.error_head``, appends its log s to the correction)."""
    if out.shape[-1] == N_OUT:
        return out, None
    return out[..., :N_OUT], out[..., N_OUT:]


def to_tensors(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    keys = ("x_enc", "x_dec", "err_enc", "target", "lost", "prior", "truth", "anchor", "net")
    return {k: torch.from_numpy(np.ascontiguousarray(batch[k])) for k in keys if k in batch}


def forward(model: nn.Module, t: dict[str, torch.Tensor]) -> torch.Tensor:
    return model(t["x_enc"], t["x_dec"], t["err_enc"])


@torch.inference_mode()
def predict_source(model: nn.Module, source: WindowSource, prior: DampedPrior, stats: FeatureStats,
                   batch_size: int = INFERENCE_BATCH, proj=None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Forecasts (N, H, 6) in metres for every window of ``source`` plus the concatenated batch fields; a
    model with an error head (``tipcast.neural.error_head``) adds its log s (N, H, 2) as ``log_scale``."""
    was_training = model.training
    model.eval()
    scale = np.asarray(stats.target_scale)
    preds, keep = [], {"prior": [], "truth": [], "lost": [], "group": []}
    log_scale = []
    for i in range(0, len(source), batch_size):
        b = source.batch(np.arange(i, min(i + batch_size, len(source))), prior, stats)
        delta, log_s = split_output(forward(model, to_tensors(b)).double().numpy())
        if log_s is not None:
            log_scale.append(log_s)
        fc = b["prior"] + scale * delta
        preds.append(fc if proj is None else project_forecast_np(proj, fc, b["anchor"]))
        for k in keep:
            keep[k].append(b[k])
    model.train(was_training)
    H = source.cfg.horizon
    if not preds:
        return np.zeros((0, H, 6)), {"prior": np.zeros((0, H, 6)), "truth": np.zeros((0, H, 6)),
                                     "lost": np.zeros((0, H), bool), "group": np.zeros(0, int)}
    out = {k: np.concatenate(v) for k, v in keep.items()}
    if log_scale:
        out["log_scale"] = np.concatenate(log_scale)
    return np.concatenate(preds), out
