"""The optional projection layer and extra objective terms, wired between the models and the trainer.

- Projection (``TrainConfig.projection``; the layer at inference is ``tipcast.neural.projection``): the
  forecast in metres, prior + scale·δ, is projected onto the
  workspace box of the training users (widened by ``margin``) and the per-tick step limit ε_sync (a factor
  times the largest per-coordinate step of the training users) with
  ``tipcast.objectives.ConstraintProjection``; training back-propagates through it and the estimator applies
  the same projection at inference. Its parameters are stored in the checkpoint (plain lists).
- Extra terms (``TrainConfig.objective``: ``tipcast.objectives.ObjectiveConfig`` fields): evaluated in metres
  and seconds on the forecast; the position term stays the trainer's per-step-normalised masked MSE (the
  objective's own L_pos would be in m², 10^-6 smaller, and its weighting per horizon step is what makes c1
  and b3 count alike), so only ``total - pos`` of ``TipcastObjective`` is added.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from tipcast.kinematics.trial import Trial
from tipcast.objectives import ObjectiveConfig, TipcastObjective, WorkspaceBox


def projection_params(train_trials: Sequence[Trial], margin: float = 0.005, step_factor: float = 1.5
                      ) -> dict[str, list[float]]:
    """Box = min/max of the training users' positions ± margin (m); ε_sync = factor × max |Δp| per tick."""
    pos = [t.psm_position for t in train_trials]
    box = WorkspaceBox.from_positions(pos, margin=margin)
    eps = step_factor * np.max(np.concatenate([np.abs(np.diff(p, axis=0)) for p in pos]), axis=0)
    return {"box_lo": list(box.lo), "box_hi": list(box.hi), "eps_sync": [float(e) for e in eps]}


def project_delta(proj, delta: torch.Tensor, prior: torch.Tensor, anchor: torch.Tensor,
                  scale: torch.Tensor) -> torch.Tensor:
    """δ -> δ' such that prior + scale·δ' is the projection of prior + scale·δ (float64 inside)."""
    pred_m = prior.double() + scale.double() * delta.double()
    return ((proj(pred_m, anchor.double()) - prior.double()) / scale.double()).to(delta.dtype)


class ExtraTerms:
    """``tipcast.objectives.TipcastObjective`` terms other than L_pos, in metres (see module docstring)."""

    def __init__(self, terms: dict[str, Any], rate_hz: float | None = None) -> None:
        # the acceleration terms' Δt: the training recording's tick when its rate is given (a ``dt`` in the
        # config wins); JIGSAWS' 1/30 s otherwise
        given = {} if rate_hz is None or "dt" in terms else {"dt": 1.0 / rate_hz}
        self.objective = TipcastObjective(ObjectiveConfig(**{**terms, **given}))

    def __call__(self, pred_m: torch.Tensor, truth_m: torch.Tensor, lost: torch.Tensor,
                 anchor_m: torch.Tensor, net: torch.Tensor, **latents: torch.Tensor) -> torch.Tensor:
        """``latents``: ``z_corrupt`` and ``z_clean`` for the encoder loss (split mode, w_enc > 0)."""
        total, terms = self.objective(pred_m, truth_m, lost, anchor_m, net, **latents)
        return total - terms["pos"]
