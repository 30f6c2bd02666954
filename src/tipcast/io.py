"""Atomic file writes: the one way tipcast writes a result, a checkpoint, a figure or a trace.

Everything is written to a temporary file in the target's own folder and moved over the target with
``os.replace`` (atomic on POSIX within one file system), so a reader — or a run resumed after kill -9 —
sees the old file or the new one, never half of one; a failure removes the temporary. Standard library and
numpy only (matplotlib figures are passed in, torch objects go through ``atomic_path``), so any layer may
import it.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; moved onto ``path`` when the block exits cleanly.

    The temporary keeps ``path``'s suffix (some writers, e.g. matplotlib, pick the format from it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes(data: bytes, path: Path | str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(text: str, path: Path | str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_json(obj: Any, path: Path | str) -> Path:
    """JSON with a 2-space indent and a final newline (NaN allowed, as Python's json writes it)."""
    return write_text(json.dumps(obj, indent=2, allow_nan=True) + "\n", path)


def save_npz(path: Path | str, **arrays: Any) -> Path:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return Path(path)


def save_figure(fig: Any, path: Path | str, **savefig_kw: Any) -> Path:
    """``fig.savefig`` atomically, then close the figure (also when saving fails)."""
    import matplotlib.pyplot as plt  # only callers that already draw pay for matplotlib

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, **savefig_kw)
    finally:
        plt.close(fig)
    return Path(path)
