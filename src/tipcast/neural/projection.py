"""The constraint projection of a running model's forecasts (as trained with ``TrainConfig.projection``).

Its parameters (workspace box, per-tick step limit ε_sync) are plain lists stored in the checkpoint; the
layer itself is ``tipcast.objectives.ConstraintProjection``, and training back-propagates through the same
layer (``tipcast.training.objective_terms``).
"""

from __future__ import annotations

import numpy as np
import torch

from tipcast.objectives import ConstraintProjection


def make_projection(params: dict[str, list[float]] | None):
    if not params:
        return None
    return ConstraintProjection(params["box_lo"], params["box_hi"], params["eps_sync"])


def project_forecast_np(proj, fc: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """The same projection for forecasts in metres (numpy, inference)."""
    with torch.no_grad():
        return proj(torch.from_numpy(np.ascontiguousarray(fc)), torch.from_numpy(anchor)).numpy()
