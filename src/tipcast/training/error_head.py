"""Fit a trained checkpoint's error head (``tipcast.neural.error_head``) and store it in the checkpoint.

Run after training (``tipcast train`` does, before calibrating the bound) or on an existing run directory
(``tipcast fit-head``). The head is fitted on the training users' streams of every condition (trace seed
``FIT_SEED``): the bursts' long outages are where its scale matters most. The checkpoint file is rewritten
atomically with the head beside the network (``error_head``); the network's weights are not touched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from tipcast.estimators.neural import NeuralEstimator
from tipcast.kinematics.trial import Trial
from tipcast.network import CONDITIONS
from tipcast.neural.checkpoint import BEST, load_checkpoint, save_checkpoint
from tipcast.neural.error_head import ErrorHead, WithErrorHead, error_head_for, hidden_tap
from tipcast.protocol.streams import FIT_SEED, make_streams


def supports_error_head(checkpoint: Path | str) -> bool:
    """Whether the checkpoint's network has an output projection for a head to read (the Informer); a
    checkpoint that cannot be read raises its own one-line error."""
    model = _bare(NeuralEstimator.from_checkpoint(checkpoint)).model
    try:
        hidden_tap(model)
    except ValueError:
        return False
    return True


def _bare(est: NeuralEstimator) -> NeuralEstimator:
    """The estimator without an error head it may already have (a head is refitted on the bare network)."""
    model = est.model
    if isinstance(model, WithErrorHead):
        return NeuralEstimator.from_parts(replace(est.network_, model=model.model, error_head=False))
    return est


def fit_checkpoint_head(checkpoint: Path | str, train: Sequence[Trial], seed: int = 0) -> ErrorHead:
    """Fit the head of ``checkpoint`` (run directory or ``.pt``) on ``train``'s streams and write it into
    the checkpoint file; return it. A second call replaces the first head."""
    est = _bare(NeuralEstimator.from_checkpoint(checkpoint))
    streams = [s for c in CONDITIONS for s in make_streams(train, c, [FIT_SEED])]
    head = error_head_for(est.model, streams, est.prior, est.stats, est.feature_config, proj=est.projector,
                          seed=seed)
    path = Path(checkpoint)
    path = path / BEST if path.is_dir() else path
    payload = load_checkpoint(path)
    payload.pop("format", None)  # save_checkpoint writes it
    payload["error_head"] = head.to_dict()
    save_checkpoint(path, payload)
    return head


__all__ = ["fit_checkpoint_head", "supports_error_head"]
