"""Checkpoints: plain dicts of tensors, numbers, strings and lists, written atomically.

Everything needed to rebuild the estimator (model name + constructor parameters, feature config,
normalisation stats, prior) is stored as plain data, never as pickled objects, so loading uses
``torch.load(weights_only=True)``: a checkpoint cannot run code.
"""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path
from typing import Any

import torch

from tipcast.io import atomic_path

FORMAT = "tipcast-neural-v1"
BEST, LAST = "best.pt", "last.pt"
ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive (since torch 1.6)


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and what is wrong with it."""


def save_checkpoint(path: Path | str, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically (a crash mid-write leaves the old file intact)."""
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)


def _first_sentence(exc: Exception) -> str:
    """``Type: first sentence`` of an exception, on one line."""
    text = " ".join(str(exc).split(". ")[0].split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _unreadable(path: Path, exc: Exception) -> CheckpointError:
    """One line saying why ``torch.load`` could not read ``path`` (torch's own messages run to a paragraph
    and, for a damaged file, do not name it)."""
    if isinstance(exc, pickle.UnpicklingError):
        # weights_only refused an instruction or a global: random bytes, or a pickle that would run code
        detail = str(exc).rpartition("WeightsUnpickler error:")[2].split("Check the documentation")[0]
        detail = " ".join(detail.split()) or "unsupported content"
        return CheckpointError(f"{path}: not a tipcast checkpoint: the weights-only loader refused it "
                               f"({detail})")
    with open(path, "rb") as f:
        zipped = f.read(len(ZIP_MAGIC)) == ZIP_MAGIC
    if zipped:
        return CheckpointError(f"{path}: truncated or corrupt checkpoint: its zip archive cannot be read "
                               f"({_first_sentence(exc)})")
    return CheckpointError(f"{path}: not a tipcast checkpoint: torch.load cannot read it "
                           f"({_first_sentence(exc)})")


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Load a checkpoint file, or ``best.pt`` inside a run directory.

    A missing file is a ``FileNotFoundError``; an empty, truncated, foreign or refused one a
    ``CheckpointError`` (a ``ValueError``) naming the path and what is wrong.
    """
    path = Path(path)
    if path.is_dir():
        path = path / BEST
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {exc.strerror}") from exc
    if size == 0:
        raise CheckpointError(f"{path}: empty file, not a checkpoint (an interrupted copy?)")
    try:
        with warnings.catch_warnings():
            # torch warns about any pickle protocol but its own before refusing or reading the file
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except PermissionError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {exc.strerror}") from exc
    except Exception as exc:  # torch raises any of EOFError, RuntimeError, OSError, KeyError, IndexError, ...
        raise _unreadable(path, exc) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint")
    return payload
