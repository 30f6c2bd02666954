"""Checkpoints: plain dicts of tensors, numbers, strings and lists, written atomically.

Everything needed to rebuild the estimator (model name + constructor parameters, feature config,
normalisation stats, prior) is stored as plain data, never as pickled objects, so loading uses
``torch.load(weights_only=True)``: a checkpoint cannot run code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from tipcast.io import atomic_path

FORMAT = "tipcast-neural-v1"
BEST, LAST = "best.pt", "last.pt"


def save_checkpoint(path: Path | str, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically (a crash mid-write leaves the old file intact)."""
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Load a checkpoint file, or ``best.pt`` inside a run directory."""
    path = Path(path)
    if path.is_dir():
        path = path / BEST
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} checkpoint")
    return payload
